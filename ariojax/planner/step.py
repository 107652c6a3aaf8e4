"""plan_step: the one entry point per frame (the contract: docs/architecture.md), composing Secs. III-A to IV.

Order: sanitize the inputs -> forward kinematics (R_wrist, E_R, the joint origins) and the Jacobian ->
attractive vector (eqs 1-3) and the kept target velocity -> the support surface (``corridor``) and the
obstacle memory (``memory``; frozen while the target is held) -> repulsive vector (eqs 4-6) over the
frame's pixels and the remembered points it cannot show (only the memory once the target is held),
pivot, and the arm-link repulsion from the memory -> local-minimum escape (Table I; the corridor ends at
the grasp point during the grasp approach) -> motion decision (eqs 7-10, phases, base motion) -> joint
rates (eq 11, weighted; scaling, range clip) -> wheel speeds -> a final guard that replaces any
non-finite command by zeros (gripper kept). The target velocity the decision follows is the kept one;
with lm_test = 1 in the support's plane when a support was found and zero below TV_DEADBAND
(``target_motion``). The arm-link repulsion takes every remembered point (shown by the frame or not); the
corridor test takes the remembered points the frame cannot show, less those on the support surface.

The camera: ``plan_step`` takes an optional ``camera`` (CameraParams, static sizes); when it is
``None`` it is ``camera_params(W, H)`` from the depth image's shape with the DS325 field of view
(74 x 58 degrees). Pass the wrist camera's own numbers (``ariojax.robot.load_camera_params``) when the
depth comes from that model.

Sanitizing (flagged in ``StepInfo.sanitized``): non-finite depth pixels are invalid pixels, like 0:
every consumer's valid-depth rule rejects them (NaN fails every comparison, +-inf the range), so the
image is not rewritten (that would be one more pass over it); a non-finite joint position -> that
joint's home value; a non-finite time -> the previous step's time; a non-finite
external command -> no external command; a target with a non-finite centre, depth or angle -> not
found. Fixed shapes, no Python branching on traced values: jittable and vmappable over any leading
axis of ``obs``, ``state`` and ``params``; never raises inside jit.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ariojax.jmath import so3_log
from ariojax.kinematics import forward_kinematics, jacobian
from ariojax.params import CameraParams, PlannerParams, RobotParams, camera_params, replace
from ariojax.planner.attractive import attractive_vector
from ariojax.planner.control import joint_rates, wheel_speeds
from ariojax.planner.decision import Attraction, DecisionInputs, Repulsion, decide
from ariojax.planner.escape import escape
from ariojax.camera import valid_depth_mask
from ariojax.planner.corridor import support_height, target_centre as corridor_target
from ariojax.planner.memory import empty_memory, hidden as memory_hidden, to_camera as memory_to_camera
from ariojax.planner.memory import update as update_memory
from ariojax.planner.repulsive import Terms, combine, finish, link_repulsion, pivot, point_terms, repulsive_terms
from ariojax.planner.types import (PATH_SLOTS, AttractiveState, Command, EscapeAction, Mode, Observation,
                                   PivotState, PlannerState, StepInfo, TargetObs)


def init_state(robot: RobotParams) -> PlannerState:
    """The state before the first frame: SEARCH, no memories, gripper open."""
    f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
    return PlannerState(
        att=AttractiveState(s_att=jnp.zeros(6, jnp.float32), e_r=jnp.zeros(6, jnp.float32), t=f32(0.0),
                            valid=jnp.asarray(False)),
        pivot=PivotState(v_rep_r=jnp.zeros(3, jnp.float32), t=f32(0.0), valid=jnp.asarray(False)),
        mode=jnp.asarray(Mode.SEARCH, jnp.int32), escape_action=jnp.asarray(EscapeAction.NONE, jnp.int32),
        escape_until=f32(0.0), grasp_point=jnp.zeros(3, jnp.float32), step=jnp.asarray(0, jnp.int32),
        escape_v_p=jnp.zeros(6, jnp.float32), lifted=jnp.asarray(False), v_prev=jnp.zeros(6, jnp.float32),
        mode_t=f32(0.0), v_base_prev=jnp.zeros(2, jnp.float32), path_p=jnp.zeros((PATH_SLOTS, 3), jnp.float32),
        path_r=jnp.zeros((PATH_SLOTS, 3), jnp.float32),
        path_n=jnp.asarray(0, jnp.int32), path_i=jnp.asarray(-1, jnp.int32), hold_r=jnp.zeros(3, jnp.float32),
        hold_on=jnp.asarray(False), pass_p=jnp.zeros(3, jnp.float32), pass_u=jnp.zeros(3, jnp.float32),
        grasp_r=jnp.zeros(3, jnp.float32), mem=empty_memory(), gap_n=jnp.zeros(3, jnp.float32),
        blocked_t=f32(-1e3), esc_goal=jnp.zeros(3, jnp.float32))


def _all_finite(*xs) -> jnp.ndarray:
    """() bool: every entry of the float arrays xs is finite (one reduction over their concatenation)."""
    return jnp.all(jnp.isfinite(jnp.concatenate([jnp.ravel(jnp.asarray(x, jnp.float32)) for x in xs])))


def sanitize_target(target: TargetObs, camera: CameraParams) -> tuple[TargetObs, jnp.ndarray]:
    """A target with non-finite uv, d, wh, phi or theta, or a depth <= 0, becomes 'not found' with neutral
    values; the mask is kept as given (plan_step gates it with ``found`` where it matters)."""
    f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
    uv, d, wh, phi, theta = f32(target.uv), f32(target.d), f32(target.wh), f32(target.phi), f32(target.theta)
    finite = _all_finite(uv, d, wh, phi, theta)
    found = jnp.asarray(target.found, bool) & finite & (d > 0)
    centre = jnp.stack([jnp.asarray(camera.cx, jnp.float32), jnp.asarray(camera.cy, jnp.float32)])
    clean = TargetObs(found=found, uv=jnp.where(finite, uv, centre), d=jnp.where(finite, d, 0.0),
                      wh=jnp.where(finite, wh, 0.0), phi=jnp.where(finite, phi, 0.0),
                      theta=jnp.where(finite, theta, 0.0), mask=jnp.asarray(target.mask, bool))
    return clean, ~finite


def sanitize_observation(obs: Observation, state: PlannerState, robot: RobotParams,
                         camera: CameraParams) -> tuple[Observation, jnp.ndarray]:
    """Observation with every non-finite input replaced by a safe value, and the flag () bool."""
    depth = jnp.asarray(obs.depth, jnp.float32)
    # flagged, the pixels stay (see the module docstring). One plain sum over the image, the cheapest
    # pass XLA's CPU backend has: any NaN or inf makes it non-finite (so does a sum past float32's range,
    # depths of ~1e33 m, which is garbage too)
    bad_depth = ~jnp.isfinite(jnp.sum(depth))
    q = jnp.asarray(obs.q, jnp.float32)
    q = jnp.where(jnp.isfinite(q), q, robot.q_home)
    t_prev = jnp.where(jnp.isfinite(state.pivot.t), state.pivot.t, 0.0)
    t = jnp.asarray(obs.t, jnp.float32)
    t = jnp.where(jnp.isfinite(t), t, t_prev)
    p_ext = jnp.asarray(obs.p_ext, jnp.float32)
    ok_p = _all_finite(p_ext)
    has_p_ext = jnp.asarray(obs.has_p_ext, bool)
    target, bad_target = sanitize_target(obs.target, camera)
    bad_small = ~_all_finite(obs.q, obs.t, jnp.where(has_p_ext, p_ext, 0.0))
    has_p_ext = has_p_ext & ok_p
    clean = Observation(depth=depth, target=target, q=q, t=t, p_ext=jnp.where(has_p_ext, p_ext, 0.0),
                        has_p_ext=has_p_ext)
    return clean, bad_depth | bad_small | bad_target


def _finite_tree(tree):
    """(tree with non-finite float leaves set to 0, whether any was); one reduction for the flag."""
    leaves, treedef = jax.tree.flatten(tree)
    floats = [jnp.asarray(x) for x in leaves if jnp.issubdtype(jnp.asarray(x).dtype, jnp.floating)]
    bad = ~_all_finite(*floats) if floats else jnp.asarray(False)
    out = [jnp.where(jnp.isfinite(x), x, 0.0) if jnp.issubdtype(jnp.asarray(x).dtype, jnp.floating) else x
           for x in (jnp.asarray(y) for y in leaves)]
    return jax.tree.unflatten(treedef, out), bad


TV_DEADBAND = 0.015  # m/s: a smaller estimated target speed is taken as a target at rest


def target_motion(t_v, on_support, params: PlannerParams) -> jnp.ndarray:
    """The target velocity the decision follows (6,): T_v as kept; with lm_test = 1 its translation is taken
    in the support's plane (the vertical part dropped) when a support surface was found under the target
    (something resting on a table slides on it), and zero below TV_DEADBAND; the rotation is kept as is."""
    t_v = jnp.asarray(t_v, jnp.float32)
    flat = jnp.asarray(on_support, bool) & (params.lm_test > 0.5)
    v = jnp.where(flat, t_v[:3] * jnp.array([1.0, 1.0, 0.0], jnp.float32), t_v[:3])
    slow = jnp.sum(v * v) < TV_DEADBAND ** 2
    return jnp.concatenate([jnp.where(slow & (params.lm_test > 0.5), 0.0, v), t_v[3:]])


def plan_step(state: PlannerState, obs: Observation, params: PlannerParams, robot: RobotParams,
              camera: CameraParams | None = None) -> tuple[PlannerState, Command, StepInfo]:
    """One planner step: (state, obs) -> (new state, Command, StepInfo); see the module docstring."""
    if camera is None:
        h, w = jnp.shape(obs.depth)[-2:]
        camera = camera_params(int(w), int(h))
    obs, bad_in = sanitize_observation(obs, state, robot, camera)
    q, t, target = obs.q, obs.t, obs.target

    kin = forward_kinematics(q, robot)
    r_wrist = kin.r_cam
    e_r = jnp.concatenate([kin.p_grip, so3_log(kin.r_grip)])
    jac = jacobian(q, robot)

    shift = jnp.concatenate([state.v_base_prev * params.dt_plan, jnp.zeros(1, jnp.float32)])
    v_attf, s_attf, att = attractive_vector(target, robot.e_cam, r_wrist, e_r, t, state.att, params, camera, shift)
    # the support surface (lm_test = 1) and the obstacle memory (mem_on = 1): the memory takes this frame
    # unless the target is held (the camera is blocked then: the memory is all the planner has)
    live = state.mode != Mode.GRASPED
    support = support_height(obs.depth, target, r_wrist, kin.p_cam, camera)
    z_sup = jnp.where(support[1] & (params.lm_test > 0.5), support[0], -jnp.inf)
    obstacle = valid_depth_mask(obs.depth, camera) & ~jnp.asarray(target.mask, bool)   # (a mask even unconfirmed)
    mem = update_memory(state.mem, obs.depth, obstacle, z_sup, r_wrist, kin.p_cam, t, live, shift, params, camera)
    mem_cam = memory_to_camera(mem, r_wrist, kin.p_cam)
    mem_hidden = jnp.where(live, memory_hidden(mem, mem_cam, obs.depth, camera), mem.ok)
    # repulsion excludes the mask of a found target only; the escape and the grasp point use the mask
    # only for a found target (the raw mask and ``found`` passed: no gated mask image is materialised);
    # remembered points the frame cannot show are added; with the target held only the memory counts
    px = repulsive_terms(obs.depth, target.mask, params, camera, robot.e_cam,
                         target.found | (params.mask_always > 0.5))
    px = jax.tree.map(lambda x, z: jnp.where(live, x, z), px,
                      Terms(total=jnp.zeros(3), r_min=jnp.zeros(3), m_min=jnp.asarray(jnp.inf), n=jnp.asarray(0.0)))
    terms = combine(px, point_terms(mem_cam, mem_hidden, params, robot.e_cam))
    v_rep_cam, d_min, n_px = finish(terms, params)
    v_repf, piv = pivot(r_wrist @ v_rep_cam, t, state.pivot, params)
    joints = kin.p_joints
    v_link = link_repulsion(mem.p, mem.ok, joints[2:5], joints[3:6], params)
    # the corridor ends at the grasp point during the grasp approach, else at the target's centre
    in_ga = state.mode == Mode.GRASP_APPROACH
    goal = jnp.where(in_ga, (state.grasp_point - kin.p_grip) @ r_wrist + robot.e_cam,
                     corridor_target(target, camera))
    esc = escape(obs.depth, target, v_repf, v_attf, r_wrist, robot.e_cam, robot.gripper_width, params, camera,
                 p_cam=kin.p_cam, support=support, mem_points=mem_cam, mem_ok=mem_hidden & ~mem.sup, goal=goal)
    inputs = DecisionInputs(
        obs=obs, kin=kin, esc=esc,
        att=Attraction(v_attf=v_attf, s_attf=s_attf, t_v=target_motion(att.t_v, support[1], params), seen=att.seen,
                       x_f=att.x_f),
        rep=Repulsion(v_repf=v_repf, d_min=d_min, v_link=v_link))
    dec = decide(state, inputs, robot, params, camera)
    qdot, w = joint_rates(jac, dec.v_arm, q, robot, params)
    wheels = wheel_speeds(dec.v_fwd, qdot[0], robot)

    bad_out = ~(jnp.all(jnp.isfinite(qdot)) & jnp.all(jnp.isfinite(wheels)) & jnp.all(jnp.isfinite(dec.v_base)))
    ok = ~bad_out
    qdot, wheels, v_base = (jnp.where(ok, x, 0.0) for x in (qdot, wheels, dec.v_base))
    command = Command(qdot=qdot, wheels=wheels, v_base=v_base, gripper=dec.gripper, mode=dec.mode)

    new_state = PlannerState(att=att, pivot=piv, mode=dec.mode, escape_action=dec.escape_action,
                             escape_until=dec.escape_until, grasp_point=dec.grasp_point,
                             step=jnp.asarray(state.step, jnp.int32) + 1, escape_v_p=dec.escape_v_p,
                             lifted=dec.lifted, v_prev=jnp.where(jnp.all(jnp.isfinite(dec.v_p)), dec.v_p, 0.0),
                             mode_t=jnp.where(dec.mode != state.mode, t, state.mode_t).astype(jnp.float32),
                             v_base_prev=dec.v_base, path_p=dec.path_p, path_r=dec.path_r, path_n=dec.path_n,
                             path_i=dec.path_i,
                             hold_r=dec.hold_r, hold_on=dec.hold_on, pass_p=dec.pass_p, pass_u=dec.pass_u,
                             grasp_r=dec.grasp_r, mem=mem, gap_n=dec.gap_n, blocked_t=dec.blocked_t,
                             esc_goal=dec.esc_goal)
    new_state, bad_state = _finite_tree(new_state)
    info = StepInfo(v_att=v_attf, v_rep=v_repf, v_p=dec.v_p, d_min=d_min, n_obstacle_px=n_px,
                    escape_action=dec.escape_action, local_minimum=jnp.asarray(esc.local_minimum, bool),
                    phi_gap=esc.phi_gap, w_gap=esc.w_gap, manipulability=w, sanitized=jnp.asarray(False))
    info, bad_info = _finite_tree(info)
    info = replace(info, sanitized=bad_in | bad_out | bad_state | bad_info)
    return new_state, command, info
