"""NumPy reference of the motion decision, Sec. III-C: eqs (7)-(10), the phases, the retreat and the base motion.

Float64, plain Python control flow, following docs/architecture.md ("Reading the paper") and the module
docstring of :mod:`ariojax.planner.decision`, independently of its code: each phase rule and each switch as an
``if``. The home pose is an input (the caller's NumPy forward kinematics); rotations are matrices here and
rotation vectors in the state, as in the JAX planner.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from ariojax.npmath import clip_norm, mat_from_rotvec, rotation_error, rotvec_from_mat
from ariojax.params import CameraParams, PlannerParams, RobotParams
from ariojax.planner.types import NO_OBSTACLE_DIST, EscapeAction, Mode
from ariojax.reference.attractive import bearing, jaw_roll, relative_rotvec
from ariojax.reference.corridor import valid

LIFT_HEIGHT = 0.15
ROT_TOL = 0.05
REGRASP_MARGIN = 0.1
TRACK_MARGIN = 0.01
TRACK_VALID = 0.9
EZ = np.array([0.0, 0.0, 1.0])


def clip_twist(v6, params: PlannerParams) -> np.ndarray:
    """[v clipped to v_max, omega clipped to omega_max]."""
    v6 = np.asarray(v6, np.float64)
    return np.concatenate([clip_norm(v6[:3], float(params.v_max)), clip_norm(v6[3:], float(params.omega_max))])


def servo(disp, v_prev, params: PlannerParams, v_ff=None) -> np.ndarray:
    """A displacement still to go (6,) -> the twist att_gain (disp - lat_comp min(alpha, dt_plan) V_prev) /
    dt_plan + vel_ff v_ff, clipped."""
    lag = float(params.lat_comp) * min(float(params.alpha), float(params.dt_plan))
    v = float(params.att_gain) * (np.asarray(disp, np.float64) - lag * np.asarray(v_prev, np.float64)) \
        / float(params.dt_plan)
    if v_ff is not None:
        v = v + float(params.vel_ff) * np.asarray(v_ff, np.float64)
    return clip_twist(v, params)


def p_ext_velocity(p_ext, e_r, params: PlannerParams) -> np.ndarray:
    """Eq (9) by ``servo``: the displacement (P_ext - E_R) with the relative rotation's rotation vector, no
    command in flight (the paper: divided by dt_plan, clipped)."""
    p_ext, e_r = np.asarray(p_ext, np.float64), np.asarray(e_r, np.float64)
    return servo(np.concatenate([p_ext[:3] - e_r[:3], relative_rotvec(p_ext[3:], e_r[3:])]), np.zeros(6), params)


def potential_vector(v_atf, v_repf, params: PlannerParams) -> np.ndarray:
    """Eq (10): V_atf + [V_repf; 0], then clipped."""
    return clip_twist(np.asarray(v_atf, np.float64) + np.concatenate([np.asarray(v_repf, np.float64), np.zeros(3)]),
                      params)


def hold_back(v_att, v_repf, params: PlannerParams) -> np.ndarray:
    """V_att without rep_hold x min(1, 2 |V_repf| / V_m) of its translation's component against V_repf."""
    v_att = np.asarray(v_att, np.float64).copy()
    v_repf = np.asarray(v_repf, np.float64)
    n = float(np.linalg.norm(v_repf))
    if n == 0.0:
        return v_att
    unit = v_repf / n
    toward = float(v_att[:3] @ unit)
    if toward < 0.0:
        v_att[:3] -= float(params.rep_hold) * min(1.0, 2.0 * n / float(params.v_max)) * toward * unit
    return v_att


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


def _centre(target, camera: CameraParams) -> np.ndarray:
    u, v = np.asarray(target.uv, np.float64)
    d = float(target.d)
    return np.array([(u - float(camera.cx)) * d / float(camera.fx), (v - float(camera.cy)) * d / float(camera.fy), d])


def grasp_point(depth, target, e_cam, p_grip, r_wrist, camera: CameraParams, aim=0.0, level=0.0) -> np.ndarray:
    """The grasp point in B0. aim = 0: the valid target-mask pixel's point closest to E (no such pixel: the
    target's centre). aim > 0: aim x (wh[1] d / fx) beyond the centre along its ray, or (level = 1) along
    the ray's horizontal direction in B0."""
    depth = np.asarray(depth, np.float64)
    e_cam = np.asarray(e_cam, np.float64)
    r_wrist = np.asarray(r_wrist, np.float64)
    centre = _centre(target, camera)
    if float(aim) > 0:
        width = max(float(np.asarray(target.wh, np.float64)[1]), 0.0) * float(target.d) / float(camera.fx)
        ray = r_wrist @ (centre / np.linalg.norm(centre))              # the line of sight in B0
        if float(level) > 0.5 and np.hypot(ray[0], ray[1]) > 1e-3:
            ray = np.array([ray[0], ray[1], 0.0]) / np.hypot(ray[0], ray[1])
        return np.asarray(p_grip, np.float64) + r_wrist @ (centre - e_cam) + float(aim) * width * ray
    else:
        ok = np.asarray(target.mask, bool) & valid(depth, camera)
        if ok.any():
            vv, uu = np.nonzero(ok)
            d = depth[vv, uu]
            pts = np.stack([(uu - float(camera.cx)) * d / float(camera.fx),
                            (vv - float(camera.cy)) * d / float(camera.fy), d], axis=1)
            x = pts[np.argmin(np.sum((pts - e_cam) ** 2, axis=1))]
        else:
            x = centre
    return np.asarray(p_grip, np.float64) + np.asarray(r_wrist, np.float64) @ (x - e_cam)


def _angle(r_goal, r_now) -> float:
    return float(np.linalg.norm(rotation_error(r_goal, r_now)))


def _level(axis, share: float) -> np.ndarray:
    """The rotation turning ``axis`` toward its horizontal projection by ``share`` of the angle between
    them (identity for a vertical or horizontal axis)."""
    flat = axis - axis[2] * EZ
    nf = np.linalg.norm(flat)
    if nf == 0:
        return np.eye(3)
    flat = flat / nf
    normal = np.cross(axis, flat)
    s = np.linalg.norm(normal)
    if not s > 1e-6:
        return np.eye(3)
    return mat_from_rotvec(normal / s * np.arctan2(s, axis @ flat) * share)


def decide(state, target, depth, v_attf, s_attf, v_repf, esc, kin, q, t, p_ext, has_p_ext, home,
           robot: RobotParams, params: PlannerParams, camera: CameraParams, d_min=NO_OBSTACLE_DIST, t_v=None,
           v_link=None, home_search=None) -> dict:
    """The phase machine, V_p and the base motion of one step -> dict of the Decision fields.

    kin: the current poses (p_grip, r_grip, p_cam, r_cam); home: (p, R) of the home pose; home_search: (p, R)
    of the home pose SEARCH goes to (turned toward the target's last estimate; None: ``home``); d_min: |o - e| of
    eq (6)'s closest obstacle point; t_v (6,): the target velocity to follow; v_link (3,): the arm-link
    repulsion; esc: the escape's result (local_minimum, action, v_p, phi_gap, blocked, z_block, disp).
    """
    g = lambda name: float(getattr(params, name))  # noqa: E731
    esc = SimpleNamespace(**esc) if isinstance(esc, dict) else esc
    t = float(t)
    dt = g("dt_plan")
    corridor = g("lm_test") > 0.5
    retreat = g("retreat") > 0.5
    found = bool(target.found)
    prev = int(state.mode)
    p_e, r_e = np.asarray(kin.p_grip, np.float64), np.asarray(kin.r_grip, np.float64)
    p_cam, r_cam = np.asarray(kin.p_cam, np.float64), np.asarray(kin.r_cam, np.float64)
    e_cam = np.asarray(robot.e_cam, np.float64)
    t_v = np.zeros(6) if t_v is None else np.asarray(t_v, np.float64)
    v_prev = np.asarray(state.v_prev, np.float64)
    blocked = bool(esc.blocked)
    esc_action_in = int(esc.action)
    hold_r0 = mat_from_rotvec(state.hold_r)
    gp_prev = np.asarray(state.grasp_point, np.float64)

    # GRASP_APPROACH's entry test: within d_g (from E, or from the camera plane), the way clear, the target slow
    e_ref = e_cam * np.array([1.0, 1.0, 1.0 - g("dg_from_camera")])
    dist_t = float(np.linalg.norm(_centre(target, camera) - e_ref))
    clear = (not blocked) if corridor else float(d_min) >= g("ga_clear") * dist_t
    near = dist_t < g("d_g") and clear and float(np.linalg.norm(t_v[:3])) <= g("ga_max_speed")

    # an escape running: the paper holds it for escape_hold_s; lm_test = 1 at most that long and while needed
    holding = False
    if prev == Mode.ESCAPE and t < float(state.escape_until):
        if not corridor:
            holding = True
        elif int(state.escape_action) == EscapeAction.ROTATE:
            holding = _angle(hold_r0, r_e) > ROT_TOL
        elif blocked:
            holding = float(np.linalg.norm(np.asarray(state.esc_goal, np.float64) - p_e)) >= g("grasp_tol")
        else:
            holding = t - float(state.blocked_t) < g("clear_hold_s")

    at_grasp = float(np.linalg.norm(gp_prev - p_e)) < g("grasp_tol")
    if corridor:
        at_grasp = at_grasp and not bool(state.hold_on) and _angle(mat_from_rotvec(state.grasp_r), r_e) < g("grasp_rot_tol")

    gone = not np.asarray(target.mask, bool).any()
    g_cam = r_cam.T @ (gp_prev - p_cam)
    off_side = False
    if not gone and g_cam[2] > 1e-3:
        u_g = float(camera.fx) * g_cam[0] / g_cam[2] + float(camera.cx)
        off_side = abs(float(np.asarray(target.uv)[0]) - u_g) * g_cam[2] / float(camera.fx) > g("ga_leave")
    abort = g("ga_abort") > 0.5 and (gone or off_side or (corridor and blocked)
                                     or (t - float(state.mode_t) > g("ga_timeout_s") and not at_grasp))
    missed = (g("regrasp") > 0.5 and prev == Mode.GRASPED and found and not bool(state.lifted)
              and float(target.d) > e_cam[2] + REGRASP_MARGIN)

    if prev == Mode.GRASPED and not missed:
        mode = Mode.GRASPED
    elif prev == Mode.GRASP_APPROACH and not abort:
        mode = Mode.GRASPED if at_grasp else Mode.GRASP_APPROACH
    elif found and near:    # an abandoned grasp approach is entered afresh, through APPROACH
        mode = Mode.APPROACH if prev == Mode.GRASP_APPROACH else Mode.GRASP_APPROACH
    elif holding:
        mode = Mode.ESCAPE
    elif found and bool(esc.local_minimum):
        mode = Mode.ESCAPE
    elif found:
        mode = Mode.APPROACH
    else:
        mode = Mode.SEARCH

    # escape bookkeeping
    escaping = mode == Mode.ESCAPE
    escape_until, esc_goal = float(state.escape_until), np.asarray(state.esc_goal, np.float64)
    if escaping and not holding:
        start = True
        action, esc_v = esc_action_in, np.asarray(esc.v_p, np.float64)
        escape_until, esc_goal = t + g("escape_hold_s"), p_e + np.asarray(esc.disp, np.float64)
    elif escaping:
        start = False
        action, esc_v = int(state.escape_action), np.asarray(state.escape_v_p, np.float64)
    else:
        start = False
        action, esc_v = int(EscapeAction.NONE), np.zeros(6)

    # a ROTATE (lm_test = 1): the orientation turned onto the gap, held until the camera is past the blocking plane
    hold_r, gap_n = np.asarray(state.hold_r, np.float64), np.asarray(state.gap_n, np.float64)
    pass_p, pass_u = np.asarray(state.pass_p, np.float64), np.asarray(state.pass_u, np.float64)
    if start and esc_action_in == EscapeAction.ROTATE and corridor:
        axis = r_cam[:, 2]
        phi = float(esc.phi_gap)
        hold_r = rotvec_from_mat(_level(axis, g("gap_level")) @ mat_from_rotvec(axis * phi) @ r_e)
        gap_n = r_cam @ np.array([-np.sin(phi), np.cos(phi), 0.0])
        pass_p, pass_u = p_cam + axis * float(esc.z_block), axis.copy()
        hold_on = True
    else:
        flat = pass_u - pass_u[2] * EZ
        flat = flat / max(float(np.linalg.norm(flat)), 1e-6)
        passed = float((p_cam - pass_p) @ flat) > g("rot_pass")
        hold_on = bool(state.hold_on) and not passed and mode not in (Mode.SEARCH, Mode.GRASPED)

    # the grasp point and orientation
    enter = mode == Mode.GRASP_APPROACH and prev != Mode.GRASP_APPROACH
    m = np.asarray(target.mask, bool)
    cut = bool(m[0].any() or m[-1].any() or m[:, 0].any() or m[:, -1].any())   # the blob reaches the frame's edge
    cut = cut or (m & valid(np.asarray(depth, np.float64), camera)).sum() < TRACK_VALID * m.sum()   # or d_min
    in_range = found and float(target.d) >= float(camera.d_min) + TRACK_MARGIN
    seen = in_range and not (g("track_whole") > 0.5 and cut)
    track = mode == Mode.GRASP_APPROACH and prev == Mode.GRASP_APPROACH and seen and g("ga_track") > 0.5
    if enter or track:
        gp = grasp_point(depth, target, e_cam, p_e, r_cam, camera, g("grasp_aim"), g("aim_level"))
    elif prev == Mode.GRASP_APPROACH:
        gp = gp_prev + g("vel_ff") * dt * t_v[:3]
    else:
        gp = gp_prev.copy()
    if (enter or track) and in_range:
        grasp_r = rotvec_from_mat(mat_from_rotvec(np.asarray(s_attf, np.float64)[3:]) @ r_e)
    elif enter:
        grasp_r = rotvec_from_mat(r_e)
    else:
        grasp_r = np.asarray(state.grasp_r, np.float64)

    # after the grasp: the lift (within the gap's plane after a ROTATE, with retreat), the recorded path
    lift_h = g("lift_height") if retreat else LIFT_HEIGHT
    along = EZ - (EZ @ gap_n) * gap_n
    lift_dir = along / along[2] if retreat and along[2] > 0.5 else EZ
    lift_p = gp + lift_h * lift_dir
    lifted = mode == Mode.GRASPED and (bool(state.lifted) or (
        prev == Mode.GRASPED and float(np.linalg.norm(lift_p - p_e)) < g("grasp_tol")))
    use_lift = mode == Mode.GRASPED and not lifted and (not bool(has_p_ext) or retreat)
    path = np.asarray(state.path_p, np.float64)
    n_slots = path.shape[0]
    raise_ = lift_h * lift_dir
    i_path = int(state.path_n) - 1 if lifted and not bool(state.lifted) else int(state.path_i)
    waypoint = lambda i: path[min(max(i, 0), n_slots - 1)] + raise_  # noqa: E731
    path_r = np.asarray(state.path_r, np.float64)
    if (lifted and prev == Mode.GRASPED and retreat and i_path >= 0
            and float(np.linalg.norm(waypoint(i_path) - p_e)) < g("path_tol")):
        i_path -= 1
    retracing = retreat and lifted and i_path >= 0
    # lost_retrace: lost in the grasp approach -> back along the recorded path first (newest waypoint first)
    back = g("lost_retrace") > 0.5
    if back and mode == Mode.SEARCH and prev == Mode.GRASP_APPROACH:
        i_path = int(state.path_n) - 1
    if mode not in (Mode.SEARCH, Mode.GRASPED):
        i_path = -1
    s_active = back and mode == Mode.SEARCH and i_path >= 0
    at = lambda i: min(max(i, 0), n_slots - 1)  # noqa: E731
    if s_active and float(np.linalg.norm(path[at(i_path)] - p_e)) < g("path_tol"):
        i_path -= 1
    s_retracing = s_active and i_path >= 0

    # the external goal (eq 9): SEARCH and the grasp phases
    goal_ext, v_ext = p_e.copy(), np.zeros(6)
    if not found or prev >= Mode.GRASP_APPROACH:
        home_p, home_r = np.asarray(home[0], np.float64), np.asarray(home[1], np.float64)
        if use_lift:
            goal_ext, goal_r = lift_p, r_e
        elif retracing:               # the waypoint, with the orientation E had there
            goal_ext, goal_r = waypoint(i_path), mat_from_rotvec(path_r[min(max(i_path, 0), n_slots - 1)])
        elif s_retracing:             # back along the approach path, before searching
            goal_ext, goal_r = path[at(i_path)].copy(), mat_from_rotvec(path_r[at(i_path)])
        elif bool(has_p_ext):
            goal_ext, goal_r = np.asarray(p_ext, np.float64)[:3], mat_from_rotvec(np.asarray(p_ext, np.float64)[3:])
        elif mode == Mode.GRASPED and retreat:
            goal_ext, goal_r = path[0] + raise_, r_e          # the retreat's end: the path's start, orientation held
        elif mode == Mode.SEARCH and home_search is not None:
            goal_ext, goal_r = np.asarray(home_search[0], np.float64), np.asarray(home_search[1], np.float64)
        else:
            goal_ext, goal_r = home_p, home_r
        v_ext = servo(np.concatenate([goal_ext - p_e, rotation_error(goal_r, r_e)]), v_prev, params)

    rep = np.concatenate([np.asarray(v_repf, np.float64), np.zeros(3)])
    rot_hold = rotation_error(mat_from_rotvec(hold_r), r_e)
    if hold_on:
        rot_ga = rot_hold
    elif corridor:
        rot_ga = rotation_error(mat_from_rotvec(grasp_r), r_e)
    else:
        rot_ga = np.zeros(3)
    v_ga = servo(np.concatenate([gp - p_e, rot_ga]), v_prev, params, np.concatenate([t_v[:3], np.zeros(3)]))
    s_held = np.concatenate([np.asarray(s_attf, np.float64)[:3], rot_hold if hold_on else np.asarray(s_attf)[3:]])
    ff = np.concatenate([t_v[:3], np.zeros(3) if hold_on else t_v[3:]])
    v_att = hold_back(servo(s_held, v_prev, params, ff), v_repf, params)

    esc_cmd = esc_v
    if escaping and corridor:
        if action == EscapeAction.ROTATE:
            esc_v = servo(np.concatenate([np.zeros(3), rot_hold]), v_prev, params)
            esc_cmd = esc_v
        elif blocked:
            to_goal = servo(np.concatenate([esc_goal - p_e, np.zeros(3)]), v_prev, params)
            to_goal[:3] = clip_norm(to_goal[:3], min(g("v_max"), g("v_escape")))
            esc_cmd = to_goal + rep
        else:
            esc_cmd = rep.copy()
        if action == EscapeAction.UP and found:
            pitch, yaw = bearing(target, camera)
            # the bearing, and the jaws across the target about the optical axis
            look = servo(np.concatenate([np.zeros(3), r_cam @ np.array([pitch, yaw, jaw_roll(target)])]), v_prev,
                         params)
            esc_cmd = np.concatenate([esc_cmd[:3], look[3:]])

    if mode == Mode.SEARCH:
        v_p = v_ext + rep
    elif mode == Mode.APPROACH:
        v_p = v_att + rep
    elif mode == Mode.ESCAPE:
        v_p = np.asarray(esc_cmd, np.float64)
    elif mode == Mode.GRASP_APPROACH:
        v_p = v_ga
    elif prev == Mode.GRASPED:
        v_p = v_ext + rep * g("mem_on")
    else:
        v_p = np.zeros(6)                                  # the step the gripper closes
    link = np.zeros(3) if v_link is None else np.asarray(v_link, np.float64)
    v_p = clip_twist(v_p + np.concatenate([link, np.zeros(3)]), params)

    # the base: toward the expected gripper position (the paper) or the goal (base_goal)
    if mode == Mode.APPROACH:
        p_expected = p_e + np.asarray(s_attf, np.float64)[:3]
    elif g("base_goal") > 0.5:
        p_expected = goal_ext
    else:
        p_expected = p_e + v_p[:3] * dt
    if mode in (Mode.SEARCH, Mode.APPROACH) or (mode == Mode.GRASPED and not retreat):
        v_fwd, v_base = base_motion(p_expected, float(q[0]), robot, params)
    else:
        v_fwd, v_base = 0.0, np.zeros(2)

    # the approach path (E every path_step), moved with the base's commanded motion
    path_p = path - np.concatenate([np.asarray(state.v_base_prev, np.float64) * dt, [0.0]])
    path_n = int(state.path_n)
    if mode in (Mode.APPROACH, Mode.ESCAPE, Mode.GRASP_APPROACH):
        if path_n == 0 or float(np.linalg.norm(p_e - path_p[min(max(path_n - 1, 0), n_slots - 1)])) > g("path_step"):
            path_p[min(path_n, n_slots - 1)] = p_e
            path_r = path_r.copy()
            path_r[min(path_n, n_slots - 1)] = rotvec_from_mat(r_e)
            path_n = min(path_n + 1, n_slots)
    if s_active:                      # the retraced part of the path is dropped
        path_n = max(i_path + 1, 0)

    return dict(mode=int(mode), v_p=v_p, v_arm=v_p - np.concatenate([v_base, np.zeros(4)]), v_fwd=v_fwd,
                v_base=v_base, gripper=mode == Mode.GRASPED, escape_action=int(action), escape_until=escape_until,
                escape_v_p=np.asarray(esc_v, np.float64), grasp_point=gp, lifted=lifted, path_p=path_p,
                path_r=path_r, path_n=path_n, path_i=i_path, hold_r=hold_r, hold_on=hold_on, pass_p=pass_p,
                pass_u=pass_u, grasp_r=grasp_r, gap_n=gap_n, blocked_t=t if blocked else float(state.blocked_t),
                esc_goal=esc_goal)
