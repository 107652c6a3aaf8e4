"""NumPy reference of the motion decision, Sec. III-C: eqs (7)-(10), the base motion and the phases.

Float64, plain Python control flow, written from DESIGN.md section 3 "Motion decision" and the phase
rules in the module docstring of :mod:`ariojax.planner.decision` (not from its code). The home pose is
an input here (the caller computes it with a NumPy forward kinematics).
"""

from __future__ import annotations

import numpy as np

from ariojax.camera import CameraParams
from ariojax.params import PlannerParams, RobotParams
from ariojax.planner.types import NO_OBSTACLE_DIST, EscapeAction, Mode
from ariojax.reference.attractive import relative_rotvec

LIFT_HEIGHT = 0.15


def clip_norm(v, limit) -> np.ndarray:
    """v shortened to norm ``limit`` if longer."""
    v = np.asarray(v, np.float64)
    n = np.linalg.norm(v)
    return v * (limit / n) if n > limit else v.copy()


def clip_twist(v6, params: PlannerParams) -> np.ndarray:
    """[v clipped to v_max, omega clipped to omega_max]."""
    v6 = np.asarray(v6, np.float64)
    return np.concatenate([clip_norm(v6[:3], float(params.v_max)), clip_norm(v6[3:], float(params.omega_max))])


def p_ext_velocity(p_ext, e_r, params: PlannerParams) -> np.ndarray:
    """Eq (9): (P_ext - E_R)/dt with the relative rotation's rotation vector, clipped."""
    p_ext, e_r = np.asarray(p_ext, np.float64), np.asarray(e_r, np.float64)
    dt = float(params.dt_plan)
    return clip_twist(np.concatenate([(p_ext[:3] - e_r[:3]) / dt, relative_rotvec(p_ext[3:], e_r[3:]) / dt]),
                      params)


def potential_vector(v_atf, v_repf, params: PlannerParams) -> np.ndarray:
    """Eq (10): V_atf + [V_repf; 0], then clipped."""
    return clip_twist(np.asarray(v_atf, np.float64) + np.concatenate([np.asarray(v_repf, np.float64), np.zeros(3)]),
                      params)


def base_motion(p_expected, yaw: float, robot: RobotParams, params: PlannerParams) -> tuple[float, np.ndarray]:
    """Forward speed k_base x (excess beyond the workspace circle, along the heading), in [0, v_base_max]."""
    heading = np.array([np.cos(yaw), np.sin(yaw)])
    rot = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
    mount = rot @ np.asarray(robot.arm_mount, np.float64)[:2]
    offset = np.asarray(p_expected, np.float64)[:2] - mount
    r = np.linalg.norm(offset)
    if r <= float(params.workspace_radius):
        return 0.0, np.zeros(2)
    excess_vec = (r - float(params.workspace_radius)) * offset / r
    v = float(np.clip(float(params.k_base) * excess_vec @ heading, 0.0, float(robot.v_base_max)))
    return v, v * heading


def grasp_point(depth, target, e_cam, p_grip, r_wrist, camera: CameraParams) -> np.ndarray:
    """Closest valid target-mask pixel point to E (camera frame), moved into B0."""
    depth = np.asarray(depth, np.float64)
    e_cam = np.asarray(e_cam, np.float64)
    h, w = depth.shape
    vv, uu = np.mgrid[0:h, 0:w]
    with np.errstate(invalid="ignore"):
        ok = (np.asarray(target.mask, bool) & np.isfinite(depth) & (depth > 0)
              & (depth >= float(camera.d_min)) & (depth <= float(camera.d_max)))
    if ok.any():
        d = depth[ok]
        pts = np.stack([(uu[ok] - float(camera.cx)) * d / float(camera.fx),
                        (vv[ok] - float(camera.cy)) * d / float(camera.fy), d], axis=1)
        x = pts[np.argmin(np.sum((pts - e_cam) ** 2, axis=1))]
    else:
        u, v = np.asarray(target.uv, np.float64)
        d = float(target.d)
        x = np.array([(u - float(camera.cx)) * d / float(camera.fx), (v - float(camera.cy)) * d / float(camera.fy), d])
    return np.asarray(p_grip, np.float64) + np.asarray(r_wrist, np.float64) @ (x - e_cam)


def decide(state, target, depth, v_attf, s_attf, v_repf, esc, e_r, r_wrist, q, t, p_ext, has_p_ext, home,
           robot: RobotParams, params: PlannerParams, camera: CameraParams, d_min=NO_OBSTACLE_DIST) -> dict:
    """The phase machine, V_p and the base motion of one step; returns a dict of the Decision fields.

    d_min: distance from E to the closest obstacle point of C (the reference repulsive_vector's); the
    grasp approach starts only when no obstacle point is nearer than ga_clear times the target's distance.
    """
    e_r = np.asarray(e_r, np.float64)
    t = float(t)
    found = bool(target.found)
    prev = int(state.mode)
    u, v = np.asarray(target.uv, np.float64)
    d = float(target.d)
    t_cam = np.array([(u - float(camera.cx)) * d / float(camera.fx), (v - float(camera.cy)) * d / float(camera.fy), d])
    dist_t = float(np.linalg.norm(t_cam - np.asarray(robot.e_cam, np.float64)))
    way_clear = float(d_min) >= float(params.ga_clear) * dist_t
    near = dist_t < float(params.d_g) and way_clear
    holding = prev == Mode.ESCAPE and t < float(state.escape_until)
    g_prev = np.asarray(state.grasp_point, np.float64)

    if prev == Mode.GRASPED:
        mode = Mode.GRASPED
    elif prev == Mode.GRASP_APPROACH:
        mode = Mode.GRASPED if np.linalg.norm(g_prev - e_r[:3]) < float(params.grasp_tol) else Mode.GRASP_APPROACH
    elif found and near:
        mode = Mode.GRASP_APPROACH
    elif holding:
        mode = Mode.ESCAPE
    elif found and bool(esc.local_minimum):
        mode = Mode.ESCAPE
    elif found:
        mode = Mode.APPROACH
    else:
        mode = Mode.SEARCH

    escape_action, escape_until = int(EscapeAction.NONE), float(state.escape_until)
    escape_v_p = np.zeros(6)
    if mode == Mode.ESCAPE and holding:
        escape_action, escape_v_p = int(state.escape_action), np.asarray(state.escape_v_p, np.float64)
    elif mode == Mode.ESCAPE:
        escape_action, escape_v_p = int(esc.action), np.asarray(esc.v_p, np.float64)
        escape_until = t + float(params.escape_hold_s)

    if mode == Mode.GRASP_APPROACH and prev != Mode.GRASP_APPROACH:
        g = grasp_point(depth, target, robot.e_cam, e_r[:3], r_wrist, camera)
    else:
        g = g_prev

    lift = np.concatenate([g + np.array([0.0, 0.0, LIFT_HEIGHT]), e_r[3:]])
    lifted = bool(state.lifted) or (prev == Mode.GRASPED and np.linalg.norm(lift[:3] - e_r[:3]) < float(params.grasp_tol))
    home = np.asarray(home, np.float64)
    dt = float(params.dt_plan)

    if mode == Mode.SEARCH:
        v_p = potential_vector(p_ext_velocity(p_ext if has_p_ext else home, e_r, params), v_repf, params)
    elif mode == Mode.APPROACH:
        v_p = potential_vector(v_attf, v_repf, params)
    elif mode == Mode.ESCAPE:
        v_p = clip_twist(escape_v_p, params)
    elif mode == Mode.GRASP_APPROACH:
        v_p = np.concatenate([clip_norm((g - e_r[:3]) / dt, float(params.v_max)), np.zeros(3)])
    elif prev != Mode.GRASPED:
        v_p = np.zeros(6)                                  # the step the gripper closes
    else:
        cmd = p_ext if has_p_ext else (home if lifted else lift)
        v_p = p_ext_velocity(cmd, e_r, params)

    if mode in (Mode.SEARCH, Mode.APPROACH, Mode.GRASPED):
        p_expected = e_r[:3] + np.asarray(s_attf, np.float64)[:3] if mode == Mode.APPROACH else e_r[:3] + v_p[:3] * dt
        v_fwd, v_base = base_motion(p_expected, float(q[0]), robot, params)
    else:
        v_fwd, v_base = 0.0, np.zeros(2)
    v_arm = v_p - np.concatenate([v_base, np.zeros(4)])
    return dict(mode=int(mode), v_p=v_p, v_arm=v_arm, v_fwd=v_fwd, v_base=v_base, gripper=mode == Mode.GRASPED,
                escape_action=escape_action, escape_until=escape_until, escape_v_p=escape_v_p, grasp_point=g,
                lifted=lifted)
