"""NumPy reference of Sec. IV (eq 11, velocity scaling, joint-range clip, differential drive), float64.

Follows docs/architecture.md ("Reading the paper"), the paper and the docstring of ``ariojax.planner.control``,
independently of its code: the pseudo-inverse through ``np.linalg.pinv`` (undamped) or the explicit damped
normal equations, of the weighted task (the gripper's yaw row scaled by yaw_weight, a seventh row
yaw_center qdot_1 = -yaw_center SHOULDER_RATE q_1).
"""

from __future__ import annotations

import numpy as np


SHOULDER_RATE = 1.0


def manipulability(jac) -> float:
    """w = sqrt(|det(J J^T)|) for m <= n rows, sqrt(|det(J^T J)|) for a tall matrix (the product of the
    singular values either way)."""
    jac = np.asarray(jac, np.float64)
    gram = jac @ jac.T if jac.shape[0] <= jac.shape[1] else jac.T @ jac
    return float(np.sqrt(abs(np.linalg.det(gram))))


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


def weighted_task(jac, v_p, q, params) -> tuple[np.ndarray, np.ndarray]:
    """Eq (11)'s weighted task (7, 6), (7,): [J; 0] and [V_p; 0] with the omega_z row times yaw_weight and a
    seventh row yaw_center e_1^T, right-hand side -yaw_center SHOULDER_RATE q_1."""
    jac = np.asarray(jac, np.float64)
    v = np.asarray(v_p, np.float64)
    wt = np.array([1.0, 1.0, 1.0, 1.0, 1.0, float(params.yaw_weight)])
    row = np.zeros((1, jac.shape[1]))
    row[0, 1] = float(params.yaw_center)
    rhs = -float(params.yaw_center) * SHOULDER_RATE * float(np.asarray(q, np.float64)[1])
    return np.concatenate([wt[:, None] * jac, row]), np.concatenate([wt * v, [rhs]])


def joint_rates(jac, v_p, q, robot, params) -> tuple[np.ndarray, float]:
    """Eq (11) on the weighted task -> scaling -> range clip; the damping's w is the weighted task's, the
    returned manipulability that of J."""
    a, b = weighted_task(jac, v_p, q, params)
    qdot, _ = dls_solve(a, b, float(params.dls_lambda), float(params.dls_w0))
    w = manipulability(jac)
    qdot = scale_to_limits(qdot, np.asarray(robot.qdot_max))
    return clip_to_range(qdot, q, np.asarray(robot.q_min), np.asarray(robot.q_max),
                         np.asarray(robot.qdot_max), float(params.dt_exec)), w


def wheel_speeds(v: float, w: float, wheel_radius: float, track: float) -> np.ndarray:
    """(left, right) = ((v - w b/2)/r, (v + w b/2)/r)."""
    return np.array([(v - w * track / 2) / wheel_radius, (v + w * track / 2) / wheel_radius])
