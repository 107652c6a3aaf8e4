"""Robot motion control, Sec. IV: eq (11) with damped least squares, velocity scaling, joint-range clip
and the differential-drive wheel speeds.

q = [base yaw, shoulder yaw, shoulder pitch, elbow pitch, wrist pitch, wrist roll]; the Jacobian's rows
are [linear velocity of E; angular velocity] in B0 (``ariojax.kinematics.jacobian``).

Order of the constraints, as the paper: the pseudo-inverse solution, then one common factor so no joint
exceeds its speed limit (direction kept), then a per-joint clip so that no joint leaves its range during
the execution time ``dt_exec``. The pseudo-inverse is taken of the weighted task (``joint_rates``): the
gripper's yaw row weighted by ``yaw_weight`` and a row ``yaw_center`` that keeps the shoulder yaw centred
(the base yaw and the shoulder yaw turn about vertical axes 0.1 m apart: a yaw the task leaves free would
otherwise wind them up against each other).
"""

from __future__ import annotations

import jax.numpy as jnp

from ariojax.params import PlannerParams, RobotParams

SHOULDER_RATE = 1.0   # 1/s: the rate at which yaw_center turns the shoulder yaw back toward 0

def manipulability(jac) -> jnp.ndarray:
    """Yoshikawa's w = sqrt(|det(J J^T)|) = prod of J's singular values; jac (m, n), m <= n -> ()."""
    return jnp.prod(jnp.linalg.svd(jac, compute_uv=False))


def dls_damping(w, params: PlannerParams) -> jnp.ndarray:
    """Nakamura's damping: lambda^2 = dls_lambda^2 (1 - (w/dls_w0)^2) for w < dls_w0, else 0; () -> ()."""
    w0 = jnp.maximum(params.dls_w0, 1e-12)
    ratio = jnp.clip(w / w0, 0.0, 1.0)
    return jnp.where(w < w0, params.dls_lambda ** 2 * (1.0 - ratio ** 2), 0.0)


def dls_solve(jac, v, params: PlannerParams) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Eq (11) with damped least squares: qdot = J^T (J J^T + lambda^2 I)^-1 v; jac (m, n), v (m,) -> ((n,), ()).

    Evaluated through the SVD J = U S V^T as qdot = V diag(s / (s^2 + lambda^2)) U^T v, which is the
    same expression, accurate in float32 for small singular values; singular values below
    ``10 max(m, n) eps s_max`` are dropped (as ``pinv`` does), so with ``dls_lambda = 0`` an exact
    singularity gives the pseudo-inverse, never inf or NaN. Returns (qdot, w = prod(s)).
    """
    u, s, vt = jnp.linalg.svd(jac, full_matrices=False)
    w = jnp.prod(s)
    lam2 = dls_damping(w, params)
    rcond = 10.0 * max(jac.shape) * jnp.finfo(jac.dtype).eps
    keep = s > rcond * jnp.max(s)
    den = s * s + lam2
    gain = jnp.where(keep, s / jnp.where(keep, den, 1.0), 0.0)
    qdot = vt.T @ (gain * (u.T @ v))
    return jnp.where(jnp.isfinite(qdot), qdot, 0.0), w


def scale_to_limits(qdot, qdot_max) -> jnp.ndarray:
    """One factor s >= 1 so that |qdot_i| / s <= qdot_max_i for every joint (direction kept); (n,) -> (n,)."""
    limit = jnp.maximum(jnp.abs(qdot_max), 1e-9)
    s = jnp.maximum(1.0, jnp.max(jnp.abs(qdot) / limit))
    return qdot / s


def clip_to_range(qdot, q, robot: RobotParams, dt_exec) -> jnp.ndarray:
    """Per-joint clip so q + qdot dt_exec stays in [q_min, q_max]; outside the range only motion back
    toward it is allowed; never beyond qdot_max; (n,) -> (n,)."""
    dt = jnp.maximum(dt_exec, 1e-6)
    lo = (robot.q_min - q) / dt
    hi = (robot.q_max - q) / dt
    limit = jnp.abs(robot.qdot_max)
    lo = jnp.maximum(jnp.minimum(lo, 0.0), -limit)
    hi = jnp.minimum(jnp.maximum(hi, 0.0), limit)
    return jnp.clip(qdot, lo, hi)


def task_weights(params: PlannerParams) -> jnp.ndarray:
    """Row weights (6,) of eq (11)'s task [v; omega] in B0: ones but yaw_weight on omega_z. A gripper yaw
    (about the vertical) that the base yaw and the shoulder yaw, 0.1 m apart, can only make by turning
    against each other is then traded for smaller joint rates."""
    return jnp.concatenate([jnp.ones(5, jnp.float32), jnp.reshape(jnp.asarray(params.yaw_weight, jnp.float32), (1,))])


def joint_rates(jac, v_p, q, robot: RobotParams, params: PlannerParams) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Eq (11) then speed scaling then range clip: (6, 6), (6,), (6,) -> (qdot (6,), manipulability ()).

    Eq (11) is solved on the weighted task: rows of J and V_p scaled by ``task_weights``, and a row
    ``yaw_center`` (qdot_1 = -SHOULDER_RATE q_1) that keeps the shoulder yaw centred (all ones and 0: J^+ V_p).
    The damping (``dls_damping``) takes w of that weighted 7 x 6 task (the product of its singular values);
    the manipulability returned is that of J itself."""
    wt = task_weights(params)
    # a seventh row (weight yaw_center): the shoulder yaw turns back toward 0 at SHOULDER_RATE / s, so a yaw
    # the weighted task leaves free goes to the base, not into the base and shoulder winding up against
    # each other
    mu = jnp.asarray(params.yaw_center, jnp.float32)
    row = jnp.zeros((1, jac.shape[1]), jac.dtype).at[0, 1].set(mu)
    jac_aug = jnp.concatenate([jac * wt[:, None], row], axis=0)
    v_aug = jnp.concatenate([v_p * wt, jnp.reshape(-mu * SHOULDER_RATE * q[1], (1,))])
    qdot, _ = dls_solve(jac_aug, v_aug, params)
    w = manipulability(jac)
    qdot = scale_to_limits(qdot, robot.qdot_max)
    return clip_to_range(qdot, q, robot, params.dt_exec), w


def wheel_speeds(v, w, robot: RobotParams) -> jnp.ndarray:
    """Differential drive: left = (v - w b/2)/r, right = (v + w b/2)/r; v, w () -> (2,) rad/s."""
    r = jnp.maximum(robot.wheel_radius, 1e-6)
    half = 0.5 * robot.track * w
    return jnp.stack([(v - half) / r, (v + half) / r])
