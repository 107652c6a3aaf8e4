"""Motion decision, Sec. III-C: eqs (7)-(10), the external command, the base motion and the phases.

Poses are ``[p (3,), rotation vector (3,)]`` in B0; velocities ``[v (3,), omega (3,)]`` in B0. Each switch
below is a PlannerParams field; its paper value (``scenarios/params/paper.toml``) gives the paper's reading.

**Servo** (:func:`servo`): a displacement still to go ``s`` (6,) becomes the twist
``att_gain (s - lat_comp min(alpha, dt_plan) V_prev) / dt_plan + vel_ff v_ff``, clipped (translation to
v_max, rotation to omega_max): ``V_prev`` is the previous step's V_p (the command in flight during the
latency), ``v_ff`` the target velocity the decision follows (``step.target_motion`` of the kept velocity,
``attractive.kept_velocity``): translation and rotation in APPROACH (translation only while a gap
orientation is held), translation only in GRASP_APPROACH; the other servoed goals have none. The paper
(``att_gain`` 1, the rest 0) commands ``s / dt_plan``, which with one period of latency oscillates.

Inputs: :func:`decide` takes the state and a :class:`DecisionInputs` (the sanitized Observation, its
Kinematics, an :class:`Attraction`, a :class:`Repulsion` and the EscapeResult), all of fixed shapes.

Phases (``types.Mode``), evaluated once per planner step by :func:`next_mode`:

- SEARCH: target not found; with ``lost_retrace``, when it was lost in GRASP_APPROACH, first back along the
  recorded approach path (``path_p``, newest first, each waypoint within ``path_tol``, with the orientation E
  had there; the path shortens behind E); then eq (9) toward ``P_ext`` (``obs.p_ext`` when ``has_p_ext``, else the home
  pose: ``robot.q_home`` through the kinematics with the current base yaw; with ``search_turn`` a target
  measured before is looked for where it was last estimated: the home pose turned toward it), plus
  repulsion, eq (10).
- APPROACH: target found; ``V_p = servo(S_attf) + [V_repf; 0]``, eq (10). With ``rep_hold`` the part of the
  attraction toward the obstacle (against V_repf) is removed in proportion to |V_repf| (fully at V_m / 2).
- ESCAPE: the escape module reports a local minimum; ``V_p`` is its Table I vector (eqs 7, 8), attraction
  ignored. The paper: the vector is replayed for ``escape_hold_s``, then re-evaluated. ``lm_test`` = 1: a
  ROTATE servoes the wrist to the gap's orientation (``hold_r``: turned by phi_gap about the optical axis
  and, with ``gap_level``, its approach axis levelled) and ends within ROT_TOL of it; UP / LEFT / RIGHT
  servo E to a goal point (``esc_goal``: E where the escape began plus ``EscapeResult.disp``, Table I's
  displacement scaled by ``escape.line_scale``) at most ``min(v_max, v_escape)`` fast with the repulsion
  added, while the corridor is blocked, UP turning the camera onto the target's bearing (and the jaws
  across it, phi_T about the optical axis) meanwhile;
  reaching the goal (within ``grasp_tol``) ends the escape; once the corridor is clear, E waits in place
  (repulsion only) until it has been clear for ``clear_hold_s``; an escape lasts at most
  ``escape_hold_s``. A ROTATE's orientation is then held (``hold_on``) through APPROACH and
  GRASP_APPROACH until the camera (the back of the palm) is ``rot_pass`` past the plane of the nearest
  blocking point, horizontally along the approach.
- GRASP_APPROACH: entered when the target is found, ``|D(T, E)| < d_g`` (measured from E, or with
  ``dg_from_camera`` = 1 from E_D at depth 0, i.e. (e_x, e_y, 0) in the camera frame; in general from
  (e_x, e_y, (1 - dg_from_camera) e_z)), the way is clear and the followed target velocity's translation
  is at most ``ga_max_speed``. Clear: ``d_min >= ga_clear |D(T, E)|`` (d_min: |o - e| of eq (6)'s closest
  obstacle point; |D(T, E)| measured as for d_g), or with ``lm_test`` = 1 instead the corridor
  (``corridor``) not blocked. The grasp point is fixed in B0 on entry (:func:`grasp_point`: the
  target point nearest E, or with ``grasp_aim`` a on the line of sight through the target's centre, a
  target widths beyond its median depth); with ``ga_track`` it is re-measured while the target is seen
  beyond d_min + TRACK_MARGIN (with ``track_whole``: and measured whole, :func:`whole_blob`) and otherwise moved with the kept target velocity (``vel_ff`` dt_plan T_v per
  step). E servoes to it with no repulsion, the base still; the orientation is held (the paper) or, with
  ``lm_test`` = 1, servoed to ``grasp_r`` (the attraction's orientation when the target was last seen,
  the gap's while ``hold_on``). With ``ga_abort`` the phase is left (for the phase the other inputs
  give) when the target is out of view (no mask pixel), its seen centre lies more than ``ga_leave`` from
  the grasp point along the image's u axis (at the grasp point's depth, with the grasp point in front of
  the camera), the corridor is blocked (``lm_test`` = 1) or ``ga_timeout_s`` after the phase was entered
  (at the grasp point the jaws close instead); a grasp approach the inputs would give again is entered
  afresh through APPROACH.
- GRASPED: E within ``grasp_tol`` of the grasp point (and, ``lm_test`` = 1, the wrist within
  ``grasp_rot_tol`` of grasp_r with no gap orientation held): the gripper closes (the arm holds still on that
  step, but for the arm-link repulsion). Then, without perception: the paper executes ``P_ext``, without one lifts by LIFT_HEIGHT then
  goes home. With ``retreat``: a lift by ``lift_height`` first in any case (up, or after a ROTATE up
  within the gap's plane: without the part along ``gap_n``), then back along the recorded approach path
  (``path_p``: E's positions in APPROACH / ESCAPE / GRASP_APPROACH every ``path_step``, shifted by the
  base's commanded motion, with the orientations ``path_r`` E had there) raised by the lift, each waypoint
  reached within ``path_tol`` (its orientation restored on the way), then ``P_ext``
  if given, else the path's start raised by the lift (orientation held); with ``mem_on`` the remembered
  obstacles repel meanwhile. With ``regrasp``, a target seen (found) at a depth beyond e_z +
  REGRASP_MARGIN before the lift is done was missed: GRASPED is left (for the phase the other inputs
  give), the jaws open, the approach resumes.

The arm-link repulsion (``repulsive.link_repulsion``, ``v_link``) is added to V_p in every phase. ``V_p``'s
translation is clipped to ``v_max``, its rotation to ``omega_max``.

Base motion: the expected gripper position (the paper: ``E_R + S_attf`` in APPROACH, else ``E_R + V_p
dt_plan``; ``base_goal``: the goal, i.e. the predicted target in APPROACH, the external goal in SEARCH and
GRASPED) is compared with the arm's workspace radius around the arm mount (``robot.arm_mount`` rotated by
the base yaw) on the xy-plane; the forward speed is ``k_base`` times the excess's component along the
heading ``[cos yaw, sin yaw]``, clipped to ``[0, v_base_max]`` (only forward). The base drives in SEARCH,
APPROACH and (without ``retreat``) GRASPED. The arm then solves for ``V_p`` minus the gripper velocity the
base motion causes, so base and arm do not add up twice.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp

from ariojax.camera import backproject, point_cloud, valid_depth_mask
from ariojax.jmath import clip_norm, first_argmin, so3_exp, so3_log, sumsq
from ariojax.kinematics import Kinematics, forward_kinematics
from ariojax.params import CameraParams, PlannerParams, RobotParams, pytree_dataclass
from ariojax.planner.attractive import bearing, grasp_roll
from ariojax.planner.escape import EscapeResult
from ariojax.planner.types import NO_OBSTACLE_DIST, EscapeAction, Mode, Observation, PlannerState, TargetObs

LIFT_HEIGHT = 0.15  # default post-grasp lift above the grasp point, m
ROT_TOL = 0.05      # rad: a ROTATE escape (lm_test = 1) is done when the wrist is this near the gap's angle
REGRASP_MARGIN = 0.1   # m: a target seen this far beyond E after the jaws closed was missed
TRACK_MARGIN = 0.01  # ga_track: the target is tracked while its depth is at least d_min + this, m
TRACK_VALID = 0.9    # track_whole: the share of the target's pixels that must have valid depth


@pytree_dataclass
class Attraction:
    """The attraction's part of the decision's inputs, B0.

    v_attf (6,), s_attf (6,) from eq (3); t_v (6,) the target velocity followed (``step.target_motion``);
    seen () bool the target has been measured, x_f (3,) its last estimate (``search_yaw``).
    """

    v_attf: Any
    s_attf: Any
    t_v: Any = dataclasses.field(default_factory=lambda: jnp.zeros(6, jnp.float32))
    seen: Any = dataclasses.field(default_factory=lambda: jnp.asarray(False))
    x_f: Any = dataclasses.field(default_factory=lambda: jnp.zeros(3, jnp.float32))


@pytree_dataclass
class Repulsion:
    """The repulsion's part of the decision's inputs, B0.

    v_repf (3,) eq (6) after the pivot; d_min () |o - e| of the closest obstacle point of C, m
    (NO_OBSTACLE_DIST: none); v_link (3,) the arm-link repulsion (``repulsive.link_repulsion``).
    """

    v_repf: Any
    d_min: Any = dataclasses.field(default_factory=lambda: jnp.asarray(NO_OBSTACLE_DIST, jnp.float32))
    v_link: Any = dataclasses.field(default_factory=lambda: jnp.zeros(3, jnp.float32))


@pytree_dataclass
class DecisionInputs:
    """Everything ``decide`` takes besides the state and the configuration.

    obs the sanitized Observation (target, depth (H, W), q (6,), t (), p_ext (6,), has_p_ext ()); kin the
    Kinematics of obs.q; att an Attraction; rep a Repulsion; esc the EscapeResult of this step.
    """

    obs: Observation
    kin: Kinematics
    att: Attraction
    rep: Repulsion
    esc: EscapeResult


@pytree_dataclass
class Decision:
    """The motion decision of one step.

    mode () int32; v_p (6,) potential vector in B0; v_arm (6,) the part the arm solves for (eq 11);
    v_fwd () base forward speed, m/s; v_base (2,) base velocity in B0 xy; gripper () bool (close);
    escape_action () int32, escape_until () s, escape_v_p (6,), grasp_point (3,), lifted () bool:
    the new values of the PlannerState fields of the same names.
    """

    mode: jnp.ndarray
    v_p: jnp.ndarray
    v_arm: jnp.ndarray
    v_fwd: jnp.ndarray
    v_base: jnp.ndarray
    gripper: jnp.ndarray
    escape_action: jnp.ndarray
    escape_until: jnp.ndarray
    escape_v_p: jnp.ndarray
    grasp_point: jnp.ndarray
    lifted: jnp.ndarray
    path_p: jnp.ndarray
    path_r: jnp.ndarray
    path_n: jnp.ndarray
    path_i: jnp.ndarray
    hold_r: jnp.ndarray
    hold_on: jnp.ndarray
    pass_p: jnp.ndarray
    pass_u: jnp.ndarray
    grasp_r: jnp.ndarray
    gap_n: jnp.ndarray
    blocked_t: jnp.ndarray
    esc_goal: jnp.ndarray


def clip_twist(v6, params: PlannerParams) -> jnp.ndarray:
    """Translation clipped to v_max, rotation to omega_max (both norms at once); (6,) -> (6,)."""
    parts = v6.reshape(2, 3)
    n2 = sumsq(parts)
    limit = jnp.stack([jnp.asarray(params.v_max, v6.dtype), jnp.asarray(params.omega_max, v6.dtype)])
    n = jnp.sqrt(jnp.where(n2 > 0, n2, 1.0))
    scale = jnp.where(n2 > 0, jnp.minimum(1.0, limit / n), 1.0)
    return (parts * scale[:, None]).reshape(6)


def pose_error(p_goal, r_goal, p_e, r_e) -> jnp.ndarray:
    """[p_goal - p_E, so3_log(R_goal R_E^T)] (6,): the displacement from E's pose to the goal, B0."""
    return jnp.concatenate([p_goal - p_e, so3_log(jnp.sum(r_goal[:, None, :] * r_e[None, :, :], axis=-1))])


def twist_toward(p_goal, r_goal, p_e, r_e, params: PlannerParams, v_prev=None) -> jnp.ndarray:
    """Eq (9) on matrices: ``servo`` of [p_goal - p_E, so3_log(R_goal R_E^T)] (the paper: divided by dt,
    clipped); (3,), (3,3), (3,), (3,3) -> (6,)."""
    v_prev = jnp.zeros(6, p_e.dtype) if v_prev is None else v_prev
    return servo(pose_error(p_goal, r_goal, p_e, r_e), v_prev, params)


def p_ext_velocity(p_ext, e_r, params: PlannerParams) -> jnp.ndarray:
    """Eq (9): V_atf = (P_ext - E_R)/dt_plan, rotation from so3_log(R_ext R_E^T), clipped; (6,), (6,) -> (6,)."""
    return twist_toward(p_ext[:3], so3_exp(p_ext[3:]), e_r[:3], so3_exp(e_r[3:]), params)


def hold_back(v_att, v_repf, params: PlannerParams) -> jnp.ndarray:
    """V_att (6,) without rep_hold times its part toward the obstacle (against V_repf (3,)), in proportion
    to the repulsion's strength (fully at |V_repf| >= V_m / 2); the rest of V_att is kept."""
    n2 = sumsq(v_repf)
    n = jnp.sqrt(jnp.where(n2 > 0, n2, 1.0))
    unit = jnp.where(n2 > 0, v_repf / n, 0.0)
    toward = jnp.minimum(jnp.dot(v_att[:3], unit), 0.0)
    w = params.rep_hold * jnp.clip(2.0 * jnp.where(n2 > 0, n, 0.0) / params.v_max, 0.0, 1.0)
    return v_att - jnp.concatenate([w * toward * unit, jnp.zeros(3, v_att.dtype)])


def potential_vector(v_atf, v_repf, params: PlannerParams) -> jnp.ndarray:
    """Eq (10): V_p = V_atf + [V_repf; 0], translation clipped to v_max; (6,), (3,) -> (6,)."""
    v = v_atf + jnp.concatenate([v_repf, jnp.zeros(3, v_repf.dtype)])
    return clip_twist(v, params)


def home_kinematics(q, robot: RobotParams, yaw=None) -> Kinematics:
    """The home configuration's kinematics: robot.q_home with the current base yaw (or ``yaw``); (6,) -> Kinematics."""
    return forward_kinematics(home_q(q, robot, yaw), robot)


def home_q(q, robot: RobotParams, yaw=None) -> jnp.ndarray:
    """robot.q_home with the base yaw of q (the home pose turns with the base), or ``yaw`` () rad clipped to the
    yaw joint's limits; (6,) -> (6,)."""
    y = q[0] if yaw is None else jnp.clip(yaw, robot.q_min[0], robot.q_max[0])
    return jnp.asarray(robot.q_home).at[0].set(y)


def search_yaw(q, seen, x_f, new_mode, params: PlannerParams) -> jnp.ndarray:
    """() The home pose's base yaw in SEARCH: toward the target's last estimate x_f (3,) in B0 (from the
    yaw axis at B0's origin) once it has been ``seen`` and with search_turn = 1, else q's."""
    x_f = jnp.asarray(x_f, jnp.float32)
    turn = (params.search_turn > 0.5) & jnp.asarray(seen, bool) & (new_mode == Mode.SEARCH) \
        & (x_f[0] * x_f[0] + x_f[1] * x_f[1] > 1e-6)
    return jnp.where(turn, jnp.arctan2(x_f[1], jnp.where(turn, x_f[0], 1.0)), q[0])


def servo(disp, v_prev, params: PlannerParams, v_ff=None) -> jnp.ndarray:
    """A displacement still to go (6,) in B0 -> twist (6,): att_gain times (disp minus what the command in
    flight still moves during the latency, lat_comp min(alpha, dt_plan) v_prev) per dt_plan, plus vel_ff
    times the feed-forward velocity v_ff (6,), clipped. With att_gain = 1, lat_comp = 0 and vel_ff = 0
    this is the paper's disp / dt_plan."""
    dt = jnp.maximum(params.dt_plan, 1e-6)
    lag = params.lat_comp * jnp.minimum(params.alpha, params.dt_plan)
    ff = 0.0 if v_ff is None else params.vel_ff * v_ff
    return clip_twist(params.att_gain * (disp - lag * v_prev) / dt + ff, params)


def target_distance2(target: TargetObs, e_cam, camera: CameraParams) -> jnp.ndarray:
    """|D(T, E)|^2: squared distance from the target point (uv, d back-projected) to E, camera frame; () m^2."""
    t_cam = backproject(target.uv[0], target.uv[1], target.d, camera)
    return sumsq(t_cam - e_cam)


def target_distance(target: TargetObs, e_cam, camera: CameraParams) -> jnp.ndarray:
    """|D(T, E)|: distance from the target point (uv, d back-projected) to E, camera frame; () m."""
    n2 = target_distance2(target, e_cam, camera)
    return jnp.where(n2 > 0, jnp.sqrt(jnp.where(n2 > 0, n2, 1.0)), 0.0)


def grasp_point(depth, target: TargetObs, e_cam, p_grip, r_wrist, camera: CameraParams,
                aim=0.0, level=0.0) -> jnp.ndarray:
    """The grasp point in B0 (3,). ``aim`` = 0 (the paper): the target-mask pixel's 3-D point closest to E
    (fallback: the target's uv, d). ``aim`` > 0: from the target's centre (uv at its median depth d),
    ``aim`` times its measured width (wh[1] px at depth d) further along the line of sight, or with
    ``level`` = 1 along the line of sight's horizontal part in B0 (an upright target seen from above)."""
    pts = point_cloud(depth, camera)
    ok = target.mask & valid_depth_mask(depth, camera)
    d2 = jnp.where(ok, jnp.sum((pts - e_cam) ** 2, axis=-1), jnp.inf).reshape(-1)
    best = pts.reshape(-1, 3)[first_argmin(d2)]
    centre = backproject(target.uv[0], target.uv[1], target.d, camera)
    nearest = jnp.where(jnp.any(ok), best, centre)
    width = jnp.maximum(target.wh[1], 0.0) * target.d / camera.fx
    ray2 = sumsq(centre)
    ray = centre / jnp.sqrt(jnp.where(ray2 > 0, ray2, 1.0))
    ray_b = r_wrist @ ray
    flat = ray_b * jnp.array([1.0, 1.0, 0.0], ray_b.dtype)
    flat2 = sumsq(flat)
    flat = jnp.where(flat2 > 1e-6, flat / jnp.sqrt(jnp.where(flat2 > 1e-6, flat2, 1.0)), ray_b)
    step = jnp.where(level > 0.5, flat, ray_b)
    x = jnp.where(aim > 0, centre, nearest)
    return p_grip + r_wrist @ (x - e_cam) + jnp.where(aim > 0, aim * width, 0.0) * step


def base_motion(p_expected, q, robot: RobotParams, params: PlannerParams) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Forward speed from the workspace excess along the heading: (3,), (6,) -> (v_fwd (), v_base (2,))."""
    c, s = jnp.cos(q[0]), jnp.sin(q[0])
    heading = jnp.stack([c, s])
    mount = jnp.stack([c * robot.arm_mount[0] - s * robot.arm_mount[1],
                       s * robot.arm_mount[0] + c * robot.arm_mount[1]])
    d = p_expected[:2] - mount
    r2 = sumsq(d)
    r = jnp.sqrt(jnp.where(r2 > 0, r2, 1.0))
    unit = jnp.where(r2 > 0, d / r, 0.0)
    excess = jnp.maximum(jnp.where(r2 > 0, r, 0.0) - params.workspace_radius, 0.0)
    v_fwd = jnp.clip(params.k_base * excess * (unit[0] * c + unit[1] * s), 0.0, robot.v_base_max)
    return v_fwd, v_fwd * heading


def arm_share(v_p, v_base) -> jnp.ndarray:
    """V_p minus the gripper velocity the base translation causes; (6,), (2,) -> (6,)."""
    return v_p - jnp.concatenate([v_base, jnp.zeros(4, v_p.dtype)])


def whole_blob(mask, depth, camera: CameraParams) -> jnp.ndarray:
    """() bool: the target is measured whole: no mask pixel (H, W) on the image border (a blob cut by the
    frame) and at least TRACK_VALID of its pixels with valid depth (none nearer than d_min)."""
    mask = jnp.asarray(mask, bool)
    cut = jnp.any(mask[0]) | jnp.any(mask[-1]) | jnp.any(mask[:, 0]) | jnp.any(mask[:, -1])
    n = jnp.sum(mask)
    n_valid = jnp.sum(mask & valid_depth_mask(depth, camera))
    return ~cut & (n_valid >= TRACK_VALID * n)


def next_mode(mode, found, near, local_min, holding, at_grasp, abort_ga=False, missed=False) -> jnp.ndarray:
    """The phase machine (module docstring); all () -> () int32. ``near``: the target within d_g with
    the way clear (the GRASP_APPROACH entry test, guard included); ``abort_ga``: GRASP_APPROACH is left
    for the phase the other inputs give (APPROACH where they give GRASP_APPROACH); ``missed``: likewise GRASPED (the grasp missed the target)."""
    m = jnp.where(found, Mode.APPROACH, Mode.SEARCH)
    m = jnp.where(found & local_min, Mode.ESCAPE, m)
    m = jnp.where(holding, Mode.ESCAPE, m)
    m = jnp.where(found & near, Mode.GRASP_APPROACH, m)
    in_ga = (mode == Mode.GRASP_APPROACH) & ~jnp.asarray(abort_ga, bool)
    m = jnp.where(in_ga, jnp.where(at_grasp, Mode.GRASPED, Mode.GRASP_APPROACH), m)
    # an abandoned grasp approach the other inputs would give again restarts from APPROACH (a fresh entry)
    m = jnp.where((mode == Mode.GRASP_APPROACH) & ~in_ga & (m == Mode.GRASP_APPROACH), Mode.APPROACH, m)
    m = jnp.where((mode == Mode.GRASPED) & ~jnp.asarray(missed, bool), Mode.GRASPED, m)
    return m.astype(jnp.int32)


def decide(state: PlannerState, inputs: DecisionInputs, robot: RobotParams, params: PlannerParams,
           camera: CameraParams) -> Decision:
    """Eqs (7)-(10), the phases and the base motion of one step (module docstring); ``inputs``: DecisionInputs.
    The home pose's kinematics are computed only when the phase can need them (lax.cond).
    """
    obs, kin, esc = inputs.obs, inputs.kin, inputs.esc
    target, depth, q, t, p_ext, has_p_ext = obs.target, obs.depth, obs.q, obs.t, obs.p_ext, obs.has_p_ext
    v_attf, s_attf, t_v = inputs.att.v_attf, inputs.att.s_attf, inputs.att.t_v
    v_repf, d_min, v_link = inputs.rep.v_repf, inputs.rep.d_min, inputs.rep.v_link
    found = jnp.asarray(target.found, bool)
    mode = jnp.asarray(state.mode, jnp.int32)
    p_e = kin.p_grip
    t_v_in = jnp.asarray(t_v, p_e.dtype)
    e_ref = robot.e_cam * jnp.stack([1.0, 1.0, 1.0 - params.dg_from_camera]).astype(robot.e_cam.dtype)
    dist2 = target_distance2(target, e_ref, camera)
    d_min = jnp.asarray(d_min, dist2.dtype)
    corridor = params.lm_test > 0.5
    blocked = jnp.asarray(esc.blocked, bool)
    clear = d_min * d_min >= params.ga_clear ** 2 * dist2          # the way to the target is clear
    clear = jnp.where(corridor, ~blocked, clear)                   # lm_test = 1: the corridor is clear
    slow = sumsq(t_v_in[:3]) <= params.ga_max_speed ** 2                 # a target moving faster is followed
    near = (dist2 < params.d_g ** 2) & clear & slow
    # an escape is held for escape_hold_s (the paper); with lm_test = 1 at most that long, and only while it
    # is still needed: ROTATE until the wrist has turned onto the gap, the others while the corridor is blocked
    rot_err2 = sumsq(so3_log(so3_exp(state.hold_r) @ kin.r_grip.T))
    # (and, with clear_hold_s, until the corridor has stayed clear that long: an obstacle that moved out of
    # it may still be beside it)
    # an UP / LEFT / RIGHT escape (lm_test = 1) moves to a goal point, Table I's displacement from where it
    # began, and ends there even if the corridor is still blocked (the next escape starts from there)
    reached = sumsq(state.esc_goal - p_e) < params.grasp_tol ** 2
    recent = (blocked & ~reached) | (~blocked & (t - state.blocked_t < params.clear_hold_s))
    needed = jnp.where(state.escape_action == EscapeAction.ROTATE, rot_err2 > ROT_TOL ** 2, recent)
    holding = (mode == Mode.ESCAPE) & (t < state.escape_until) & (~corridor | needed)
    at_grasp = sumsq(state.grasp_point - p_e) < params.grasp_tol ** 2
    # lm_test = 1: the jaws close only once the wrist has turned to the grasp orientation (off the gap's)
    ga_rot_err2 = sumsq(so3_log(so3_exp(state.grasp_r) @ kin.r_grip.T))
    at_grasp = at_grasp & (~corridor | (~state.hold_on & (ga_rot_err2 < params.grasp_rot_tol ** 2)))
    # an abortable grasp approach: left when the target is out of view (no mask pixel at all: not merely
    # too near for depth), when the corridor to it is blocked (lm_test = 1) or after ga_timeout_s
    gone = ~jnp.any(jnp.asarray(target.mask, bool))
    # ... or when the target seen (its mask, depth or not) has moved off the grasp point sideways by ga_leave
    g_cam = kin.r_cam.T @ (state.grasp_point - kin.p_cam)
    g_z = jnp.maximum(g_cam[2], 1e-3)
    u_g = camera.fx * g_cam[0] / g_z + camera.cx
    off = jnp.abs(target.uv[0] - u_g) * g_z / camera.fx
    left = ~gone & (g_cam[2] > 1e-3) & (off > params.ga_leave)
    # (a timed-out approach at its grasp point closes the jaws instead)
    abort_ga = (params.ga_abort > 0.5) & (gone | left | (corridor & blocked)
                                          | ((t - state.mode_t > params.ga_timeout_s) & ~at_grasp))
    # a missed grasp (regrasp = 1): after the jaws closed, the target is still seen beyond the gripper (a
    # held target is too near for the camera's depth); the jaws open and the approach resumes
    missed = (params.regrasp > 0.5) & (mode == Mode.GRASPED) & found & ~state.lifted \
        & (target.d > robot.e_cam[2] + REGRASP_MARGIN)
    new_mode = next_mode(mode, found, near, jnp.asarray(esc.local_minimum, bool), holding, at_grasp, abort_ga,
                         missed)

    # escape bookkeeping: a new action starts when ESCAPE is entered without a hold running
    start_escape = (new_mode == Mode.ESCAPE) & ~holding
    escaping = new_mode == Mode.ESCAPE
    esc_v_p = jnp.where(start_escape, esc.v_p, jnp.where(escaping, state.escape_v_p, 0.0))
    esc_action = jnp.where(start_escape, esc.action,
                           jnp.where(escaping, state.escape_action, EscapeAction.NONE)).astype(jnp.int32)
    esc_until = jnp.where(start_escape, t + params.escape_hold_s, state.escape_until)
    esc_goal = jnp.where(start_escape, p_e + esc.disp, state.esc_goal)
    # lm_test = 1: a ROTATE turns the wrist onto the gap (about the optical axis by phi_gap) and that
    # orientation is held through the gap, until E is rot_pass beyond the nearest blocking point's depth
    start_rot = start_escape & (esc.action == EscapeAction.ROTATE) & corridor
    r_axis = kin.r_cam[:, 2]
    r_turn = so3_exp(r_axis * esc.phi_gap)
    # gap_level: the approach axis is also levelled, so the arm (in a vertical plane through the shoulder)
    # crosses the gap near the gripper's height
    flat = r_axis - r_axis[2] * jnp.array([0.0, 0.0, 1.0], r_axis.dtype)
    flat = flat / jnp.sqrt(jnp.maximum(sumsq(flat), 1e-12))
    tilt_axis = jnp.cross(r_axis, flat)
    tilt_s = jnp.sqrt(jnp.maximum(sumsq(tilt_axis), 1e-12))
    tilt = jnp.arctan2(tilt_s, jnp.dot(r_axis, flat))
    r_level = so3_exp(jnp.where(tilt_s > 1e-6, tilt_axis / tilt_s, 0.0) * tilt * params.gap_level)
    hold_r = jnp.where(start_rot, so3_log(r_level @ r_turn @ kin.r_grip), state.hold_r)
    # the gap's normal in B0 (across its long axis), remembered for the lift
    c_phi, s_phi = jnp.cos(esc.phi_gap), jnp.sin(esc.phi_gap)
    gap_n = jnp.where(start_rot, kin.r_cam @ jnp.stack([-s_phi, c_phi, 0.0]).astype(p_e.dtype), state.gap_n)
    pass_p = jnp.where(start_rot, kin.p_cam + r_axis * esc.z_block, state.pass_p)
    pass_u = jnp.where(start_rot, r_axis, state.pass_u)
    flat_u = pass_u - pass_u[2] * jnp.array([0.0, 0.0, 1.0], pass_u.dtype)
    flat_u = flat_u / jnp.sqrt(jnp.maximum(sumsq(flat_u), 1e-12))
    passed = jnp.dot(kin.p_cam - pass_p, flat_u) > params.rot_pass      # (the camera sits at the palm's back)
    hold_on = jnp.where(start_rot, True, state.hold_on & ~passed & (new_mode != Mode.SEARCH)
                        & (new_mode != Mode.GRASPED))

    # grasp point: fixed on entering GRASP_APPROACH; with ga_track it follows the target while the target
    # is seen clear of the camera's blind zone (computed only then)
    enter_ga = (new_mode == Mode.GRASP_APPROACH) & (mode != Mode.GRASP_APPROACH)
    in_range = found & (target.d >= camera.d_min + TRACK_MARGIN)       # seen beyond the camera's blind zone
    seen = in_range & ((params.track_whole < 0.5) | whole_blob(target.mask, depth, camera))
    track = (new_mode == Mode.GRASP_APPROACH) & (mode == Mode.GRASP_APPROACH) & seen & (params.ga_track > 0.5)
    t_v_now = t_v_in
    t_v = jnp.concatenate([t_v_in[:3], jnp.zeros(3, p_e.dtype)])
    drift = jnp.where(mode == Mode.GRASP_APPROACH, params.vel_ff * params.dt_plan, 0.0) * t_v[:3]
    gp = jax.lax.cond(enter_ga | track,
                      lambda: grasp_point(depth, target, robot.e_cam, p_e, kin.r_cam, camera, params.grasp_aim,
                                          params.aim_level),
                      lambda: state.grasp_point + drift)

    # the external command (eq 9): SEARCH -> P_ext or home. GRASPED (paper): P_ext, else lift then home;
    # with ``retreat``: lift first in any case, then back along the recorded path (raised by the lift),
    # then P_ext if given, else hold at the path's start. Only SEARCH (target not found) and the grasp
    # phases use it: computed under lax.cond
    grasped_before = mode == Mode.GRASPED
    lift_h = jnp.where(params.retreat > 0.5, params.lift_height, LIFT_HEIGHT)
    # with ``retreat``, a lift after passing a gap stays in the gap's plane (up without the part across
    # the gap; straight up when that leaves less than half of it)
    up = jnp.array([0.0, 0.0, 1.0], gp.dtype)
    along = up - jnp.dot(up, gap_n) * gap_n
    lift_dir = jnp.where((params.retreat > 0.5) & (along[2] > 0.5), along / jnp.maximum(along[2], 1e-6), up)
    lift_p = gp + lift_h * lift_dir
    lifted = (state.lifted | (grasped_before & (sumsq(lift_p - p_e) < params.grasp_tol ** 2))) \
        & (new_mode == Mode.GRASPED)
    retreat = params.retreat > 0.5
    use_lift = (new_mode == Mode.GRASPED) & ~lifted & (~has_p_ext | retreat)
    # retrace: the newest waypoint not yet reached (index path_i counts down; -1: the path is done)
    n_path = state.path_p.shape[0]
    up = lift_h * lift_dir
    i_path = jnp.where(lifted & ~state.lifted, state.path_n - 1, state.path_i)
    wp = state.path_p[jnp.clip(i_path, 0, n_path - 1)] + up
    reached = sumsq(wp - p_e) < params.path_tol ** 2
    i_path = jnp.where(lifted & grasped_before & retreat & reached & (i_path >= 0), i_path - 1, i_path)
    wp = state.path_p[jnp.clip(i_path, 0, n_path - 1)] + up
    wp_r = so3_exp(state.path_r[jnp.clip(i_path, 0, n_path - 1)])   # the orientation E had there
    retracing = retreat & lifted & (i_path >= 0)
    # lost_retrace: a target lost in the grasp approach (too near to be seen, or the approach abandoned) is
    # searched for only after E has gone back along the recorded path (where it has been, known clear);
    # the path shortens behind it. Outside SEARCH and GRASPED no retrace is under way (path_i = -1)
    back = params.lost_retrace > 0.5
    i_path = jnp.where(back & (new_mode == Mode.SEARCH) & (mode == Mode.GRASP_APPROACH), state.path_n - 1, i_path)
    i_path = jnp.where((new_mode == Mode.SEARCH) | (new_mode == Mode.GRASPED), i_path, -1)
    s_active = back & (new_mode == Mode.SEARCH) & (i_path >= 0)
    wp_s = state.path_p[jnp.clip(i_path, 0, n_path - 1)]
    i_path = jnp.where(s_active & (sumsq(wp_s - p_e) < params.path_tol ** 2), i_path - 1, i_path)
    s_retracing = s_active & (i_path >= 0)
    wp_s = state.path_p[jnp.clip(i_path, 0, n_path - 1)]
    wp_s_r = so3_exp(state.path_r[jnp.clip(i_path, 0, n_path - 1)])

    def external():
        seen_on, x_seen = inputs.att.seen, inputs.att.x_f
        home = jax.lax.cond(has_p_ext, lambda: kin,
                            lambda: home_kinematics(q, robot, search_yaw(q, seen_on, x_seen, new_mode, params)))
        # the retreat's end without P_ext (after a grasp only: SEARCH goes home)
        at_end = retreat & (new_mode == Mode.GRASPED)
        hold = jnp.where(at_end, state.path_p[0] + up, home.p_grip)
        goal_p = jnp.where(use_lift, lift_p, jnp.where(retracing, wp, jnp.where(
            s_retracing, wp_s, jnp.where(has_p_ext, p_ext[:3], hold))))
        r_ext = jnp.where(has_p_ext, so3_exp(p_ext[3:]), jnp.where(at_end, kin.r_grip, home.r_grip))
        goal_r = jnp.where(use_lift, kin.r_grip, jnp.where(retracing, wp_r, jnp.where(s_retracing, wp_s_r, r_ext)))
        return goal_p, twist_toward(goal_p, goal_r, p_e, kin.r_grip, params, state.v_prev)

    goal_ext, v_ext = jax.lax.cond(~found | (mode >= Mode.GRASP_APPROACH), external,
                                   lambda: (p_e, jnp.zeros(6, p_e.dtype)))

    # V_p of the phase, then one clip (eq 10's sum; eqs 7, 8 and the grasp approach are clipped alike)
    dt = jnp.maximum(params.dt_plan, 1e-6)
    rep = jnp.concatenate([v_repf, jnp.zeros(3, v_repf.dtype)])
    # orientation: held on the gap while hold_on; the grasp approach turns to the orientation the target
    # asked for when it was last seen (lm_test = 1), else holds it (the paper)
    rot_hold = so3_log(so3_exp(hold_r) @ kin.r_grip.T)
    grasp_r = jnp.where((enter_ga | track) & in_range, so3_log(so3_exp(s_attf[3:]) @ kin.r_grip),
                        jnp.where(enter_ga, so3_log(kin.r_grip), state.grasp_r))
    rot_ga = jnp.where(corridor, so3_log(so3_exp(grasp_r) @ kin.r_grip.T), 0.0)
    rot_ga = jnp.where(hold_on, rot_hold, rot_ga)
    v_ga = servo(jnp.concatenate([gp - p_e, rot_ga]), state.v_prev, params, t_v)
    s_att_held = jnp.concatenate([s_attf[:3], jnp.where(hold_on, rot_hold, s_attf[3:])])
    v_att = servo(s_att_held, state.v_prev, params, t_v_now * jnp.where(hold_on, jnp.array([1.0, 1, 1, 0, 0, 0]),
                                                                         1.0))
    v_rot = servo(jnp.concatenate([jnp.zeros(3, p_e.dtype), rot_hold]), state.v_prev, params)
    esc_v_p = jnp.where(escaping & corridor & (esc_action == EscapeAction.ROTATE), v_rot, esc_v_p)
    # (an UP / LEFT / RIGHT escape whose corridor has cleared waits out clear_hold_s in place: repulsion only)
    waiting = escaping & corridor & (esc_action != EscapeAction.ROTATE) & ~blocked
    to_goal = servo(jnp.concatenate([esc_goal - p_e, jnp.zeros(3, p_e.dtype)]), state.v_prev, params)
    to_goal = jnp.concatenate([clip_norm(to_goal[:3], jnp.minimum(params.v_max, params.v_escape)), to_goal[3:]])
    moving = escaping & corridor & (esc_action != EscapeAction.ROTATE) & blocked
    esc_v_p_cmd = jnp.where(waiting, rep, jnp.where(moving, to_goal + rep, esc_v_p))
    # (and, lm_test = 1, an UP escape keeps turning the camera onto the target's bearing, so that it stays in
    # view, and the jaws across the target (phi_T about the optical axis: the 5-DOF arm turns the bearing
    # partly by rolling the wrist, and without it the roll would only accumulate); sideways the arm turns
    # the camera with it, and keeping the bearing would cost the sideways step)
    turn = escaping & corridor & (esc_action == EscapeAction.UP) & found
    pitch, yaw = bearing(target, camera)
    look = servo(jnp.concatenate([jnp.zeros(3, p_e.dtype), kin.r_cam @ jnp.stack([pitch, yaw, grasp_roll(target)])]),
                 state.v_prev, params)
    esc_v_p_cmd = jnp.where(turn, jnp.concatenate([esc_v_p_cmd[:3], look[3:]]), esc_v_p_cmd)
    v_grasped = jnp.where(grasped_before, v_ext + rep * params.mem_on, 0.0)   # (the remembered obstacles)
    v_att = hold_back(v_att, v_repf, params)
    link = jnp.concatenate([jnp.asarray(v_link, p_e.dtype), jnp.zeros(3, p_e.dtype)])
    v_p = clip_twist(jnp.select([new_mode == Mode.SEARCH, new_mode == Mode.APPROACH, new_mode == Mode.ESCAPE,
                                 new_mode == Mode.GRASP_APPROACH],
                                [v_ext + rep, v_att + rep, esc_v_p_cmd, v_ga], v_grasped) + link, params)

    # base motion: toward the expected gripper position (paper), or with ``base_goal`` toward the goal
    # (the predicted target in APPROACH, the external goal in SEARCH / GRASPED)
    p_paper = jnp.where(new_mode == Mode.APPROACH, p_e + s_attf[:3], p_e + v_p[:3] * dt)
    p_goal = jnp.where(new_mode == Mode.APPROACH, p_e + s_attf[:3], goal_ext)
    p_expected = jnp.where(params.base_goal > 0.5, p_goal, p_paper)
    drives = ((new_mode == Mode.SEARCH) | (new_mode == Mode.APPROACH)
              | ((new_mode == Mode.GRASPED) & (params.retreat < 0.5)))   # (the retreat drives the arm only)
    v_fwd, v_base = base_motion(p_expected, q, robot, params)
    v_fwd = jnp.where(drives, v_fwd, 0.0)
    v_base = jnp.where(drives, v_base, 0.0)

    # the path for the retreat: E's positions during the approach, a waypoint every path_step (the
    # newest slot is overwritten once the path is full); shifted by the base's commanded motion
    shift = jnp.concatenate([state.v_base_prev * dt, jnp.zeros(1, p_e.dtype)])
    path_p = state.path_p - shift
    approaching = (new_mode == Mode.APPROACH) | (new_mode == Mode.ESCAPE) | (new_mode == Mode.GRASP_APPROACH)
    last = path_p[jnp.clip(state.path_n - 1, 0, n_path - 1)]
    add = approaching & ((state.path_n == 0) | (sumsq(p_e - last) > params.path_step ** 2))
    slot = jnp.clip(state.path_n, 0, n_path - 1)
    path_p = jnp.where(add, path_p.at[slot].set(p_e), path_p)
    path_r = jnp.where(add, state.path_r.at[slot].set(so3_log(kin.r_grip)), state.path_r)
    path_n = jnp.where(add, jnp.minimum(state.path_n + 1, n_path), state.path_n).astype(jnp.int32)
    path_n = jnp.where(new_mode == Mode.GRASPED, state.path_n, path_n)
    path_n = jnp.where(s_active, jnp.maximum(i_path + 1, 0), path_n).astype(jnp.int32)
    path_p = jnp.where(new_mode == Mode.GRASPED, state.path_p - shift, path_p)

    return Decision(mode=new_mode, v_p=v_p, v_arm=arm_share(v_p, v_base), v_fwd=v_fwd, v_base=v_base,
                    gripper=new_mode == Mode.GRASPED, escape_action=esc_action, escape_until=esc_until,
                    escape_v_p=esc_v_p, grasp_point=gp, lifted=lifted, path_p=path_p, path_r=path_r, path_n=path_n,
                    path_i=jnp.asarray(i_path, jnp.int32), hold_r=hold_r, hold_on=hold_on, pass_p=pass_p,
                    pass_u=pass_u, grasp_r=grasp_r, gap_n=gap_n,
                    blocked_t=jnp.where(blocked, t, state.blocked_t).astype(jnp.float32), esc_goal=esc_goal)
