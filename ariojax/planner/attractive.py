"""Sec. III-A, eqs (1)-(3): the attractive action (D(T, E), S_att, target velocity T_v, V_attf).

Reading (docs/architecture.md, "Reading the paper"): t = backproject(target.uv, target.d) in the
camera frame, D(T, E) = t - e (eq 1); S_att_trans = R_wrist D and S_att_rot = R_wrist r_cam with
r_cam = [psi_T = 0, theta_T, phi_T] (a camera-frame rotation vector), both in B0. Eq (2): T_v =
dS_att/dt + dE_R/dt by finite differences between planner steps; the rotational part of dE_R is the
rotation vector of R(e_r) R(e_r_prev)^T. T_v is zero when the previous step had no target, or when
dt <= 0 or dt > 4 dt_plan (a stale memory). Eq (3): S_attf = S_att + alpha T_v (V_n, the noise, is
modelled in the simulated sensor); V_attf = S_attf / dt_plan, translation clipped to norm v_max and
rotation to omega_max, directions kept. A target that is not found, or has a non-finite pixel centre
or a non-positive / non-finite depth, gives zeros and an invalid state. With ``look_at`` theta_T is the
target's bearing (``bearing``) instead of the measured tilt.

Eq (2)'s finite differences are noisy (the visible part of a target changes as the camera moves); the
velocity the decision follows is kept apart (``kept_velocity``): an alpha-beta filter of the target's
position in B0 over the frames that measure it well.
"""

from __future__ import annotations

import jax.numpy as jnp

from ariojax.camera import backproject
from ariojax.jmath import clip_norm, so3_exp, so3_log
from ariojax.params import CameraParams, PlannerParams
from ariojax.planner.types import AttractiveState, TargetObs

_STALE_FACTOR = 4.0     # memory older than this many planner periods is not differenced
TV_MARGIN = 0.05        # the kept T_v is updated only while the target is this far beyond d_min, m
TV_BLEND = 0.7          # low-pass weight of a new rotational T_v in the kept estimate
TV_ALPHA = 0.5          # alpha-beta filter of the kept target position: position gain
TV_BETA = 0.2           # and velocity gain
TV_HOLD_S = 2.0         # the kept T_v is dropped (zero) this long after its last update, s


def _target_found(target: TargetObs):
    """() bool: found, with finite uv and a finite positive depth."""
    return (jnp.asarray(target.found, bool) & jnp.all(jnp.isfinite(target.uv))
            & jnp.isfinite(target.d) & (target.d > 0))


ELONGATION = 1.2   # a target whose length is below 1.2 x its width has no in-plane angle to align


def grasp_roll(target: TargetObs):
    """The in-plane angle phi_T of S_att_rot: wrist roll that puts the jaws across the target, rad.

    TargetObs.phi is the major axis' angle in the image (u right, v down; an upright bottle gives
    pi/2). The jaws close along the camera x axis, so they are across the target when its major axis
    lies along the image v axis: phi_T = wrap(phi - pi/2) into [-pi/2, pi/2). A blob without a clear
    major axis (length < ELONGATION x width) asks for no roll.
    """
    phi = jnp.asarray(target.phi, jnp.float32) - 0.5 * jnp.pi
    phi = phi - jnp.pi * jnp.floor((phi + 0.5 * jnp.pi) / jnp.pi)
    wh = jnp.asarray(target.wh, jnp.float32)
    return jnp.where(wh[0] > ELONGATION * wh[1], phi, 0.0)


def bearing(target: TargetObs, camera: CameraParams):
    """(pitch, yaw) () rad that turn the optical axis onto the target's centre pixel: about camera x by
    -atan((v - cy) / fy), about camera y by atan((u - cx) / fx)."""
    uv = jnp.asarray(target.uv, jnp.float32)
    return -jnp.arctan((uv[1] - camera.cy) / camera.fy), jnp.arctan((uv[0] - camera.cx) / camera.fx)


def attractive_displacement(target: TargetObs, e_cam, r_wrist, camera: CameraParams, look_at=0.0):
    """Eq (1) + S_att: [R_wrist (t - e), R_wrist [0, theta_T, phi_T]] -> s_att (6,) in B0; zeros if not found.

    ``look_at`` = 1: theta_T is the target's bearing (``bearing``'s yaw) instead of the measured surface
    tilt (a plane fit on a partly hidden or round target can point anywhere)."""
    found = _target_found(target)
    uv = jnp.where(found, jnp.asarray(target.uv, jnp.float32), 0.0)
    d = jnp.where(found, jnp.asarray(target.d, jnp.float32), 0.0)
    t_cam = backproject(uv[0], uv[1], d, camera)
    d_te = t_cam - jnp.asarray(e_cam, jnp.float32)
    theta = jnp.where(jnp.asarray(look_at) > 0.5, bearing(target, camera)[1], jnp.asarray(target.theta, jnp.float32))
    r_cam = jnp.stack([jnp.zeros_like(d), theta, grasp_roll(target)])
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
    d_rot = so3_log(so3_exp(e_r[3:]) @ so3_exp(state.e_r[3:]).T)
    d_e = jnp.concatenate([e_r[:3] - state.e_r[:3], d_rot])
    t_v = (jnp.asarray(s_att, jnp.float32) - state.s_att + d_e) / dt_safe
    return jnp.where(usable, t_v, 0.0)


def attractive_vector(target: TargetObs, e_cam, r_wrist, e_r, t, state: AttractiveState,
                      params: PlannerParams, camera: CameraParams, base_shift=None):
    """Eq (3): S_attf = S_att + alpha T_v, V_attf = clip(S_attf / dt_plan) -> (v_attf (6,), s_attf (6,), state).

    The new state also carries the kept target velocity ``t_v`` (6,) the decision follows (``kept_velocity``);
    ``base_shift`` (3,): the base's commanded motion in B0 since the last step (the kept position follows it).
    """
    found = _target_found(target)
    e_r = jnp.asarray(e_r, jnp.float32)
    t = jnp.asarray(t, jnp.float32)
    s_att = attractive_displacement(target, e_cam, r_wrist, camera, params.look_at)
    t_v = target_velocity(s_att, e_r, t, state, params)
    s_attf = jnp.where(found, s_att + params.alpha * t_v, 0.0)
    v = s_attf / jnp.where(params.dt_plan > 0, params.dt_plan, 1.0)
    v_attf = jnp.concatenate([clip_norm(v[:3], params.v_max), clip_norm(v[3:], params.omega_max)])
    shift = jnp.zeros(3, jnp.float32) if base_shift is None else jnp.asarray(base_shift, jnp.float32)
    x_f, t_v_kept, t_m, f_on = kept_velocity(target, e_r[:3] + s_att[:3], t_v, t, state, shift, params, camera)
    new_state = AttractiveState(s_att=s_att, e_r=e_r, t=t, valid=found, t_v=t_v_kept, t_v_t=t_m, x_f=x_f,
                                f_on=f_on, seen=jnp.asarray(state.seen, bool) | is_measurement(target, camera))
    return v_attf, s_attf, new_state


def is_measurement(target: TargetObs, camera: CameraParams):
    """() bool: the target is seen whole across (no mask pixel in the image's first or last column) and
    clear of the camera's blind zone (depth >= d_min + TV_MARGIN), so its measured centre is usable."""
    mask = jnp.asarray(target.mask, bool)
    inside = ~(jnp.any(mask[:, 0]) | jnp.any(mask[:, -1]))
    return _target_found(target) & (jnp.asarray(target.d, jnp.float32) >= camera.d_min + TV_MARGIN) & inside


def kept_velocity(target: TargetObs, z, t_v, t, state: AttractiveState, shift, params: PlannerParams,
                  camera: CameraParams):
    """The target velocity kept between steps -> (x_f (3,), t_v (6,), t_v_t (), f_on () bool).

    A measurement is a step that sees the target whole across (no mask pixel in the image's first or last
    column) and clear of the camera's blind zone (depth >= d_min + TV_MARGIN): nearer, or cut by a border,
    the visible part of the target changes and its measured centre moves. The translation comes from an
    alpha-beta filter of the target's position z (3,) in B0 (gains TV_ALPHA, TV_BETA; the kept position
    follows the base's commanded motion ``shift``); a measurement restarts it (at z, at rest) when the
    estimate is off or its last measurement is not within (0, TV_HOLD_S] ago. Without a measurement the
    estimate is kept, then dropped (zero, off) TV_HOLD_S after the last one. The rotation part is eq (2)'s,
    low-passed (TV_BLEND) on each measurement. Both are bounded by v_max and omega_max.
    """
    measured = is_measurement(target, camera)
    t_last = jnp.asarray(state.t_v_t, jnp.float32)
    gap = t - t_last
    fresh = jnp.asarray(state.f_on, bool) & (gap > 0) & (gap <= TV_HOLD_S)
    x_prev = jnp.asarray(state.x_f, jnp.float32) - shift
    v_prev = jnp.asarray(state.t_v, jnp.float32)
    gap_safe = jnp.where(gap > 0, gap, 1.0)
    pred = x_prev + v_prev[:3] * gap_safe
    r = jnp.asarray(z, jnp.float32) - pred
    x_upd = jnp.where(fresh, pred + TV_ALPHA * r, z)
    v_upd = jnp.where(fresh, v_prev[:3] + TV_BETA * r / gap_safe, 0.0)
    rot = v_prev[3:] + TV_BLEND * (t_v[3:] - v_prev[3:])
    stale = ~(jnp.asarray(state.f_on, bool) & (gap <= TV_HOLD_S))
    x_f = jnp.where(measured, x_upd, x_prev)
    v_t = jnp.where(measured, v_upd, jnp.where(stale, 0.0, v_prev[:3]))
    v_r = jnp.where(measured, rot, jnp.where(stale, 0.0, v_prev[3:]))
    t_v_out = jnp.concatenate([clip_norm(v_t, params.v_max), clip_norm(v_r, params.omega_max)])
    return x_f, t_v_out, jnp.where(measured, t, t_last), measured | ~stale
