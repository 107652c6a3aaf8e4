"""NumPy reference of plan_step: the NumPy references of every section composed, float64.

Used as the oracle of ``ariojax.planner.step.plan_step`` and as its speed baseline. Kinematics here
are a plain NumPy chain over RobotParams, written from its docstring (body i at body_pos[i] /
body_quat[i] in its parent, rotating about joint_axis[i] at its origin), with the geometric Jacobian
``[a_i x (p_E - p_i); a_i]``; the sanitizing rules and the order of the sections are those of the
plan_step docstring. The state is a ``PlannerState`` with NumPy leaves (its ``mem`` the reference's
``ObstacleMemory``), field for field the JAX planner's.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from types import SimpleNamespace

import numpy as np

from ariojax.npmath import axis_angle, quat_to_mat, rotvec_from_mat  # noqa: F401  (re-exported)
from ariojax.params import CameraParams, PlannerParams, RobotParams, camera_params
from ariojax.planner.types import (PATH_SLOTS, AttractiveState, Command, EscapeAction, Mode, Observation,
                                   PivotState, PlannerState, StepInfo, TargetObs)
from ariojax.reference import control as ref_control
from ariojax.reference import corridor as ref_corridor
from ariojax.reference import decision as ref_decision
from ariojax.reference import memory as ref_memory
from ariojax.reference import repulsive as ref_repulsive
from ariojax.reference.attractive import attractive_vector
from ariojax.reference.escape import escape

TV_DEADBAND = 0.015


@dataclass(frozen=True)
class Kinematics:
    """Gripper and camera poses in B0, plus the joint origins / world axes of the chain."""

    p_grip: np.ndarray
    r_grip: np.ndarray
    p_cam: np.ndarray
    r_cam: np.ndarray
    joint_pos: np.ndarray   # (6, 3)
    joint_axis: np.ndarray  # (6, 3) in B0


def forward_kinematics(q, robot: RobotParams) -> Kinematics:
    """The chain from B0 through the 6 joints to grip_center and the optical camera frame."""
    p, r = np.zeros(3), np.eye(3)
    jp, ja = [], []
    body_pos, body_quat = np.asarray(robot.body_pos, np.float64), np.asarray(robot.body_quat, np.float64)
    axes = np.asarray(robot.joint_axis, np.float64)
    for i in range(6):
        p = p + r @ body_pos[i]
        r = r @ quat_to_mat(body_quat[i])
        jp.append(p.copy())
        ja.append(r @ axes[i])
        r = r @ axis_angle(axes[i], float(q[i]))
    p_grip = p + r @ np.asarray(robot.grip_pos, np.float64)
    p_cam = p + r @ np.asarray(robot.cam_pos, np.float64)
    return Kinematics(p_grip=p_grip, r_grip=r @ quat_to_mat(robot.grip_quat), p_cam=p_cam,
                      r_cam=r @ quat_to_mat(robot.cam_quat), joint_pos=np.stack(jp), joint_axis=np.stack(ja))


def jacobian(kin: Kinematics) -> np.ndarray:
    """Geometric Jacobian (6, 6) of grip_center: rows [linear; angular] in B0."""
    lin = np.cross(kin.joint_axis, kin.p_grip - kin.joint_pos)
    return np.concatenate([lin.T, kin.joint_axis.T], axis=0)


def gripper_pose(q, robot: RobotParams) -> np.ndarray:
    """[p_grip, rotation vector of r_grip] in B0."""
    kin = forward_kinematics(q, robot)
    return np.concatenate([kin.p_grip, rotvec_from_mat(kin.r_grip)])


def init_state() -> PlannerState:
    """NumPy twin of ``ariojax.planner.step.init_state``: SEARCH, no memories, gripper open."""
    return PlannerState(
        att=AttractiveState(s_att=np.zeros(6), e_r=np.zeros(6), t=0.0, valid=False, t_v=np.zeros(6), t_v_t=0.0,
                            x_f=np.zeros(3), f_on=False, seen=False),
        pivot=PivotState(v_rep_r=np.zeros(3), t=0.0, valid=False), mode=int(Mode.SEARCH),
        escape_action=int(EscapeAction.NONE), escape_until=0.0, grasp_point=np.zeros(3), step=0,
        escape_v_p=np.zeros(6), lifted=False, v_prev=np.zeros(6), mode_t=0.0, v_base_prev=np.zeros(2),
        path_p=np.zeros((PATH_SLOTS, 3)), path_r=np.zeros((PATH_SLOTS, 3)), path_n=0, path_i=-1,
        hold_r=np.zeros(3), hold_on=False,
        pass_p=np.zeros(3), pass_u=np.zeros(3), grasp_r=np.zeros(3), mem=ref_memory.empty_memory(),
        gap_n=np.zeros(3), blocked_t=-1e3, esc_goal=np.zeros(3))


def sanitize(obs: Observation, state: PlannerState, robot: RobotParams, camera: CameraParams):
    """(depth, target, q, t, p_ext, has_p_ext, flag) by the plan_step docstring's rules: non-finite depth pixels
    are invalid (set to 0 here; a depth sum past float32's range is flagged too); a non-finite joint -> its home
    value; a non-finite time -> the previous step's; a non-finite P_ext -> none; a target with a non-finite
    centre, depth, size or angle -> not found with neutral values (a non-positive depth: not found); the mask
    is kept as given."""
    depth = np.asarray(obs.depth, np.float64)
    q = np.asarray(obs.q, np.float64)
    t = float(obs.t)
    p_ext = np.asarray(obs.p_ext, np.float64)
    has_p_ext = bool(obs.has_p_ext)
    tg = obs.target
    flag = False
    if not np.all(np.isfinite(depth)):
        depth, flag = np.where(np.isfinite(depth), depth, 0.0), True
    elif abs(float(np.sum(depth))) > float(np.finfo(np.float32).max):
        flag = True
    if not np.all(np.isfinite(q)):
        q, flag = np.where(np.isfinite(q), q, np.asarray(robot.q_home, np.float64)), True
    if not np.isfinite(t):
        t, flag = (float(state.pivot.t) if np.isfinite(float(state.pivot.t)) else 0.0), True
    if has_p_ext and not np.all(np.isfinite(p_ext)):
        has_p_ext, flag = False, True
    if not has_p_ext:
        p_ext = np.zeros(6)
    mask = np.asarray(tg.mask, bool)
    vals = [np.asarray(tg.uv, np.float64), float(tg.d), np.asarray(tg.wh, np.float64), float(tg.phi), float(tg.theta)]
    if all(np.all(np.isfinite(x)) for x in vals):
        found = bool(tg.found) and float(tg.d) > 0
        target = TargetObs(found=found, uv=vals[0], d=vals[1], wh=vals[2], phi=vals[3], theta=vals[4], mask=mask)
    else:
        flag = True
        target = TargetObs(found=False, uv=np.array([float(camera.cx), float(camera.cy)]), d=0.0, wh=np.zeros(2),
                           phi=0.0, theta=0.0, mask=mask)
    return depth, target, q, t, p_ext, has_p_ext, flag


def target_motion(t_v, on_support, params: PlannerParams) -> np.ndarray:
    """The target velocity the decision follows: T_v kept; with lm_test = 1 its translation in the support's
    plane (vertical part dropped) when a support was found, and zero below TV_DEADBAND."""
    t_v = np.asarray(t_v, np.float64)
    v = t_v[:3].copy()
    if float(params.lm_test) > 0.5:
        if on_support:
            v[2] = 0.0
        if np.linalg.norm(v) < TV_DEADBAND:
            v = np.zeros(3)
    return np.concatenate([v, t_v[3:]])


def _nonfinite_to_zero(obj):
    """(obj with every non-finite float replaced by 0, whether any was): dataclasses, arrays and scalars."""
    bad = False
    if hasattr(obj, "__dataclass_fields__"):
        out = {}
        for f in fields(obj):
            out[f.name], b = _nonfinite_to_zero(getattr(obj, f.name))
            bad |= b
        return type(obj)(**out), bad
    a = np.asarray(obj)
    if np.issubdtype(a.dtype, np.floating) and not np.all(np.isfinite(a)):
        a = np.where(np.isfinite(a), a, 0.0)
        return (a if a.ndim else float(a)), True
    return obj, False


def plan_step(state: PlannerState, obs: Observation, params: PlannerParams, robot: RobotParams,
              camera: CameraParams | None = None) -> tuple[PlannerState, Command, StepInfo]:
    """NumPy plan_step (same composition, order and camera default as the JAX one)."""
    if camera is None:
        h, w = np.shape(obs.depth)
        camera = camera_params(w, h)
    depth, target, q, t, p_ext, has_p_ext, flag = sanitize(obs, state, robot, camera)
    e_cam = np.asarray(robot.e_cam, np.float64)
    lm_test = float(params.lm_test) > 0.5

    kin = forward_kinematics(q, robot)
    r_wrist, p_cam = kin.r_cam, kin.p_cam
    e_r = np.concatenate([kin.p_grip, rotvec_from_mat(kin.r_grip)])
    jac = jacobian(kin)

    # attraction, and the kept target velocity (the base's commanded motion since the last step shifts it)
    shift = np.concatenate([np.asarray(state.v_base_prev, np.float64) * float(params.dt_plan), [0.0]])
    v_attf, s_attf, att = attractive_vector(target, e_cam, r_wrist, e_r, t, state.att, params, camera, shift)

    # the support surface and the obstacle memory (frozen while the target is held)
    live = int(state.mode) != Mode.GRASPED
    support = ref_corridor.support_height(depth, target, r_wrist, p_cam, camera)
    z_sup = support[0] if support[1] and lm_test else -np.inf
    obstacle = ref_corridor.valid(depth, camera) & ~np.asarray(target.mask, bool)
    mem = ref_memory.update(state.mem, depth, obstacle, z_sup, r_wrist, p_cam, t, live, shift, params, camera)
    mem_cam = ref_memory.to_camera(mem, r_wrist, p_cam)
    mem_hidden = ref_memory.hidden(mem, mem_cam, depth, camera) if live else np.asarray(mem.ok, bool)

    # repulsion: this frame's pixels (none once the target is held) and the remembered points it cannot show
    if live:
        px = ref_repulsive.repulsive_terms(depth, target.mask, params, camera, e_cam,
                                           target.found or float(params.mask_always) > 0.5)
    else:
        px = ref_repulsive.terms_of_points(np.zeros((0, 3)), params, e_cam)
    terms = ref_repulsive.combine(px, ref_repulsive.point_terms(mem_cam, mem_hidden, params, e_cam))
    v_rep_cam, d_min, n_px = ref_repulsive.finish(terms, params)
    v_repf, piv = ref_repulsive.pivot(r_wrist @ np.asarray(v_rep_cam, np.float64), t, state.pivot, params)
    v_link = ref_repulsive.link_repulsion(mem.p, mem.ok, kin.joint_pos[2:5], kin.joint_pos[3:6], params)

    # the local minimum (the corridor ends at the grasp point during the grasp approach) and Table I
    goal = None
    if int(state.mode) == Mode.GRASP_APPROACH:
        goal = r_wrist.T @ (np.asarray(state.grasp_point, np.float64) - kin.p_grip) + e_cam
    esc = SimpleNamespace(**escape(depth, target, v_repf, v_attf, r_wrist, e_cam, float(robot.gripper_width),
                                   params, camera, p_cam=p_cam, support=support, mem_points=mem_cam,
                                   mem_ok=mem_hidden & ~np.asarray(mem.sup, bool), goal=goal))

    home_q = np.asarray(robot.q_home, np.float64).copy()
    home_q[0] = q[0]
    home = forward_kinematics(home_q, robot)
    # SEARCH (search_turn): the home pose turned toward the target's last estimate, once measured
    x_f = np.asarray(att.x_f, np.float64)
    home_search = None
    if float(params.search_turn) > 0.5 and bool(att.seen) and float(np.hypot(x_f[0], x_f[1])) > 1e-3:
        turned = home_q.copy()
        turned[0] = min(max(float(np.arctan2(x_f[1], x_f[0])), float(robot.q_min[0])), float(robot.q_max[0]))
        hs = forward_kinematics(turned, robot)
        home_search = (hs.p_grip, hs.r_grip)
    dec = ref_decision.decide(state, target, depth, v_attf, s_attf, v_repf, esc, kin, q, t, p_ext, has_p_ext,
                              (home.p_grip, home.r_grip), robot, params, camera, d_min=d_min,
                              t_v=target_motion(att.t_v, support[1], params), v_link=v_link,
                              home_search=home_search)
    qdot, w = ref_control.joint_rates(jac, dec["v_arm"], q, robot, params)
    wheels = ref_control.wheel_speeds(dec["v_fwd"], qdot[0], float(robot.wheel_radius), float(robot.track))
    v_base = dec["v_base"]
    if not (np.all(np.isfinite(qdot)) and np.all(np.isfinite(wheels)) and np.all(np.isfinite(v_base))):
        qdot, wheels, v_base, flag = np.zeros(6), np.zeros(2), np.zeros(2), True

    command = Command(qdot=qdot, wheels=wheels, v_base=v_base, gripper=dec["gripper"], mode=dec["mode"])
    v_p = dec["v_p"]
    new_state = PlannerState(
        att=att, pivot=piv, mode=dec["mode"], escape_action=dec["escape_action"], escape_until=dec["escape_until"],
        grasp_point=dec["grasp_point"], step=int(state.step) + 1, escape_v_p=dec["escape_v_p"], lifted=dec["lifted"],
        v_prev=v_p if np.all(np.isfinite(v_p)) else np.zeros(6),
        mode_t=t if dec["mode"] != int(state.mode) else float(state.mode_t), v_base_prev=v_base,
        path_p=dec["path_p"], path_r=dec["path_r"], path_n=dec["path_n"], path_i=dec["path_i"], hold_r=dec["hold_r"],
        hold_on=dec["hold_on"], pass_p=dec["pass_p"], pass_u=dec["pass_u"], grasp_r=dec["grasp_r"], mem=mem,
        gap_n=dec["gap_n"], blocked_t=dec["blocked_t"], esc_goal=dec["esc_goal"])
    new_state, bad_state = _nonfinite_to_zero(new_state)
    info = StepInfo(v_att=v_attf, v_rep=v_repf, v_p=v_p, d_min=d_min, n_obstacle_px=n_px,
                    escape_action=dec["escape_action"], local_minimum=bool(esc.local_minimum),
                    phi_gap=float(esc.phi_gap), w_gap=float(esc.w_gap), manipulability=w, sanitized=False)
    info, bad_info = _nonfinite_to_zero(info)
    info = StepInfo(**{**info.__dict__, "sanitized": flag or bad_state or bad_info})
    return new_state, command, info
