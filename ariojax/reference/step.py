"""NumPy reference of plan_step: the NumPy references of every section composed, float64.

Used as the oracle of ``ariojax.planner.step.plan_step`` and as its speed baseline. Kinematics here
are a plain NumPy chain over RobotParams, written from its docstring (body i at body_pos[i] /
body_quat[i] in its parent, rotating about joint_axis[i] at its origin), with the geometric Jacobian
``[a_i x (p_E - p_i); a_i]``; the sanitizing rules are those of the plan_step docstring.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np

from ariojax.params import CameraParams, PlannerParams, RobotParams, camera_params
from ariojax.planner.types import (AttractiveState, Command, Mode, Observation, PivotState, PlannerState,
                                   StepInfo, TargetObs)
from ariojax.reference import control as ref_control
from ariojax.reference import decision as ref_decision
from ariojax.reference.attractive import attractive_vector
from ariojax.reference.escape import escape
from ariojax.reference.repulsive import pivot, repulsive_vector


@dataclass(frozen=True)
class Kinematics:
    """Gripper and camera poses in B0, plus the joint origins / world axes of the chain."""

    p_grip: np.ndarray
    r_grip: np.ndarray
    p_cam: np.ndarray
    r_cam: np.ndarray
    joint_pos: np.ndarray   # (6, 3)
    joint_axis: np.ndarray  # (6, 3) in B0


def quat_to_mat(q) -> np.ndarray:
    """wxyz unit quaternion -> rotation matrix."""
    w, x, y, z = np.asarray(q, np.float64) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def axis_angle(axis, angle: float) -> np.ndarray:
    """Rotation by ``angle`` about unit ``axis`` (Rodrigues)."""
    a = np.asarray(axis, np.float64) / np.linalg.norm(axis)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def rotvec_from_mat(r) -> np.ndarray:
    """Rotation matrix -> rotation vector (angle in [0, pi])."""
    r = np.asarray(r, np.float64)
    cos = np.clip((np.trace(r) - 1) / 2, -1.0, 1.0)
    angle = np.arccos(cos)
    vee = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]]) / 2
    if angle < 1e-6:
        return vee
    if np.pi - angle < 1e-4:
        m = (r + np.eye(3)) / 2
        k = int(np.argmax(np.diag(m)))
        axis = m[:, k] / np.sqrt(max(m[k, k], 1e-12))
        axis = axis / np.linalg.norm(axis)
        if np.dot(axis, vee) < 0:
            axis = -axis
        return angle * axis
    return angle * vee / np.sin(angle)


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
    """NumPy twin of ``ariojax.planner.step.init_state``."""
    return PlannerState(att=AttractiveState(s_att=np.zeros(6), e_r=np.zeros(6), t=0.0, valid=False),
                        pivot=PivotState(v_rep_r=np.zeros(3), t=0.0, valid=False), mode=int(Mode.SEARCH),
                        escape_action=0, escape_until=0.0, grasp_point=np.zeros(3), step=0,
                        escape_v_p=np.zeros(6), lifted=False)


def sanitize(obs: Observation, state: PlannerState, robot: RobotParams, camera: CameraParams):
    """(clean depth, target, q, t, p_ext, has_p_ext, flag) by the plan_step docstring's rules."""
    depth = np.asarray(obs.depth, np.float64)
    q = np.asarray(obs.q, np.float64)
    t = float(obs.t)
    p_ext = np.asarray(obs.p_ext, np.float64)
    has_p_ext = bool(obs.has_p_ext)
    tg = obs.target
    flag = False
    if not np.all(np.isfinite(depth)):
        depth, flag = np.where(np.isfinite(depth), depth, 0.0), True
    if not np.all(np.isfinite(q)):
        q, flag = np.where(np.isfinite(q), q, np.asarray(robot.q_home, np.float64)), True
    if not np.isfinite(t):
        t, flag = (float(state.pivot.t) if np.isfinite(float(state.pivot.t)) else 0.0), True
    if has_p_ext and not np.all(np.isfinite(p_ext)):
        has_p_ext, flag = False, True
    if not has_p_ext:
        p_ext = np.zeros(6)
    vals = [np.asarray(tg.uv, np.float64), float(tg.d), np.asarray(tg.wh, np.float64), float(tg.phi), float(tg.theta)]
    if all(np.all(np.isfinite(x)) for x in vals):
        found = bool(tg.found) and float(tg.d) > 0
        target = TargetObs(found=found, uv=vals[0], d=vals[1], wh=vals[2], phi=vals[3], theta=vals[4],
                           mask=np.asarray(tg.mask, bool) & found)
    else:
        flag = True
        target = TargetObs(found=False, uv=np.array([float(camera.cx), float(camera.cy)]), d=0.0, wh=np.zeros(2),
                           phi=0.0, theta=0.0, mask=np.zeros(np.shape(tg.mask), bool))
    return depth, target, q, t, p_ext, has_p_ext, flag


def plan_step(state: PlannerState, obs: Observation, params: PlannerParams, robot: RobotParams,
              camera: CameraParams | None = None) -> tuple[PlannerState, Command, StepInfo]:
    """NumPy plan_step (same composition and camera default as the JAX one)."""
    if camera is None:
        h, w = np.shape(obs.depth)
        camera = camera_params(w, h)
    depth, target, q, t, p_ext, has_p_ext, flag = sanitize(obs, state, robot, camera)
    e_cam = np.asarray(robot.e_cam, np.float64)

    kin = forward_kinematics(q, robot)
    r_wrist = kin.r_cam
    e_r = np.concatenate([kin.p_grip, rotvec_from_mat(kin.r_grip)])
    jac = jacobian(kin)

    v_attf, s_attf, att = attractive_vector(target, e_cam, r_wrist, e_r, t, state.att, params, camera)
    v_rep_cam, d_min, n_px = repulsive_vector(depth, target.mask, params, camera, e_cam)
    v_repf, piv = pivot(r_wrist @ np.asarray(v_rep_cam, np.float64), t, state.pivot, params)
    esc = SimpleNamespace(**escape(depth, target, v_repf, v_attf, r_wrist, e_cam, float(robot.gripper_width),
                                   params, camera))

    home_q = np.asarray(robot.q_home, np.float64).copy()
    home_q[0] = q[0]
    dec = ref_decision.decide(state, target, depth, v_attf, s_attf, v_repf, esc, e_r, r_wrist, q, t, p_ext,
                              has_p_ext, gripper_pose(home_q, robot), robot, params, camera, d_min=d_min)
    qdot, w = ref_control.joint_rates(jac, dec["v_arm"], q, robot, params)
    wheels = ref_control.wheel_speeds(dec["v_fwd"], qdot[0], float(robot.wheel_radius), float(robot.track))
    v_base = dec["v_base"]
    if not (np.all(np.isfinite(qdot)) and np.all(np.isfinite(wheels)) and np.all(np.isfinite(v_base))):
        qdot, wheels, v_base, flag = np.zeros(6), np.zeros(2), np.zeros(2), True

    command = Command(qdot=qdot, wheels=wheels, v_base=v_base, gripper=dec["gripper"], mode=dec["mode"])
    new_state = PlannerState(att=att, pivot=piv, mode=dec["mode"], escape_action=dec["escape_action"],
                             escape_until=dec["escape_until"], grasp_point=dec["grasp_point"],
                             step=int(state.step) + 1, escape_v_p=dec["escape_v_p"], lifted=dec["lifted"])
    info = StepInfo(v_att=v_attf, v_rep=v_repf, v_p=dec["v_p"], d_min=d_min, n_obstacle_px=n_px,
                    escape_action=dec["escape_action"], local_minimum=bool(esc.local_minimum),
                    phi_gap=float(esc.phi_gap), w_gap=float(esc.w_gap), manipulability=w, sanitized=flag)
    return new_state, command, info
