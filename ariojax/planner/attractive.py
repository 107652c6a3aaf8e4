"""Sec. III-A, eqs (1)-(3): the attractive action (D(T, E), S_att, target velocity T_v, V_attf).

Reading (DESIGN.md section 3, docs/architecture.md): t = backproject(target.uv, target.d) in the
camera frame, D(T, E) = t - e (eq 1); S_att_trans = R_wrist D and S_att_rot = R_wrist r_cam with
r_cam = [psi_T = 0, theta_T, phi_T] (a camera-frame rotation vector), both in B0. Eq (2): T_v =
dS_att/dt + dE_R/dt by finite differences between planner steps; the rotational part of dE_R is the
rotation vector of R(e_r) R(e_r_prev)^T. T_v is zero when the previous step had no target, or when
dt <= 0 or dt > 4 dt_plan (a stale memory). Eq (3): S_attf = S_att + alpha T_v (V_n, the noise, is
modelled in the simulated sensor); V_attf = S_attf / dt_plan, translation clipped to norm v_max and
rotation to omega_max, directions kept. A target that is not found, or has a non-finite pixel centre
or a non-positive / non-finite depth, gives zeros and an invalid state.
"""

from __future__ import annotations

import jax.numpy as jnp

from ariojax.camera import backproject
from ariojax.params import CameraParams, PlannerParams
from ariojax.planner.types import AttractiveState, TargetObs

_STALE_FACTOR = 4.0     # memory older than this many planner periods is not differenced


def _safe_norm(x, axis=-1, eps=1e-12):
    """(norm, norm with zeros replaced by 1): NaN-free values and gradients."""
    sq = jnp.sum(x * x, axis=axis)
    ok = sq > eps * eps
    n = jnp.sqrt(jnp.where(ok, sq, 1.0))
    return jnp.where(ok, n, 0.0), n


def _so3_exp(w):
    """Rodrigues: rotation vector (3,) -> matrix (3, 3); NaN-free at 0."""
    th2 = jnp.dot(w, w)
    small = th2 < 1e-8
    th = jnp.sqrt(jnp.where(small, 1.0, th2))
    a = jnp.where(small, 1.0 - th2 / 6.0, jnp.sin(th) / th)
    b = jnp.where(small, 0.5 - th2 / 24.0, (1.0 - jnp.cos(th)) / jnp.where(small, 1.0, th2))
    k = jnp.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]], dtype=w.dtype)
    return jnp.eye(3, dtype=w.dtype) + a * k + b * (k @ k)


def _quat_from_matrix(r):
    """Rotation matrix (3, 3) -> unit quaternion [w, x, y, z] (Shepperd's branch choice)."""
    tr = r[0, 0] + r[1, 1] + r[2, 2]
    sq4 = jnp.stack([1.0 + tr, 1.0 + 2 * r[0, 0] - tr, 1.0 + 2 * r[1, 1] - tr, 1.0 + 2 * r[2, 2] - tr])
    s = 2.0 * jnp.sqrt(jnp.maximum(sq4, 1e-12))                  # 4 |w|, 4 |x|, 4 |y|, 4 |z|
    a, b, c = r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]
    pxy, pxz, pyz = r[0, 1] + r[1, 0], r[0, 2] + r[2, 0], r[1, 2] + r[2, 1]
    cands = jnp.stack([
        jnp.stack([s[0] / 4, a / s[0], b / s[0], c / s[0]]),
        jnp.stack([a / s[1], s[1] / 4, pxy / s[1], pxz / s[1]]),
        jnp.stack([b / s[2], pxy / s[2], s[2] / 4, pyz / s[2]]),
        jnp.stack([c / s[3], pxz / s[3], pyz / s[3], s[3] / 4]),
    ])
    return cands[jnp.argmax(sq4)]


def _so3_log(r):
    """Rotation matrix (3, 3) -> rotation vector (3,), angle in [0, pi]; NaN-free everywhere."""
    q = _quat_from_matrix(r)
    q = jnp.where(q[0] < 0, -q, q)
    n, n_safe = _safe_norm(q[1:])
    factor = jnp.where(n > 1e-6, 2.0 * jnp.arctan2(n, q[0]) / n_safe, 2.0 / jnp.maximum(q[0], 0.5))
    return factor * q[1:]


def _clip_norm(x, limit):
    """x scaled to norm ``limit`` where longer (direction kept); NaN-free."""
    n, n_safe = _safe_norm(x)
    return x * jnp.where(n > limit, limit / n_safe, 1.0)


def _target_found(target: TargetObs):
    """() bool: found, with finite uv and a finite positive depth."""
    return (jnp.asarray(target.found, bool) & jnp.all(jnp.isfinite(target.uv))
            & jnp.isfinite(target.d) & (target.d > 0))


def attractive_displacement(target: TargetObs, e_cam, r_wrist, camera: CameraParams):
    """Eq (1) + S_att: [R_wrist (t - e), R_wrist [0, theta_T, phi_T]] -> s_att (6,) in B0; zeros if not found."""
    found = _target_found(target)
    uv = jnp.where(found, jnp.asarray(target.uv, jnp.float32), 0.0)
    d = jnp.where(found, jnp.asarray(target.d, jnp.float32), 0.0)
    t_cam = backproject(uv[0], uv[1], d, camera)
    d_te = t_cam - jnp.asarray(e_cam, jnp.float32)
    r_cam = jnp.stack([jnp.zeros_like(d), jnp.asarray(target.theta, jnp.float32),
                       jnp.asarray(target.phi, jnp.float32)])
    r_cam = jnp.where(found & jnp.all(jnp.isfinite(r_cam)), r_cam, 0.0)
    r_wrist = jnp.asarray(r_wrist, jnp.float32)
    s_att = jnp.concatenate([r_wrist @ d_te, r_wrist @ r_cam])
    return jnp.where(found, s_att, 0.0)


def target_velocity(s_att, e_r, t, state: AttractiveState, params: PlannerParams):
    """Eq (2): T_v = dS_att/dt + dE_R/dt (6,) by finite differences; zero without a usable previous step."""
    dt = jnp.asarray(t, jnp.float32) - state.t
    usable = jnp.asarray(state.valid, bool) & (dt > 0) & (dt <= _STALE_FACTOR * params.dt_plan)
    dt_safe = jnp.where(usable, dt, 1.0)
    e_r = jnp.asarray(e_r, jnp.float32)
    d_rot = _so3_log(_so3_exp(e_r[3:]) @ _so3_exp(state.e_r[3:]).T)
    d_e = jnp.concatenate([e_r[:3] - state.e_r[:3], d_rot])
    t_v = (jnp.asarray(s_att, jnp.float32) - state.s_att + d_e) / dt_safe
    return jnp.where(usable, t_v, 0.0)


def attractive_vector(target: TargetObs, e_cam, r_wrist, e_r, t, state: AttractiveState,
                      params: PlannerParams, camera: CameraParams):
    """Eq (3): S_attf = S_att + alpha T_v, V_attf = clip(S_attf / dt_plan) -> (v_attf (6,), s_attf (6,), state)."""
    found = _target_found(target)
    e_r = jnp.asarray(e_r, jnp.float32)
    t = jnp.asarray(t, jnp.float32)
    s_att = attractive_displacement(target, e_cam, r_wrist, camera)
    t_v = target_velocity(s_att, e_r, t, state, params)
    s_attf = jnp.where(found, s_att + params.alpha * t_v, 0.0)
    v = s_attf / jnp.where(params.dt_plan > 0, params.dt_plan, 1.0)
    v_attf = jnp.concatenate([_clip_norm(v[:3], params.v_max), _clip_norm(v[3:], params.omega_max)])
    new_state = AttractiveState(s_att=s_att, e_r=e_r, t=t, valid=found)
    return v_attf, s_attf, new_state
