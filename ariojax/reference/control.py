"""NumPy reference of Sec. IV (eq 11, velocity scaling, joint-range clip, differential drive), float64.

Written from DESIGN.md section 3 "Control" and the paper, independently of ``ariojax.planner.control``:
the pseudo-inverse through ``np.linalg.pinv`` (undamped) or the explicit damped normal equations.
"""

from __future__ import annotations

import numpy as np


def manipulability(jac) -> float:
    """w = sqrt(|det(J J^T)|)."""
    jac = np.asarray(jac, np.float64)
    return float(np.sqrt(abs(np.linalg.det(jac @ jac.T))))


def dls_solve(jac, v, dls_lambda: float, dls_w0: float) -> tuple[np.ndarray, float]:
    """qdot = J^T (J J^T + lambda^2 I)^-1 v, lambda^2 = dls_lambda^2 (1 - (w/w0)^2) below w0 (Nakamura)."""
    jac = np.asarray(jac, np.float64)
    v = np.asarray(v, np.float64)
    w = manipulability(jac)
    if w < dls_w0 and dls_lambda > 0:
        lam2 = dls_lambda ** 2 * (1.0 - (w / dls_w0) ** 2)
        m = jac.shape[0]
        return jac.T @ np.linalg.solve(jac @ jac.T + lam2 * np.eye(m), v), w
    return np.linalg.pinv(jac) @ v, w


def scale_to_limits(qdot, qdot_max) -> np.ndarray:
    """Divide all joint rates by the largest ratio |qdot_i| / qdot_max_i when it exceeds 1."""
    qdot = np.asarray(qdot, np.float64)
    ratios = np.abs(qdot) / np.asarray(qdot_max, np.float64)
    worst = ratios.max()
    return qdot / worst if worst > 1.0 else qdot.copy()


def clip_to_range(qdot, q, q_min, q_max, qdot_max, dt_exec) -> np.ndarray:
    """Per joint: inside the range keep q + qdot dt in it; below q_min only rates >= 0; above q_max only <= 0."""
    qdot, q = np.asarray(qdot, np.float64), np.asarray(q, np.float64)
    q_min, q_max = np.asarray(q_min, np.float64), np.asarray(q_max, np.float64)
    qdot_max = np.asarray(qdot_max, np.float64)
    lower = np.select([q < q_min, q > q_max], [np.zeros_like(q), -qdot_max],
                      np.maximum((q_min - q) / dt_exec, -qdot_max))
    upper = np.select([q < q_min, q > q_max], [np.minimum((q_max - q) / dt_exec, qdot_max), np.zeros_like(q)],
                      np.minimum((q_max - q) / dt_exec, qdot_max))
    return np.minimum(np.maximum(qdot, lower), upper)


def joint_rates(jac, v_p, q, robot, params) -> tuple[np.ndarray, float]:
    """Eq (11) -> scaling -> range clip, with the RobotParams / PlannerParams numbers."""
    qdot, w = dls_solve(jac, v_p, float(params.dls_lambda), float(params.dls_w0))
    qdot = scale_to_limits(qdot, np.asarray(robot.qdot_max))
    return clip_to_range(qdot, q, np.asarray(robot.q_min), np.asarray(robot.q_max),
                         np.asarray(robot.qdot_max), float(params.dt_exec)), w


def wheel_speeds(v: float, w: float, wheel_radius: float, track: float) -> np.ndarray:
    """(left, right) = ((v - w b/2)/r, (v + w b/2)/r)."""
    return np.array([(v - w * track / 2) / wheel_radius, (v + w * track / 2) / wheel_radius])
