"""NumPy reference of Sec. III-A, eqs (1)-(3): D(T, E), S_att, the target velocity T_v, V_attf.

Float64, written from DESIGN.md section 3 and docs/architecture.md (not from the JAX code);
rotations are composed as unit quaternions here (the JAX code uses rotation matrices).
Same signatures as :mod:`ariojax.planner.attractive`, NumPy in and out.
"""

from __future__ import annotations

import numpy as np

from ariojax.params import CameraParams, PlannerParams
from ariojax.planner.types import AttractiveState, TargetObs


def _quat_from_rotvec(w) -> np.ndarray:
    """Unit quaternion [w, x, y, z] of a rotation vector (3,)."""
    w = np.asarray(w, dtype=np.float64)
    angle = np.linalg.norm(w)
    if angle < 1e-12:
        return np.concatenate([[1.0], 0.5 * w])
    return np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * w / angle])


def _quat_mul(a, b) -> np.ndarray:
    """Hamilton product a * b."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array([aw * bw - ax * bx - ay * by - az * bz,
                     aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw])


def _rotvec_from_quat(q) -> np.ndarray:
    """Rotation vector (3,) of a unit quaternion, angle in [0, pi]."""
    q = np.asarray(q, dtype=np.float64)
    if q[0] < 0:
        q = -q
    s = np.linalg.norm(q[1:])
    if s < 1e-12:
        return 2.0 * q[1:] / q[0]
    return 2.0 * np.arctan2(s, q[0]) * q[1:] / s


def relative_rotvec(r_now, r_prev) -> np.ndarray:
    """Rotation vector of R(r_now) R(r_prev)^T (B0-frame rotation from the previous pose)."""
    q_prev = _quat_from_rotvec(r_prev)
    q_prev_inv = q_prev * np.array([1.0, -1.0, -1.0, -1.0])
    return _rotvec_from_quat(_quat_mul(_quat_from_rotvec(r_now), q_prev_inv))


def _target_found(target: TargetObs) -> bool:
    """Found and with a finite, positive depth and finite pixel centre."""
    uv = np.asarray(target.uv, dtype=np.float64)
    d = float(target.d)
    return bool(target.found) and bool(np.all(np.isfinite(uv))) and np.isfinite(d) and d > 0


def attractive_displacement(target: TargetObs, e_cam, r_wrist, camera: CameraParams) -> np.ndarray:
    """Eq (1) and S_att: [R_wrist (t - e), R_wrist [0, theta_T, phi_T]] (6,) in B0; zeros if not found."""
    if not _target_found(target):
        return np.zeros(6)
    u, v = np.asarray(target.uv, dtype=np.float64)
    d = float(target.d)
    t_cam = np.array([(u - float(camera.cx)) * d / float(camera.fx),
                      (v - float(camera.cy)) * d / float(camera.fy), d])
    r = np.asarray(r_wrist, dtype=np.float64)
    d_te = t_cam - np.asarray(e_cam, dtype=np.float64)            # D(T, E), eq (1)
    # phi_T: the roll that puts the jaws (camera x) across the target's major axis (at target.phi)
    wh = np.asarray(target.wh, dtype=np.float64)
    roll = (float(target.phi) - np.pi / 2 + np.pi / 2) % np.pi - np.pi / 2 if wh[0] > 1.2 * wh[1] else 0.0
    r_cam = np.array([0.0, float(target.theta), roll])             # [psi_T = 0, theta_T, phi_T]
    if not np.all(np.isfinite(r_cam)):
        r_cam = np.zeros(3)                                       # unknown angles: no rotation
    return np.concatenate([r @ d_te, r @ r_cam])


def target_velocity(s_att, e_r, t, state: AttractiveState, params: PlannerParams) -> np.ndarray:
    """Eq (2): T_v = dS_att/dt + dE_R/dt (6,); zero without a usable previous step."""
    dt = float(t) - float(state.t)
    if not bool(state.valid) or dt <= 0.0 or dt > 4.0 * float(params.dt_plan):
        return np.zeros(6)
    s_att, e_r = np.asarray(s_att, np.float64), np.asarray(e_r, np.float64)
    s_prev, e_prev = np.asarray(state.s_att, np.float64), np.asarray(state.e_r, np.float64)
    de = np.concatenate([e_r[:3] - e_prev[:3], relative_rotvec(e_r[3:], e_prev[3:])])
    return (s_att - s_prev) / dt + de / dt


def _clip_norm(x: np.ndarray, limit: float) -> np.ndarray:
    """x scaled down to norm ``limit`` if longer (direction kept)."""
    n = np.linalg.norm(x)
    return x * (limit / n) if n > limit else x


def attractive_vector(target: TargetObs, e_cam, r_wrist, e_r, t, state: AttractiveState,
                      params: PlannerParams, camera: CameraParams):
    """Eq (3) -> (v_attf (6,), s_attf (6,), new AttractiveState)."""
    e_r = np.asarray(e_r, dtype=np.float64)
    if not _target_found(target):
        return np.zeros(6), np.zeros(6), AttractiveState(s_att=np.zeros(6), e_r=e_r, t=float(t),
                                                         valid=False)
    s_att = attractive_displacement(target, e_cam, r_wrist, camera)
    t_v = target_velocity(s_att, e_r, t, state, params)
    s_attf = s_att + float(params.alpha) * t_v                   # eq (3), V_n lives in the sensor
    v = s_attf / float(params.dt_plan)
    v_attf = np.concatenate([_clip_norm(v[:3], float(params.v_max)),
                             _clip_norm(v[3:], float(params.omega_max))])
    return v_attf, s_attf, AttractiveState(s_att=s_att, e_r=e_r, t=float(t), valid=True)
