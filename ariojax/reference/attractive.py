"""NumPy reference of Sec. III-A, eqs (1)-(3): D(T, E), S_att, the target velocity T_v, V_attf.

Float64, following docs/architecture.md ("Reading the paper") and the docstrings of
:mod:`ariojax.planner.attractive`, independently of the JAX code; rotations are composed as unit quaternions
here (the JAX code uses rotation matrices). The kept target velocity (``kept_velocity``) is the
alpha-beta filter written out with plain branches. Same signatures as :mod:`ariojax.planner.attractive`,
NumPy in and out.
"""

from __future__ import annotations

import numpy as np

from ariojax.npmath import clip_norm, quat_from_rotvec, quat_mul, rotvec_from_quat
from ariojax.params import CameraParams, PlannerParams
from ariojax.planner.types import AttractiveState, TargetObs

TV_MARGIN = 0.05
TV_BLEND = 0.7
TV_ALPHA = 0.5
TV_BETA = 0.2
TV_HOLD_S = 2.0


def relative_rotvec(r_now, r_prev) -> np.ndarray:
    """Rotation vector of R(r_now) R(r_prev)^T (B0-frame rotation from the previous pose)."""
    q_prev = quat_from_rotvec(r_prev)
    q_prev_inv = q_prev * np.array([1.0, -1.0, -1.0, -1.0])
    return rotvec_from_quat(quat_mul(quat_from_rotvec(r_now), q_prev_inv))


def _target_found(target: TargetObs) -> bool:
    """Found and with a finite, positive depth and finite pixel centre."""
    uv = np.asarray(target.uv, dtype=np.float64)
    d = float(target.d)
    return bool(target.found) and bool(np.all(np.isfinite(uv))) and np.isfinite(d) and d > 0


def bearing(target: TargetObs, camera: CameraParams) -> tuple[float, float]:
    """(pitch, yaw) rad turning the optical axis onto the target's centre pixel (about camera x, camera y)."""
    u, v = np.asarray(target.uv, dtype=np.float64)
    return -np.arctan((v - float(camera.cy)) / float(camera.fy)), np.arctan((u - float(camera.cx)) / float(camera.fx))


def jaw_roll(target: TargetObs) -> float:
    """phi_T: the roll that puts the jaws (camera x) across the target's major axis (at target.phi, an
    upright target at pi/2), wrapped into [-pi/2, pi/2); 0 for a blob no longer than 1.2 x its width."""
    wh = np.asarray(target.wh, dtype=np.float64)
    return (float(target.phi) - np.pi / 2 + np.pi / 2) % np.pi - np.pi / 2 if wh[0] > 1.2 * wh[1] else 0.0


def attractive_displacement(target: TargetObs, e_cam, r_wrist, camera: CameraParams, look_at=0.0) -> np.ndarray:
    """Eq (1) and S_att: [R_wrist (t - e), R_wrist [0, theta_T, phi_T]] (6,) in B0; zeros if not found;
    ``look_at`` > 0.5: theta_T is the target's bearing (yaw) instead of its measured tilt."""
    if not _target_found(target):
        return np.zeros(6)
    u, v = np.asarray(target.uv, dtype=np.float64)
    d = float(target.d)
    t_cam = np.array([(u - float(camera.cx)) * d / float(camera.fx),
                      (v - float(camera.cy)) * d / float(camera.fy), d])
    r = np.asarray(r_wrist, dtype=np.float64)
    d_te = t_cam - np.asarray(e_cam, dtype=np.float64)            # D(T, E), eq (1)
    roll = jaw_roll(target)
    theta = bearing(target, camera)[1] if float(look_at) > 0.5 else float(target.theta)
    r_cam = np.array([0.0, theta, roll])                           # [psi_T = 0, theta_T, phi_T]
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


def kept_velocity(target: TargetObs, z, t_v, t, state: AttractiveState, shift, params: PlannerParams,
                  camera: CameraParams):
    """The kept target velocity -> (x_f (3,), t_v (6,), t_v_t, f_on).

    A measurement: the target found, at depth >= d_min + TV_MARGIN, no mask pixel in the first or last
    image column. Translation: an alpha-beta filter of the position z (3,) in B0, the kept position moved
    by -shift first; restarted (at z, at rest) when the estimate is off or its last measurement is not in
    (0, TV_HOLD_S] ago. Rotation: eq (2)'s, low-passed by TV_BLEND. Without a measurement the estimate is
    kept for TV_HOLD_S, then dropped. Clipped to v_max and omega_max.
    """
    x_prev = np.asarray(state.x_f, np.float64) - np.asarray(shift, np.float64)
    v_prev = np.asarray(state.t_v, np.float64)
    t_last = float(state.t_v_t)
    gap = float(t) - t_last
    on = bool(state.f_on)
    mask = None if getattr(target, "mask", None) is None else np.asarray(target.mask, bool)
    whole = mask is None or not (mask[:, 0].any() or mask[:, -1].any())
    measured = _target_found(target) and float(target.d) >= float(camera.d_min) + TV_MARGIN and whole
    if measured:
        z = np.asarray(z, np.float64)
        if on and 0.0 < gap <= TV_HOLD_S:
            pred = x_prev + v_prev[:3] * gap
            x_f = pred + TV_ALPHA * (z - pred)
            v = v_prev[:3] + TV_BETA * (z - pred) / gap
        else:
            x_f, v = z.copy(), np.zeros(3)
        w = v_prev[3:] + TV_BLEND * (np.asarray(t_v, np.float64)[3:] - v_prev[3:])
        t_m, f_on = float(t), True
    else:
        x_f, t_m = x_prev, t_last
        f_on = on and gap <= TV_HOLD_S
        v, w = (v_prev[:3].copy(), v_prev[3:].copy()) if f_on else (np.zeros(3), np.zeros(3))
    return (x_f, np.concatenate([clip_norm(v, float(params.v_max)), clip_norm(w, float(params.omega_max))]),
            t_m, f_on)


def attractive_vector(target: TargetObs, e_cam, r_wrist, e_r, t, state: AttractiveState,
                      params: PlannerParams, camera: CameraParams, base_shift=None):
    """Eq (3) -> (v_attf (6,), s_attf (6,), new AttractiveState with the kept velocity)."""
    e_r = np.asarray(e_r, dtype=np.float64)
    shift = np.zeros(3) if base_shift is None else np.asarray(base_shift, np.float64)
    found = _target_found(target)
    s_att = attractive_displacement(target, e_cam, r_wrist, camera, params.look_at) if found else np.zeros(6)
    t_v = target_velocity(s_att, e_r, t, state, params)
    x_f, t_v_kept, t_m, f_on = kept_velocity(target, e_r[:3] + s_att[:3], t_v, t, state, shift, params, camera)
    mask = None if getattr(target, "mask", None) is None else np.asarray(target.mask, bool)
    whole = mask is None or not (mask[:, 0].any() or mask[:, -1].any())
    measured = found and float(target.d) >= float(camera.d_min) + TV_MARGIN and whole
    new = AttractiveState(s_att=s_att, e_r=e_r, t=float(t), valid=found, t_v=t_v_kept, t_v_t=t_m, x_f=x_f,
                          f_on=f_on, seen=bool(getattr(state, "seen", False)) or measured)
    if not found:
        return np.zeros(6), np.zeros(6), new
    s_attf = s_att + float(params.alpha) * t_v                   # eq (3), V_n lives in the sensor
    v = s_attf / float(params.dt_plan)
    v_attf = np.concatenate([clip_norm(v[:3], float(params.v_max)),
                             clip_norm(v[3:], float(params.omega_max))])
    return v_attf, s_attf, new
