"""Motion decision, Sec. III-C (eqs 7-10, servo, phases, retreat, base motion); oracles: hand values, tiny
discrete simulations and ariojax.reference.decision, for the paper's reading and the shipped planner."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ariojax.jmath import so3_exp, so3_log
from ariojax.kinematics import forward_kinematics, gripper_pose
from ariojax.npmath import mat_from_rotvec, rotvec_from_mat
from ariojax.params import PlannerParams, camera_params, paper_params, replace
from ariojax.planner import decision
from ariojax.planner.control import joint_rates
from ariojax.planner.escape import EscapeResult
from ariojax.planner.types import (PATH_SLOTS, AttractiveState, EscapeAction, Mode, Observation, PivotState,
                                   PlannerState, TargetObs)
from ariojax.reference import decision as ref
from ariojax.reference.step import gripper_pose as np_gripper_pose
from ariojax.reference.step import jacobian as np_jac, forward_kinematics as np_fk
from ariojax.robot import load_robot_params

from scenes import PARAM_SETS  # tests/planner is on sys.path

PAPER = paper_params()
SHIPPED = PlannerParams()
CAM = camera_params(80, 60)
F32 = jnp.float32
MASK = np.zeros((CAM.height, CAM.width), bool)
MASK[26:34, 36:44] = True


@pytest.fixture(scope="module")
def robot():
    return load_robot_params()


@pytest.fixture(scope="module")
def decide_jit(robot):
    """decide jitted once for the module: (state, DecisionInputs, params) -> Decision."""
    return jax.jit(lambda state, inputs, params: decision.decide(state, inputs, robot, params, CAM))


def _inputs(target, depth, v_attf, s_attf, v_repf, esc, kin, q, t, p_ext, has, d_min, t_v, v_link):
    """decide's DecisionInputs from flat values (float32 arrays; target never seen before)."""
    f = lambda x: jnp.asarray(x, F32)  # noqa: E731
    obs = Observation(depth=f(depth), target=target, q=f(q), t=f(t), p_ext=f(p_ext), has_p_ext=jnp.asarray(has))
    return decision.DecisionInputs(obs=obs, kin=kin, esc=esc,
                                   att=decision.Attraction(v_attf=f(v_attf), s_attf=f(s_attf), t_v=f(t_v)),
                                   rep=decision.Repulsion(v_repf=f(v_repf), d_min=f(d_min), v_link=f(v_link)))


def init_state(robot):
    """A fresh state (as plan_step's init_state; built here so this module does not import step.py)."""
    z = lambda *s: jnp.zeros(s, F32)  # noqa: E731
    return PlannerState(att=AttractiveState(s_att=z(6), e_r=z(6), t=z(), valid=jnp.asarray(False)),
                        pivot=PivotState(v_rep_r=z(3), t=z(), valid=jnp.asarray(False)),
                        mode=jnp.asarray(0, jnp.int32), escape_action=jnp.asarray(0, jnp.int32), escape_until=z(),
                        grasp_point=z(3), step=jnp.asarray(0, jnp.int32), escape_v_p=z(6), lifted=jnp.asarray(False),
                        blocked_t=jnp.asarray(-1e3, F32))


def _esc(local_minimum=False, action=EscapeAction.NONE, v_p=np.zeros(6), phi_gap=0.0, blocked=False, z_block=1.0,
         disp=np.zeros(3)):
    z = jnp.asarray(0.0, F32)
    return EscapeResult(local_minimum=jnp.asarray(local_minimum), action=jnp.asarray(int(action), jnp.int32),
                        v_p=jnp.asarray(v_p, F32), phi_gap=jnp.asarray(phi_gap, F32), w_gap=z, d_top=z, d_left=z,
                        d_right=z, gap_found=jnp.asarray(False), blocked=jnp.asarray(blocked),
                        z_block=jnp.asarray(z_block, F32), disp=jnp.asarray(disp, F32))


def _target(found, uv, d, mask=None, wh=(10.0, 10.0), phi=0.0):
    mask = MASK if mask is None else mask
    return TargetObs(found=jnp.asarray(found), uv=jnp.asarray(uv, F32), d=jnp.asarray(d, F32),
                     wh=jnp.asarray(wh, F32), phi=jnp.asarray(phi, F32), theta=jnp.asarray(0.0, F32),
                     mask=jnp.asarray(mask))


class Call:
    """decide's inputs (JAX), with defaults for a step at the home pose; ``run`` calls the jitted decide."""

    def __init__(self, robot, decide_jit, q=None):
        self.robot, self.decide = robot, decide_jit
        self.q = jnp.asarray(robot.q_home if q is None else q, F32)
        self.kin = forward_kinematics(self.q, robot)
        self.depth = jnp.zeros((CAM.height, CAM.width), F32)

    def run(self, state, target, params, esc=None, t=1.0, v_attf=np.zeros(6), s_attf=np.zeros(6), v_repf=np.zeros(3),
            p_ext=np.zeros(6), has=False, d_min=100.0, t_v=np.zeros(6), v_link=np.zeros(3), kin=None, depth=None):
        depth = self.depth if depth is None else jnp.asarray(depth, F32)
        inputs = _inputs(target, depth, v_attf, s_attf, v_repf, _esc() if esc is None else esc,
                         self.kin if kin is None else kin, self.q, t, p_ext, has, d_min, t_v, v_link)
        return self.decide(state, inputs, params)


@pytest.fixture(scope="module")
def call(robot, decide_jit):
    return Call(robot, decide_jit)


# ----------------------------------------------------------------------------- eqs (9), (10), base

def test_p_ext_velocity_hand_values():
    """Eq (9), the paper: (P_ext - E_R) / dt_plan (0.25 s), clipped; the shipped servo: att_gain of it per 0.1 s."""
    e_r = jnp.asarray([0.5, 0.0, 0.8, 0.0, 0.0, 0.0], F32)
    step = jnp.asarray([0.01, -0.02, 0.0, 0.0, 0.0, 0.1], F32)
    v = decision.p_ext_velocity(e_r + step, e_r, PAPER)
    np.testing.assert_allclose(np.asarray(v), [0.04, -0.08, 0.0, 0.0, 0.0, 0.4], atol=1e-6)
    v = decision.p_ext_velocity(e_r + step, e_r, SHIPPED)
    np.testing.assert_allclose(np.asarray(v), 0.5 * np.asarray(step) / 0.1, atol=1e-6)
    # far away: translation clipped to v_max, rotation to omega_max, directions kept
    v = np.asarray(decision.p_ext_velocity(e_r + jnp.asarray([3.0, 4.0, 0.0, 0.0, 2.0, 0.0], F32), e_r, PAPER))
    np.testing.assert_allclose(v[:3], [0.6 * 0.25, 0.8 * 0.25, 0.0], atol=1e-6)
    np.testing.assert_allclose(v[3:], [0.0, float(PAPER.omega_max), 0.0], atol=1e-6)


@pytest.mark.parametrize("pname", sorted(PARAM_SETS))
def test_p_ext_velocity_rotation_is_the_relative_rotation(pname):
    """The angular part is log(R_ext R_E^T) per dt (times att_gain): integrating it for dt / att_gain from R_E
    lands on R_ext."""
    rng = np.random.default_rng(0)
    p = replace(PARAM_SETS[pname], omega_max=100.0, v_max=100.0)
    for _ in range(20):
        e_r, p_ext = rng.normal(size=6), rng.normal(size=6)
        e_r[3:] *= 0.8
        p_ext[3:] *= 0.8
        v = np.asarray(decision.p_ext_velocity(jnp.asarray(p_ext, F32), jnp.asarray(e_r, F32), p), float)
        span = float(p.dt_plan) / float(p.att_gain)
        r_end = np.asarray(so3_exp(jnp.asarray(v[3:] * span, F32))) @ np.asarray(so3_exp(jnp.asarray(e_r[3:], F32)))
        np.testing.assert_allclose(r_end, np.asarray(so3_exp(jnp.asarray(p_ext[3:], F32))), atol=2e-5)
        np.testing.assert_allclose(v, ref.p_ext_velocity(p_ext, e_r, p), rtol=1e-4, atol=1e-4)


def test_potential_vector_eq10():
    v_atf = jnp.asarray([0.2, 0.0, 0.0, 0.1, 0.0, 0.0], F32)
    v = np.asarray(decision.potential_vector(v_atf, jnp.asarray([0.0, 0.2, 0.0], F32), PAPER))
    np.testing.assert_allclose(v, [0.25 / np.sqrt(2), 0.25 / np.sqrt(2), 0.0, 0.1, 0.0, 0.0], atol=1e-6)
    v = np.asarray(decision.potential_vector(v_atf, jnp.asarray([-0.1, 0.05, 0.0], F32), PAPER))
    np.testing.assert_allclose(v, [0.1, 0.05, 0.0, 0.1, 0.0, 0.0], atol=1e-6)


@pytest.mark.parametrize("yaw, target, expect", [
    (0.0, [0.8, 0.0, 0.7], [0.15, 0.0]),               # 0.7 m from the mount (0.1, 0): excess 0.15
    (0.0, [1.5, 0.0, 0.7], [0.3, 0.0]),                # clipped to v_base_max
    (0.0, [0.5, 0.2, 0.7], [0.0, 0.0]),                # inside the workspace
    (0.0, [-1.0, 0.0, 0.7], [0.0, 0.0]),               # behind: only forward, so nothing
    (np.pi / 2, [0.0, 0.8, 0.7], [0.0, 0.15]),         # heading +y, mount at (0, 0.1)
    (0.0, [0.1 + 0.7 * np.cos(0.5), 0.7 * np.sin(0.5), 0.7], [0.15 * np.cos(0.5), 0.0]),  # along heading
])
def test_base_motion_hand_values(robot, yaw, target, expect):
    q = jnp.asarray([yaw, 0, 0, 0, 0, 0], F32)
    v_fwd, v_base = decision.base_motion(jnp.asarray(target, F32), q, robot, SHIPPED)
    np.testing.assert_allclose(np.asarray(v_base), expect, atol=1e-6)
    np.testing.assert_allclose(float(v_fwd), np.linalg.norm(expect), atol=1e-6)
    f, b = ref.base_motion(np.array(target), yaw, robot, SHIPPED)
    np.testing.assert_allclose(np.asarray(v_base), b, atol=1e-6)


def test_base_and_arm_do_not_add_up_twice(robot):
    """Arm rates for V_p - v_base plus the base translation give back V_p at the gripper (the paper's
    unweighted eq 11, undamped)."""
    q = np.array([0.2, 0.1, -1.0, 1.7, -0.3, 0.2])
    v_p = jnp.asarray([0.2, 0.05, -0.03, 0.0, 0.0, 0.0], F32)
    _, v_base = decision.base_motion(jnp.asarray([1.2, 0.3, 0.7], F32), jnp.asarray(q, F32), robot, PAPER)
    assert float(jnp.linalg.norm(v_base)) > 0.1
    v_arm = decision.arm_share(v_p, v_base)
    j = np_jac(np_fk(q, robot))
    qdot, _ = joint_rates(jnp.asarray(j, F32), v_arm, jnp.asarray(q, F32), robot, replace(PAPER, dls_lambda=0.0))
    total = j @ np.asarray(qdot, float) + np.concatenate([np.asarray(v_base), np.zeros(4)])
    np.testing.assert_allclose(total, np.asarray(v_p), atol=1e-4)


def test_base_goal_drives_toward_the_external_goal(robot, call):
    """SEARCH toward a P_ext 0.9 m ahead, beyond the workspace: base_goal = 1 drives by k_base times the goal's
    excess; the paper compares E + V_p dt_plan instead (inside the workspace here: the base stands)."""
    e_r = np.asarray(gripper_pose(call.q, robot))
    p_ext = e_r + np.array([0.4, 0.0, 0.0, 0.0, 0.0, 0.0])
    lost = _target(False, [40.0, 30.0], 0.0, np.zeros_like(MASK))
    s0 = init_state(robot)
    d = call.run(s0, lost, SHIPPED, p_ext=p_ext, has=True)
    excess = np.linalg.norm(p_ext[:2] - np.asarray(robot.arm_mount)[:2]) - SHIPPED.workspace_radius
    assert int(d.mode) == Mode.SEARCH and excess > 0.05
    np.testing.assert_allclose(float(d.v_fwd), min(SHIPPED.k_base * excess, float(robot.v_base_max)), rtol=1e-4)
    d = call.run(s0, lost, replace(SHIPPED, base_goal=0.0), p_ext=p_ext, has=True)
    assert float(d.v_fwd) == 0.0


def test_home_pose_keeps_base_yaw(robot):
    q = jnp.asarray([0.7, 0.3, -0.5, 1.0, 0.2, 0.1], F32)
    home = decision.home_kinematics(q, robot)
    q_home = np.asarray(robot.q_home, float).copy()
    q_home[0] = 0.7
    np.testing.assert_allclose(np.asarray(home.p_grip), np_gripper_pose(q_home, robot)[:3], atol=1e-5)
    np.testing.assert_allclose(np.asarray(home.r_grip), np_fk(q_home, robot).r_grip, atol=1e-5)


# ----------------------------------------------------------------------------- servo, feed-forward, hold-back

servo_jit = jax.jit(decision.servo)


@pytest.mark.parametrize("pname", sorted(PARAM_SETS))
def test_latency_predictor_removes_the_step_response_oscillation(pname):
    """A constant target 1 cm away, one period of latency (the command computed at step k moves E during the
    next period: e_{k+1} = e_k - dt u_{k-1}). The paper's servo (u = e / dt) oscillates undamped,
    e = e0 (1, 1, 0, -1, -1, 0, ...); the shipped one (half the error left after the command in flight)
    converges without overshoot, e_k = (1 - att_gain)^(k-1) e0."""
    params = PARAM_SETS[pname]
    dt = float(params.dt_plan)
    e0 = np.array([0.01, 0.0, 0.0, 0.0, 0.0, 0.0])
    e, u_prev, errors = e0.copy(), np.zeros(6), []
    for _ in range(24):
        errors.append(e[0])
        u = np.asarray(servo_jit(jnp.asarray(e, F32), jnp.asarray(u_prev, F32), params), float)
        e, u_prev = e - dt * u_prev, u
    errors = np.array(errors) / e0[0]
    if pname == "paper":
        np.testing.assert_allclose(errors, np.tile([1, 1, 0, -1, -1, 0], 4), atol=1e-5)
    else:
        g = float(params.att_gain)
        np.testing.assert_allclose(errors[1:], (1 - g) ** np.arange(23), atol=1e-5)
        assert np.all(errors >= -1e-6) and errors[-1] < 1e-5


@pytest.mark.parametrize("pname", sorted(PARAM_SETS))
def test_feed_forward_follows_a_moving_target(robot, call, pname):
    """APPROACH with the target exactly where E is headed (S_attf = 0) but moving at 5 cm/s: vel_ff = 1 commands
    the target's velocity (no lag), the paper nothing."""
    params = PARAM_SETS[pname]
    state = replace(init_state(robot), mode=jnp.asarray(Mode.APPROACH, jnp.int32))
    t_v = np.array([0.05, -0.02, 0.0, 0.0, 0.0, 0.0])
    d = call.run(state, _target(True, [40.0, 30.0], 0.6), params, t_v=t_v)
    assert int(d.mode) == Mode.APPROACH
    np.testing.assert_allclose(np.asarray(d.v_p), float(params.vel_ff) * t_v, atol=1e-6)


def test_hold_back_removes_the_attractions_part_toward_the_obstacle(robot, call):
    """rep_hold: V_att's component against V_repf goes, fully once |V_repf| >= V_m / 2, in proportion below;
    the component away from it and across it stays; the paper (rep_hold 0) keeps V_att."""
    v_att = jnp.asarray([0.2, 0.1, 0.0, 0.0, 0.3, 0.0], F32)
    for n, share in ((0.15, 1.0), (0.0625, 0.5)):
        v_rep = jnp.asarray([-n, 0.0, 0.0], F32)
        out = np.asarray(decision.hold_back(v_att, v_rep, SHIPPED))
        np.testing.assert_allclose(out, [0.2 * (1 - share), 0.1, 0.0, 0.0, 0.3, 0.0], atol=1e-6)
        np.testing.assert_allclose(out, ref.hold_back(np.asarray(v_att), np.asarray(v_rep), SHIPPED), atol=1e-7)
        np.testing.assert_allclose(np.asarray(decision.hold_back(v_att, v_rep, PAPER)), np.asarray(v_att))
    away = np.asarray(decision.hold_back(v_att, jnp.asarray([0.2, 0.0, 0.0], F32), SHIPPED))
    np.testing.assert_allclose(away, np.asarray(v_att))
    # in APPROACH: V_p = hold_back(servo(S_attf)) + [V_repf; 0]
    state = replace(init_state(robot), mode=jnp.asarray(Mode.APPROACH, jnp.int32))
    s_attf = np.array([0.02, 0.01, 0.0, 0.0, 0.0, 0.0])
    d = call.run(state, _target(True, [40.0, 30.0], 0.6), SHIPPED, s_attf=s_attf, v_repf=[-0.15, 0.0, 0.0])
    np.testing.assert_allclose(np.asarray(d.v_p), [-0.15, 0.05, 0.0, 0.0, 0.0, 0.0], atol=1e-6)


# ----------------------------------------------------------------------------- grasp approach

def test_grasp_distance_from_the_camera(robot, call):
    """A target on the optical axis 0.28 m deep: |D(T, E)| = 0.18 m from E (0.1 m ahead of the camera) is
    within d_g, from the camera plane (E_D at depth 0) 0.28 m is not; at 0.19 m both are."""
    state = replace(init_state(robot), mode=jnp.asarray(Mode.APPROACH, jnp.int32))
    axis = [CAM.cx, CAM.cy]
    assert float(robot.e_cam[2]) == pytest.approx(0.1) and abs(float(robot.e_cam[0])) < 1e-9
    for d, from_e, from_camera in ((0.28, Mode.GRASP_APPROACH, Mode.APPROACH),
                                   (0.19, Mode.GRASP_APPROACH, Mode.GRASP_APPROACH)):
        tg = _target(True, axis, d)
        assert int(call.run(state, tg, PAPER).mode) == from_e
        assert int(call.run(state, tg, SHIPPED).mode) == from_camera


def _cylinder(radius=0.03, dist=0.3):
    """A vertical cylinder (axis along camera y at x = 0, z = dist) seen head-on: (depth, target, axis point)."""
    h, w = CAM.height, CAM.width
    v, u = np.mgrid[0:h, 0:w].astype(float)
    k = (u - CAM.cx) / CAM.fx
    # ray (k z, ., z) meets x^2 + (z - dist)^2 = r^2: (1 + k^2) z^2 - 2 dist z + dist^2 - r^2 = 0
    a, b, c = 1 + k * k, -2 * dist, dist * dist - radius * radius
    disc = b * b - 4 * a * c
    hit = (disc >= 0) & (np.abs(v - CAM.cy) < 20)
    depth = np.where(hit, (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a), 0.0).astype(np.float32)
    cols = np.nonzero(hit.any(axis=0))[0]
    rows = np.nonzero(hit.any(axis=1))[0]
    target = TargetObs(found=jnp.asarray(True), uv=jnp.asarray([cols.mean(), rows.mean()], F32),
                       d=jnp.asarray(np.median(depth[hit]), F32),
                       wh=jnp.asarray([rows.size, cols.size], F32), phi=jnp.asarray(np.pi / 2, F32),
                       theta=jnp.asarray(0.0, F32), mask=jnp.asarray(hit))
    return depth, target, np.array([0.0, 0.0, dist])


grasp_point_jit = jax.jit(decision.grasp_point)


def test_grasp_point_on_the_axis_of_a_round_target():
    """grasp_aim = 0.5: half the target's measured width beyond its median depth along the line of sight, on
    a cylinder that is (within a few mm) its axis; aim 0 (the paper): the nearest surface point, a radius in
    front of it; the shipped aim (0.9) by the reference."""
    depth, target, axis = _cylinder()
    e = jnp.asarray([0.0, 0.0, 0.1], F32)
    eye = jnp.eye(3, dtype=F32)

    def gp(aim):   # with p_grip = e and R = I the grasp point is in the camera frame
        return np.asarray(grasp_point_jit(jnp.asarray(depth), target, e, e, eye, CAM, jnp.float32(aim)))
    np.testing.assert_allclose(gp(0.5), axis, atol=0.006)
    near = gp(0.0)
    assert abs(np.linalg.norm(near - axis) - 0.03) < 0.002 and near[2] < axis[2]
    np_target = jax.tree.map(np.asarray, target)
    for aim in (0.0, 0.5, SHIPPED.grasp_aim):
        np.testing.assert_allclose(gp(aim), ref.grasp_point(depth, np_target, np.asarray(e), np.asarray(e), np.eye(3),
                                                            CAM, aim), atol=1e-5)


def test_grasp_point_aim_runs_level_for_a_target_seen_from_above():
    """aim_level: the camera looks 45 degrees down; the aim offset (aim x wh[1] d / fx) runs along the line
    of sight's horizontal direction, so the point stays at the seen centre's height; without it, along the
    line of sight (lower by the offset's sine). Hand-derived, and the reference agrees."""
    c = s = np.sqrt(0.5)
    r = np.array([[0.0, -s, c], [-1.0, 0.0, 0.0], [0.0, -c, -s]])      # columns: the camera's x, y, z in B0
    e = np.array([0.0, 0.0, 0.1])
    target = _target(True, [CAM.cx, CAM.cy], 0.2, wh=(30.0, 15.0))
    width = 15.0 * 0.2 / CAM.fx
    seen = r @ (np.array([0.0, 0.0, 0.2]) - e)                          # the centre, with E at B0's origin
    want = {1.0: seen + 0.9 * width * np.array([1.0, 0.0, 0.0]), 0.0: seen + 0.9 * width * np.array([c, 0.0, -s])}
    np_target = jax.tree.map(np.asarray, target)
    for level, w in want.items():
        got = np.asarray(grasp_point_jit(call_depth(), target, jnp.asarray(e, F32), jnp.zeros(3, F32),
                                         jnp.asarray(r, F32), CAM, jnp.float32(0.9), jnp.float32(level)))
        np.testing.assert_allclose(got, w, atol=1e-6)
        np.testing.assert_allclose(ref.grasp_point(call_depth(), np_target, e, np.zeros(3), r, CAM, 0.9, level), w,
                                   atol=1e-9)


def call_depth():
    """A flat depth image at 0.2 m (the grasp point with aim > 0 reads only the TargetObs)."""
    return np.full((CAM.height, CAM.width), 0.2, np.float32)


def test_grasp_point_is_the_mask_point_closest_to_e(robot):
    """aim 0: a tilted plane seen through a mask: the closest mask pixel to E, moved into B0."""
    h, w = CAM.height, CAM.width
    vv, uu = np.mgrid[0:h, 0:w]
    depth = (0.30 + 0.002 * (uu - 40) + 0.001 * (vv - 30)).astype(np.float32)
    mask = (np.abs(uu - 50) < 8) & (np.abs(vv - 25) < 6)
    x = (uu - CAM.cx) * depth / CAM.fx
    y = (vv - CAM.cy) * depth / CAM.fy
    e = np.asarray(robot.e_cam, float)
    d2 = np.where(mask, (x - e[0]) ** 2 + (y - e[1]) ** 2 + (depth - e[2]) ** 2, np.inf)
    k = np.unravel_index(np.argmin(d2), d2.shape)
    kin = forward_kinematics(jnp.asarray(robot.q_home), robot)
    tg = _target(True, [50.0, 25.0], 0.3, mask)
    gp = grasp_point_jit(jnp.asarray(depth), tg, robot.e_cam, kin.p_grip, kin.r_cam, CAM, jnp.float32(0.0))
    want = np.asarray(kin.p_grip) + np.asarray(kin.r_cam) @ (np.array([x[k], y[k], depth[k]]) - e)
    np.testing.assert_allclose(np.asarray(gp), want, atol=1e-5)


def test_grasp_approach_waits_for_a_slow_target(robot, call):
    """ga_max_speed: a target within d_g moving faster than 6 cm/s is followed (APPROACH), a slower one is
    grasped; the paper's limit (10 m/s) never waits."""
    state = replace(init_state(robot), mode=jnp.asarray(Mode.APPROACH, jnp.int32))
    near = _target(True, [CAM.cx, CAM.cy], 0.17)
    for speed, shipped in ((0.08, Mode.APPROACH), (0.04, Mode.GRASP_APPROACH)):
        t_v = np.array([speed, 0.0, 0.0, 0.0, 0.0, 0.0])
        assert int(call.run(state, near, SHIPPED, t_v=t_v).mode) == shipped
        assert int(call.run(state, near, PAPER, t_v=t_v).mode) == Mode.GRASP_APPROACH


def test_grasp_approach_waits_for_a_clear_way(robot, call):
    """ga_clear (0 in both presets): with ga_clear = 1 a target within d_g behind an obstacle point of C nearer
    to E than the target is not approached blind (the reference agrees); with lm_test = 1 the corridor decides
    instead (blocked: no GRASP_APPROACH)."""
    q = np.asarray(robot.q_home, float)
    state = replace(init_state(robot), mode=jnp.asarray(Mode.APPROACH, jnp.int32))
    target = _target(True, [40.0, 30.0], 0.25)          # |D(T, E)| = 0.15 < d_g
    guard = replace(PAPER, ga_clear=1.0)
    home = (np_fk(q, robot).p_grip, np_fk(q, robot).r_grip)

    def both(d_min, params, blocked=False):
        esc = _esc(blocked=blocked)
        got = int(call.run(state, target, params, esc=esc, d_min=d_min).mode)
        want = ref.decide(state, jax.tree.map(np.asarray, target), np.zeros((60, 80)), np.zeros(6), np.zeros(6),
                          np.zeros(3), jax.tree.map(np.asarray, esc), jax.tree.map(np.asarray, call.kin), q, 1.0,
                          np.zeros(6), False, home, robot, params, CAM, d_min=d_min)["mode"]
        assert got == want, (d_min, params.lm_test)
        return got
    assert both(0.08, guard) == Mode.APPROACH                     # obstacle 8 cm from E, target 15 cm
    assert both(0.15 * 1.05, guard) == Mode.GRASP_APPROACH        # the obstacle is beyond the target
    assert both(100.0, guard) == Mode.GRASP_APPROACH              # no obstacle point in C
    assert both(0.08, PAPER) == Mode.GRASP_APPROACH               # no guard
    near = _target(True, [40.0, 30.0], 0.18)                      # within d_g from the camera too
    target = near
    assert both(0.08, SHIPPED) == Mode.GRASP_APPROACH             # corridor clear: d_min does not matter
    assert both(100.0, SHIPPED, blocked=True) != Mode.GRASP_APPROACH


def _in_ga(robot, call, **fields):
    """A state in GRASP_APPROACH since t = 1, its grasp point 0.1 m ahead of E along the optical axis."""
    gp = np.asarray(call.kin.p_grip) + np.asarray(call.kin.r_cam)[:, 2] * 0.1
    return replace(init_state(robot), mode=jnp.asarray(Mode.GRASP_APPROACH, jnp.int32), mode_t=jnp.float32(1.0),
                   grasp_point=jnp.asarray(gp, F32), grasp_r=so3_log(call.kin.r_grip), **fields)


def test_grasp_approach_tracks_a_seen_target(robot, call):
    """ga_track: in GRASP_APPROACH the grasp point is measured again while the target is seen (beyond d_min +
    TRACK_MARGIN), so it follows a moved target; the paper keeps the point fixed on entry."""
    state = _in_ga(robot, call)
    moved = _target(True, [CAM.cx + 3.0, CAM.cy], 0.19)
    seen = np.where(MASK, 0.19, 0.0).astype(np.float32)      # the target's pixels measured (track_whole)
    d = call.run(state, moved, SHIPPED, t=1.5, depth=seen)
    want = grasp_point_jit(seen, moved, robot.e_cam, call.kin.p_grip, call.kin.r_cam, CAM,
                           jnp.float32(SHIPPED.grasp_aim), jnp.float32(SHIPPED.aim_level))
    assert int(d.mode) == Mode.GRASP_APPROACH
    np.testing.assert_allclose(np.asarray(d.grasp_point), np.asarray(want), atol=1e-6)
    d = call.run(state, moved, PAPER, t=1.5, depth=seen)
    np.testing.assert_allclose(np.asarray(d.grasp_point), np.asarray(state.grasp_point), atol=1e-7)
    # too near to be seen: the point moves with the kept target velocity (vel_ff dt_plan T_v a step)
    t_v = np.array([0.02, 0.01, 0.0, 0.0, 0.0, 0.0])
    d = call.run(state, replace(moved, d=jnp.float32(0.155)), SHIPPED, t=1.5, t_v=t_v)
    np.testing.assert_allclose(np.asarray(d.grasp_point), np.asarray(state.grasp_point) + 0.1 * t_v[:3], atol=1e-6)


@pytest.mark.parametrize("edge", ["top", "bottom", "left", "right", "too near"])
def test_grasp_approach_does_not_track_a_target_not_measured_whole(robot, call, edge):
    """track_whole: a target mask that reaches the image border (the target partly out of view), or with more
    than a tenth of its pixels nearer than d_min (no depth), biases the centre, depth and width: the grasp
    point is left to the kept velocity; without the switch it is re-measured. A whole blob is tracked."""
    state = _in_ga(robot, call)
    mask = MASK.copy()
    depth = np.where(mask, 0.19, 0.0)
    if edge == "too near":
        depth[26:28, 36:44] = 0.0                   # 16 of the 64 pixels without depth
    else:
        cut = {"top": (0, slice(36, 44)), "bottom": (-1, slice(36, 44)), "left": (slice(26, 34), 0),
               "right": (slice(26, 34), -1)}[edge]
        mask[cut] = True
        depth[cut] = 0.19
    moved = _target(True, [CAM.cx + 3.0, CAM.cy], 0.19, mask)
    d = call.run(state, moved, SHIPPED, t=1.5, depth=depth)
    np.testing.assert_allclose(np.asarray(d.grasp_point), np.asarray(state.grasp_point), atol=1e-7)
    d = call.run(state, moved, replace(SHIPPED, track_whole=0.0), t=1.5, depth=depth)
    np_target = jax.tree.map(np.asarray, moved)
    for p in (SHIPPED, replace(SHIPPED, track_whole=0.0)):
        np_args = [jax.tree.map(np.asarray, state), np_target, depth, np.zeros(6), np.zeros(6), np.zeros(3),
                   jax.tree.map(np.asarray, _esc()), jax.tree.map(lambda x: np.asarray(x, np.float64), call.kin),
                   np.asarray(call.q), 1.5, np.zeros(6), False, None]
        home = np_fk(np.asarray(robot.q_home, float), robot)
        np_args[-1] = (home.p_grip, home.r_grip)
        want_ref = ref.decide(*np_args, robot, p, CAM)["grasp_point"]
        got = call.run(state, moved, p, t=1.5, depth=depth).grasp_point
        np.testing.assert_allclose(np.asarray(got), want_ref, atol=2e-5)
    whole = np.where(MASK, 0.19, 0.0)
    d_whole = call.run(state, _target(True, [CAM.cx + 3.0, CAM.cy], 0.19), SHIPPED, t=1.5, depth=whole)
    assert np.linalg.norm(np.asarray(d_whole.grasp_point) - np.asarray(state.grasp_point)) > 1e-3
    want = grasp_point_jit(jnp.asarray(depth, F32), moved, robot.e_cam, call.kin.p_grip, call.kin.r_cam, CAM,
                           jnp.float32(SHIPPED.grasp_aim), jnp.float32(SHIPPED.aim_level))
    np.testing.assert_allclose(np.asarray(d.grasp_point), np.asarray(want), atol=1e-6)


@pytest.mark.parametrize("case", ["gone", "sideways", "timeout", "blocked"])
def test_grasp_approach_is_abandoned(robot, call, case):
    """ga_abort: GRASP_APPROACH is left for the phase the other inputs give when the target is out of view (no
    mask pixel), seen ga_leave sideways of the grasp point, the corridor is blocked, or after ga_timeout_s
    (here with the target beyond d_g, so the other inputs give APPROACH); the paper stays."""
    state = _in_ga(robot, call)
    target, t, esc = _target(True, [CAM.cx, CAM.cy], 0.6), 2.0, _esc()
    if case == "gone":
        target = _target(False, [CAM.cx, CAM.cy], 0.0, np.zeros_like(MASK))
    elif case == "sideways":            # 0.05 m sideways at the grasp point's depth (0.2 m from the camera)
        target = _target(True, [CAM.cx + 0.05 * CAM.fx / 0.2, CAM.cy], 0.6)
    elif case == "timeout":
        t = 1.0 + SHIPPED.ga_timeout_s + 0.1
    else:
        esc = _esc(blocked=True)
    d = call.run(state, target, SHIPPED, t=t, esc=esc)
    assert int(d.mode) == (Mode.SEARCH if case == "gone" else Mode.APPROACH)
    assert int(call.run(state, target, PAPER, t=t, esc=esc).mode) == Mode.GRASP_APPROACH
    # within the limits the approach goes on
    if case == "sideways":
        inside = _target(True, [CAM.cx + 0.02 * CAM.fx / 0.2, CAM.cy], 0.6)
        assert int(call.run(state, inside, SHIPPED, t=t).mode) == Mode.GRASP_APPROACH
    if case == "timeout":
        assert int(call.run(state, target, SHIPPED, t=1.0 + SHIPPED.ga_timeout_s - 0.1).mode) == Mode.GRASP_APPROACH


def test_a_timed_out_grasp_approach_at_the_grasp_point_is_not_stuck(robot, call):
    """After ga_timeout_s at the grasp point the jaws close (GRASPED), but not on a target gone from view; away
    from it, with the target still near, the approach restarts through APPROACH (new grasp point, new timeout)."""
    gp = np.asarray(call.kin.p_grip)
    state = replace(_in_ga(robot, call), grasp_point=jnp.asarray(gp, F32))
    near = _target(True, [CAM.cx, CAM.cy], 0.19)
    t = 1.0 + SHIPPED.ga_timeout_s + 0.1
    modes = []
    for k in range(4):
        d = call.run(state, near, SHIPPED, t=t + 0.1 * k)
        modes.append(int(d.mode))
        state = replace(state, mode=d.mode, grasp_point=d.grasp_point, grasp_r=d.grasp_r,
                        mode_t=jnp.where(d.mode != state.mode, jnp.float32(t + 0.1 * k), state.mode_t))
    assert modes[0] == Mode.GRASPED, modes
    # a target gone from view is no grasp, even at the grasp point: the approach is abandoned (SEARCH)
    gone = _target(False, [CAM.cx, CAM.cy], 0.0, np.zeros_like(MASK))
    fresh = replace(_in_ga(robot, call), grasp_point=jnp.asarray(gp, F32))
    assert int(call.run(fresh, gone, SHIPPED, t=1.5).mode) == Mode.SEARCH
    away = _in_ga(robot, call)                         # the grasp point 0.1 m ahead along the optical axis
    assert int(call.run(away, near, SHIPPED, t=t).mode) == Mode.APPROACH
    assert int(call.run(away, near, SHIPPED, t=1.5).mode) == Mode.GRASP_APPROACH    # before the timeout


def test_a_target_lost_in_the_grasp_approach_is_searched_for_after_going_back(robot, call):
    """lost_retrace: lost (no mask) in GRASP_APPROACH -> SEARCH toward the newest recorded waypoint (path_i =
    path_n - 1), with the orientation E had there; reaching it moves on to the one before and drops the
    retraced part (path_n); without the switch SEARCH goes straight to the home pose."""
    p_e = np.asarray(call.kin.p_grip)
    back = np.array([-1.0, 0.0, 0.3]) / np.linalg.norm([-1.0, 0.0, 0.3])
    path = np.zeros((PATH_SLOTS, 3), np.float32)
    path[:3] = [p_e + 0.12 * back, p_e + 0.08 * back, p_e + 0.04 * back]
    path_r = np.tile(np.asarray(so3_log(call.kin.r_grip)), (PATH_SLOTS, 1))
    state = replace(_in_ga(robot, call), path_p=jnp.asarray(path), path_r=jnp.asarray(path_r, F32),
                    path_n=jnp.asarray(3, jnp.int32))
    lost = _target(False, [CAM.cx, CAM.cy], 0.0, np.zeros_like(MASK))
    d = call.run(state, lost, SHIPPED, t=1.5)
    assert int(d.mode) == Mode.SEARCH and int(d.path_i) == 2 and int(d.path_n) == 3
    v = np.asarray(d.v_p[:3])
    assert v @ back > 0.95 * np.linalg.norm(v) > 0            # toward path[2], 4 cm back along the approach
    # at the waypoint: on to the one before, the reached one dropped
    at_wp = replace(call.kin, p_grip=jnp.asarray(path[2], F32))
    searching = replace(state, mode=jnp.asarray(Mode.SEARCH, jnp.int32), path_i=d.path_i)
    d2 = call.run(searching, lost, SHIPPED, t=1.6, kin=at_wp)
    assert int(d2.path_i) == 1 and int(d2.path_n) == 2
    # without the switch: no retrace, the home pose (the paper never leaves GRASP_APPROACH)
    d_paper = call.run(state, lost, replace(SHIPPED, lost_retrace=0.0), t=1.5)
    assert int(d_paper.mode) == Mode.SEARCH and int(d_paper.path_i) == -1
    home = forward_kinematics(jnp.asarray(robot.q_home).at[0].set(call.q[0]), robot)
    to_home = np.asarray(home.p_grip) - p_e
    if np.linalg.norm(to_home) > 1e-3:
        vp = np.asarray(d_paper.v_p[:3])
        assert vp @ to_home > 0.95 * np.linalg.norm(vp) * np.linalg.norm(to_home)


def test_the_jaws_close_within_grasp_rot_tol_of_the_grasp_orientation(robot, call):
    """grasp_rot_tol (lm_test = 1): at the grasp point with the wrist 0.2 rad off grasp_r the jaws close with
    the default tolerance (0.3 rad), not with 0.1 rad; the reference agrees on the phase."""
    r_off = so3_log(so3_exp(jnp.asarray([0.0, 0.0, 0.2], F32)) @ call.kin.r_grip)
    state = replace(_in_ga(robot, call), grasp_point=call.kin.p_grip, grasp_r=r_off)
    near = _target(True, [CAM.cx, CAM.cy], 0.19)
    assert int(call.run(state, near, SHIPPED, t=1.5).mode) == Mode.GRASPED
    assert int(call.run(state, near, replace(SHIPPED, grasp_rot_tol=0.1), t=1.5).mode) == Mode.GRASP_APPROACH


@pytest.mark.parametrize("pname", sorted(PARAM_SETS))
def test_a_missed_grasp_is_retried(robot, call, pname):
    """regrasp: after the jaws closed, before the lift is done, a target still seen (found) more than
    REGRASP_MARGIN beyond E was missed: the jaws open and the approach resumes; a target seen nearer (the
    held one) or after the lift keeps GRASPED; the paper's GRASPED is final."""
    params = PARAM_SETS[pname]
    state = replace(init_state(robot), mode=jnp.asarray(Mode.GRASPED, jnp.int32),
                    grasp_point=jnp.asarray(call.kin.p_grip, F32))
    e_z = float(robot.e_cam[2])
    far = _target(True, [CAM.cx, CAM.cy], e_z + decision.REGRASP_MARGIN + 0.15)
    d = call.run(state, far, params)
    if pname == "default":
        assert int(d.mode) == Mode.APPROACH and not bool(d.gripper)
    else:
        assert int(d.mode) == Mode.GRASPED and bool(d.gripper)
    held = _target(True, [CAM.cx, CAM.cy], e_z + decision.REGRASP_MARGIN - 0.02)
    assert int(call.run(state, held, params).mode) == Mode.GRASPED
    lifted = replace(state, lifted=jnp.asarray(True))
    assert int(call.run(lifted, far, params).mode) == Mode.GRASPED


# ----------------------------------------------------------------------------- escapes (lm_test = 1)

@pytest.mark.parametrize("gap_level", [0.0, 1.0])
def test_a_rotate_escape_turns_onto_the_gap_and_holds_it_past_the_obstacle(robot, call, gap_level):
    """A ROTATE (lm_test = 1): hold_r is the wrist turned by phi_gap about the optical axis (the jaw axis then
    lies along the gap) and, with gap_level, the optical axis levelled; V_p servoes the wrist there; the
    escape ends at the orientation, which is held in APPROACH until the camera is rot_pass past the blocking
    point (z_block along the optical axis), horizontally along the approach."""
    params = replace(SHIPPED, gap_level=gap_level)
    state = replace(init_state(robot), mode=jnp.asarray(Mode.APPROACH, jnp.int32))
    phi = 0.6
    far = _target(True, [CAM.cx, CAM.cy], 0.6)
    d = call.run(state, far, params, esc=_esc(True, EscapeAction.ROTATE, phi_gap=phi, blocked=True, z_block=0.3))
    assert int(d.mode) == Mode.ESCAPE and int(d.escape_action) == EscapeAction.ROTATE and bool(d.hold_on)
    r_cam, r_grip = np.asarray(call.kin.r_cam, float), np.asarray(call.kin.r_grip, float)
    r_new = np.asarray(so3_exp(d.hold_r), float) @ r_grip.T @ r_cam          # the camera at hold_r
    x_turned = r_cam @ np.array([math.cos(phi), math.sin(phi), 0.0])
    if gap_level:
        assert abs(r_new[2, 2]) < 1e-5                                      # the optical axis is horizontal
        flat = r_cam[:, 2] - r_cam[2, 2] * np.array([0, 0, 1.0])
        np.testing.assert_allclose(r_new[:, 2], flat / np.linalg.norm(flat), atol=1e-5)
    else:
        np.testing.assert_allclose(r_new[:, 2], r_cam[:, 2], atol=1e-5)
        np.testing.assert_allclose(r_new[:, 0], x_turned, atol=1e-5)
    np.testing.assert_allclose(np.asarray(d.pass_p), np.asarray(call.kin.p_cam) + r_cam[:, 2] * 0.3, atol=1e-5)
    rot = np.asarray(so3_log(so3_exp(d.hold_r) @ call.kin.r_grip.T))
    np.testing.assert_allclose(np.asarray(d.v_p)[3:], np.asarray(decision.clip_twist(
        jnp.concatenate([jnp.zeros(3), 0.5 * jnp.asarray(rot, F32) / 0.1]), params))[3:], atol=1e-5)
    # at the gap's orientation: the escape ends, APPROACH keeps the gap's orientation (not the target's)
    esc_state = replace(state, mode=d.mode, escape_action=d.escape_action, escape_until=d.escape_until,
                        escape_v_p=d.escape_v_p, hold_r=d.hold_r, hold_on=d.hold_on, pass_p=d.pass_p,
                        pass_u=d.pass_u, gap_n=d.gap_n)
    turned = replace(call.kin, r_grip=so3_exp(d.hold_r), r_cam=so3_exp(d.hold_r) @ call.kin.r_grip.T @ call.kin.r_cam)
    s_attf = np.array([0.02, 0.0, 0.0, 0.0, 0.0, 0.3])
    d2 = call.run(esc_state, far, params, t=1.1, kin=turned, s_attf=s_attf)
    assert int(d2.mode) == Mode.APPROACH and bool(d2.hold_on)
    np.testing.assert_allclose(np.asarray(d2.v_p)[3:], 0.0, atol=1e-5)    # held: not the attraction's 0.3 rad
    # the camera moved past the plane by more than rot_pass: released
    flat_u = np.asarray(d.pass_u) - np.asarray(d.pass_u)[2] * np.array([0, 0, 1.0])
    flat_u /= np.linalg.norm(flat_u)
    past = replace(turned, p_cam=jnp.asarray(np.asarray(d.pass_p) + flat_u * (params.rot_pass + 0.01), F32))
    d3 = call.run(esc_state, far, params, t=1.1, kin=past, s_attf=s_attf)
    assert not bool(d3.hold_on) and np.asarray(d3.v_p)[5] > 0.1


def test_an_up_escape_servoes_to_its_goal_and_waits_until_clear(robot, call):
    """UP (lm_test = 1): the goal is E + Table I's displacement; while the corridor is blocked E servoes there
    (at most v_escape) with the repulsion added; reaching it ends the escape; once the corridor is clear, E
    holds still (repulsion only) until it has been clear for clear_hold_s; the paper replays its vector."""
    params = replace(SHIPPED, v_escape=0.05)
    far = _target(True, [CAM.cx, CAM.cy], 0.6)
    s0 = replace(init_state(robot), mode=jnp.asarray(Mode.APPROACH, jnp.int32))
    disp = np.array([0.0, 0.0, 0.1])
    v_rep = np.array([0.0, -0.02, 0.0])
    d = call.run(s0, far, params, t=1.0, v_repf=v_rep,
                 esc=_esc(True, EscapeAction.UP, v_p=[0, 0, 0.25, 0, 0, 0], blocked=True, disp=disp))
    assert int(d.mode) == Mode.ESCAPE and int(d.escape_action) == EscapeAction.UP
    np.testing.assert_allclose(np.asarray(d.esc_goal), np.asarray(call.kin.p_grip) + disp, atol=1e-6)
    np.testing.assert_allclose(np.asarray(d.v_p)[:3], [0.0, -0.02, 0.05], atol=1e-5)
    held = replace(s0, mode=d.mode, escape_action=d.escape_action, escape_until=d.escape_until,
                   escape_v_p=d.escape_v_p, esc_goal=d.esc_goal, blocked_t=d.blocked_t)
    # still blocked, not there yet: on its way, but escape_hold_s at most (then a new escape is chosen)
    d = call.run(held, far, params, t=1.1, esc=_esc(True, EscapeAction.UP, blocked=True))
    assert int(d.mode) == Mode.ESCAPE and float(d.escape_until) == float(held.escape_until)
    late = 1.0 + params.escape_hold_s + 0.05
    d = call.run(held, far, params, t=late, esc=_esc(True, EscapeAction.LEFT, blocked=True, disp=[0.0, 0.05, 0.0]))
    assert int(d.escape_action) == EscapeAction.LEFT and float(d.escape_until) == pytest.approx(
        late + params.escape_hold_s)
    # at the goal: the escape ends (and a new one starts from there while the corridor is blocked)
    at_goal = replace(call.kin, p_grip=held.esc_goal)
    d = call.run(held, far, params, t=1.1, kin=at_goal, esc=_esc(False, blocked=True))
    assert int(d.mode) == Mode.APPROACH
    # clear since t = 1.0: wait (repulsion only) until clear_hold_s has passed, then APPROACH
    for t, mode in ((1.2, Mode.ESCAPE), (1.0 + params.clear_hold_s - 0.05, Mode.ESCAPE),
                    (1.0 + params.clear_hold_s + 0.05, Mode.APPROACH)):
        d = call.run(held, far, params, t=t, v_repf=v_rep)
        assert int(d.mode) == mode, t
        if mode == Mode.ESCAPE:
            np.testing.assert_allclose(np.asarray(d.v_p)[:3], v_rep, atol=1e-6)
    # the paper: the Table I vector replayed for escape_hold_s, whatever the corridor
    d = call.run(replace(held, escape_v_p=jnp.asarray([0, 0, 0.25, 0, 0, 0], F32),
                         escape_until=jnp.float32(1.0 + PAPER.escape_hold_s)), far, PAPER, t=1.2)
    assert int(d.mode) == Mode.ESCAPE
    np.testing.assert_allclose(np.asarray(d.v_p), [0, 0, 0.25, 0, 0, 0], atol=1e-6)


def test_the_lift_after_a_rotate_stays_in_the_gaps_plane(robot, call):
    """retreat: the lift goes lift_height up within the gap's plane (the part of up along gap_n removed, then
    scaled to a lift_height rise); straight up without a gap, or when the plane leaves less than half of up
    (a gap across the vertical); the paper lifts LIFT_HEIGHT straight up."""
    gp = np.asarray(call.kin.p_grip, float)
    gap_n = np.array([0.0, math.cos(0.4), math.sin(0.4)])          # a gap 0.4 rad off the vertical
    state = replace(init_state(robot), mode=jnp.asarray(Mode.GRASPED, jnp.int32), grasp_point=jnp.asarray(gp, F32),
                    gap_n=jnp.asarray(gap_n, F32), path_n=jnp.asarray(3, jnp.int32))
    lost = _target(False, [CAM.cx, CAM.cy], 0.0, np.zeros_like(MASK))
    up = np.array([0.0, 0.0, 1.0])
    along = up - (up @ gap_n) * gap_n
    for params, goal in ((SHIPPED, gp + SHIPPED.lift_height * along / along[2]),
                         (PAPER, gp + decision.LIFT_HEIGHT * up)):
        d = call.run(state, lost, params)
        want = ref.servo(np.concatenate([goal - gp, np.zeros(3)]), np.zeros(6), params)
        np.testing.assert_allclose(np.asarray(d.v_p), want, atol=1e-5)
    straight = ref.servo(np.r_[0, 0, SHIPPED.lift_height, 0, 0, 0], np.zeros(6), SHIPPED)
    for n in (np.zeros(3), np.array([0.0, math.sin(0.4), math.cos(0.4)])):
        d = call.run(replace(state, gap_n=jnp.asarray(n, F32)), lost, SHIPPED)
        np.testing.assert_allclose(np.asarray(d.v_p), straight, atol=1e-5)


# ----------------------------------------------------------------------------- against the reference

def _rotvec(rng, scale):
    return rng.normal(size=3) * scale


def _random_case(rng, robot, kin_fn, params, at_grasp=False, enter=None):
    """Random decide() inputs (every state field) covering every phase and transition; ``at_grasp``: a grasp
    approach at its grasp point and orientation, nothing to abandon it for; ``enter`` (a Mode): from that
    phase, a slow target found within d_g (of E and of the camera) with the corridor clear."""
    q = np.asarray(robot.q_home, float) + rng.normal(size=6) * 0.2
    kin = kin_fn(jnp.asarray(q, F32))
    p_e = np.asarray(kin.p_grip, float)
    mode = int(rng.integers(0, 5))
    t = float(rng.uniform(5, 10))
    near = rng.random() < 0.5
    d = float(rng.uniform(0.16, 0.24) if near else rng.uniform(0.35, 0.9))
    uv = [float(rng.uniform(30, 50)), float(rng.uniform(22, 38))]
    found = bool(rng.random() < 0.7) or enter is not None
    if enter is not None:
        d = float(rng.uniform(0.16, 0.19))
    mask = np.zeros((CAM.height, CAM.width), bool)
    mask[int(uv[1]) - 4:int(uv[1]) + 4, int(uv[0]) - 4:int(uv[0]) + 4] = found or rng.random() < 0.5
    if uv[0] < 34:                                     # the blob cut by the frame (track_whole)
        mask[int(uv[1]), :int(uv[0])] = mask.any()
    depth = np.where(mask, d, rng.uniform(0.0, 1.2, size=mask.shape)).astype(np.float32)
    gp = p_e + (rng.normal(size=3) * 0.01 if rng.random() < 0.5 else rng.normal(size=3) * 0.1)
    if rng.random() < 0.3:                             # E at the lift point
        p_e = gp + np.array([0, 0, float(params.lift_height if params.retreat > 0.5 else 0.15)]) \
            + rng.normal(size=3) * 0.005
        kin = replace(kin, p_grip=jnp.asarray(p_e, F32))
    n_path = int(rng.integers(0, PATH_SLOTS + 1))
    path_p = p_e + rng.normal(size=(PATH_SLOTS, 3)) * 0.05
    if n_path and rng.random() < 0.5:                 # E at the retreat's current waypoint
        i = int(rng.integers(0, n_path))
        path_p[i] = p_e - np.array([0, 0, float(params.lift_height)]) + rng.normal(size=3) * 0.005
    r_e = np.asarray(kin.r_grip, float)
    rot_near = lambda s: rotvec_from_mat(mat_from_rotvec(_rotvec(rng, s)) @ r_e)  # noqa: E731  (NumPy: fast)
    gap_n = rng.normal(size=3)
    gap_n = gap_n / np.linalg.norm(gap_n) if rng.random() < 0.5 else np.zeros(3)
    state = replace(
        init_state(robot), mode=jnp.asarray(mode, jnp.int32),
        escape_until=jnp.asarray(t + rng.uniform(-0.5, 0.5), F32),
        escape_action=jnp.asarray(int(rng.integers(1, 5)), jnp.int32),
        escape_v_p=jnp.asarray(rng.normal(size=6) * 0.2, F32), grasp_point=jnp.asarray(gp, F32),
        lifted=jnp.asarray(bool(rng.random() < 0.3)), v_prev=jnp.asarray(rng.normal(size=6) * 0.1, F32),
        mode_t=jnp.asarray(t - rng.uniform(0, 6), F32), v_base_prev=jnp.asarray(rng.normal(size=2) * 0.05, F32),
        path_p=jnp.asarray(path_p, F32), path_r=jnp.asarray([rot_near(0.3) for _ in range(PATH_SLOTS)], F32),
        path_n=jnp.asarray(n_path, jnp.int32), path_i=jnp.asarray(int(rng.integers(-1, max(n_path, 1))), jnp.int32),
        hold_r=jnp.asarray(rot_near(0.06 if rng.random() < 0.5 else 0.5), F32),
        hold_on=jnp.asarray(bool(rng.random() < 0.4)), pass_p=jnp.asarray(np.asarray(kin.p_cam) + rng.normal(size=3)
                                                                          * 0.05, F32),
        pass_u=jnp.asarray(rng.normal(size=3), F32), grasp_r=jnp.asarray(rot_near(0.05 if rng.random() < 0.5
                                                                                   else 0.4), F32),
        gap_n=jnp.asarray(gap_n, F32), blocked_t=jnp.asarray(t - rng.uniform(0, 3), F32),
        esc_goal=jnp.asarray(p_e + (rng.normal(size=3) * (0.005 if rng.random() < 0.4 else 0.1)), F32))
    blocked = bool(rng.random() < 0.4) and enter is None
    if enter is not None:
        state = replace(state, mode=jnp.asarray(int(enter), jnp.int32))
    if at_grasp:
        state = replace(state, mode=jnp.asarray(Mode.GRASP_APPROACH, jnp.int32), grasp_point=kin.p_grip,
                        grasp_r=jnp.asarray(rotvec_from_mat(r_e), F32), hold_on=jnp.asarray(False),
                        mode_t=jnp.asarray(t - 0.5, F32))
        blocked = False
    esc = _esc(bool(rng.random() < 0.4), int(rng.integers(1, 5)), rng.normal(size=6) * 0.3,
               phi_gap=float(rng.uniform(-1.4, 1.4)), blocked=blocked,
               z_block=float(rng.uniform(0.15, 0.8)), disp=rng.normal(size=3) * 0.05)
    v_attf = np.concatenate([rng.normal(size=3) * 0.1, rng.normal(size=3) * 0.3])
    s_attf = np.concatenate([rng.normal(size=3) * 0.3 + [0.4, 0, 0], rng.normal(size=3) * 0.2])
    v_repf = rng.normal(size=3) * 0.1
    p_ext = np.concatenate([p_e + rng.normal(size=3) * 0.3, rng.normal(size=3)])
    has_p_ext = bool(rng.random() < 0.5)
    elongated = rng.random() < 0.5                    # a major axis to put the jaws across (phi_T)
    target = _target(found, uv, d, mask, wh=(24.0, 10.0) if elongated else (10.0, 10.0),
                     phi=float(rng.uniform(0.8, 2.3)))
    d_min = float(rng.choice([100.0, rng.uniform(0.0, 0.3)]))
    t_v = np.concatenate([rng.normal(size=3) * (0.01 if enter is not None else rng.choice([0.01, 0.1])),
                          rng.normal(size=3) * 0.1])
    v_link = rng.normal(size=3) * 0.05
    args = [state, _inputs(target, depth, v_attf, s_attf, v_repf, esc, kin, q, t, p_ext, has_p_ext, d_min, t_v,
                           v_link), params]
    home_q = np.asarray(robot.q_home, float).copy()
    home_q[0] = q[0]
    home = np_fk(home_q, robot)
    np_kin = jax.tree.map(lambda x: np.asarray(x, np.float64), kin)
    np_args = [jax.tree.map(np.asarray, state), jax.tree.map(np.asarray, target), depth, v_attf, s_attf, v_repf,
               jax.tree.map(np.asarray, esc), np_kin, q, t, p_ext, has_p_ext, (home.p_grip, home.r_grip)]
    return args, np_args, dict(d_min=d_min, t_v=t_v, v_link=v_link)


ROTATIONS = ("hold_r", "grasp_r")


@pytest.mark.parametrize("pname", sorted(PARAM_SETS))
def test_decide_equals_reference_on_random_cases(robot, decide_jit, pname):
    """Every Decision field (rotation vectors compared as rotations) on random states, targets, escapes and
    poses; every transition of the phase machine occurs."""
    params = PARAM_SETS[pname]
    rng = np.random.default_rng(5)
    kin_fn = jax.jit(lambda q: forward_kinematics(q, robot))
    seen = set()
    for i in range(200):
        enter = (Mode.SEARCH, Mode.APPROACH)[(i // 40) % 2] if i % 40 == 20 else None
        args, np_args, kw = _random_case(rng, robot, kin_fn, params, at_grasp=i % 40 == 0, enter=enter)
        got = decide_jit(*args)
        want = ref.decide(*np_args, robot, params, CAM, **kw)
        prev = int(args[0].mode)
        seen.add((prev, int(got.mode)))
        assert int(got.mode) == want["mode"], i
        for k in ("v_p", "v_arm", "v_base", "escape_v_p", "grasp_point", "path_p", "path_r", "pass_p", "pass_u",
                  "gap_n", "esc_goal"):
            np.testing.assert_allclose(np.asarray(getattr(got, k)), want[k], atol=5e-5, err_msg=f"{k} case {i}")
        for k in ("v_fwd", "escape_until", "blocked_t"):
            np.testing.assert_allclose(float(getattr(got, k)), want[k], atol=5e-5, err_msg=f"{k} case {i}")
        for k in ("gripper", "escape_action", "lifted", "path_n", "path_i", "hold_on"):
            assert getattr(got, k).item() == want[k], (k, i)
        for k in ROTATIONS:
            r_got = mat_from_rotvec(np.asarray(getattr(got, k), float))
            assert np.linalg.norm(rotvec_from_mat(r_got @ mat_from_rotvec(want[k]).T)) < 1e-4, (k, i)
    for pair in [(0, 0), (0, 1), (0, 2), (0, 3), (1, 0), (1, 1), (1, 2), (1, 3), (2, 2), (2, 1), (2, 3),
                 (3, 3), (3, 4), (4, 4)]:
        assert pair in seen, pair
    if pname == "default":
        assert (3, 1) in seen and (4, 1) in seen            # abandoned grasp approaches, missed grasps


@pytest.mark.parametrize("pname", sorted(PARAM_SETS))
def test_search_without_p_ext_goes_home(robot, call, pname):
    """SEARCH without an external command: eq (9) toward the home pose (q_home with the current base yaw),
    position and orientation, as the reference (from a pose away from home, no path recorded yet); with
    retreat = 1 the recorded path's start is the goal only after a grasp."""
    params = PARAM_SETS[pname]
    q = np.asarray(robot.q_home, float) + np.array([0.2, 0.3, 0.2, -0.3, 0.2, 0.3])
    away = Call(robot, call.decide, q)
    lost = _target(False, [CAM.cx, CAM.cy], 0.0, np.zeros_like(MASK))
    d = away.run(init_state(robot), lost, params)
    home_q = np.asarray(robot.q_home, float).copy()
    home_q[0] = q[0]
    home = np_fk(home_q, robot)
    disp = np.concatenate([home.p_grip - np.asarray(away.kin.p_grip), np.asarray(so3_log(jnp.asarray(
        home.r_grip @ np.asarray(away.kin.r_grip).T, F32)))])
    assert int(d.mode) == Mode.SEARCH
    np.testing.assert_allclose(np.asarray(d.v_p), ref.servo(disp, np.zeros(6), params), atol=1e-4)


def test_phase_rules(robot, call):
    """Hand-made cases (the paper): appear -> APPROACH, near -> GRASP_APPROACH, lost -> SEARCH toward P_ext,
    escape hold."""
    e_r = gripper_pose(call.q, robot)
    s0 = init_state(robot)
    far = _target(True, [40.0, 30.0], 0.6)
    near = _target(True, [40.0, 30.0], 0.25)     # |D(T, E)| = 0.15 < d_g
    lost = _target(False, [40.0, 30.0], 0.0)
    assert int(call.run(s0, lost, PAPER).mode) == Mode.SEARCH
    d = call.run(s0, far, PAPER, v_attf=[0.1, 0, 0, 0, 0, 0], s_attf=[0.025, 0, 0, 0, 0, 0])
    assert int(d.mode) == Mode.APPROACH and np.allclose(np.asarray(d.v_p)[:3], [0.1, 0, 0], atol=1e-6)
    d = call.run(replace(s0, mode=jnp.asarray(Mode.APPROACH, jnp.int32)), near, PAPER)
    assert int(d.mode) == Mode.GRASP_APPROACH and not bool(d.gripper)
    p_ext = e_r + jnp.asarray([0.0, 0.0, 0.02, 0.0, 0.0, 0.0], F32)
    d = call.run(replace(s0, mode=jnp.asarray(Mode.APPROACH, jnp.int32)), lost, PAPER, p_ext=p_ext, has=True)
    assert int(d.mode) == Mode.SEARCH
    np.testing.assert_allclose(np.asarray(d.v_p), [0, 0, 0.08, 0, 0, 0], atol=2e-5)
    esc_v = np.array([0.0, 0.0, 0.1, 0.0, 0.0, 0.0])
    d = call.run(replace(s0, mode=jnp.asarray(Mode.APPROACH, jnp.int32)), far, PAPER,
                 esc=_esc(True, EscapeAction.UP, esc_v), t=2.0)
    assert int(d.mode) == Mode.ESCAPE and int(d.escape_action) == EscapeAction.UP
    np.testing.assert_allclose(float(d.escape_until), 2.0 + float(PAPER.escape_hold_s), atol=1e-6)
    held = replace(s0, mode=d.mode, escape_action=d.escape_action, escape_until=d.escape_until,
                   escape_v_p=d.escape_v_p)
    d2 = call.run(held, far, PAPER, t=2.25)
    assert int(d2.mode) == Mode.ESCAPE and int(d2.escape_action) == EscapeAction.UP
    np.testing.assert_allclose(np.asarray(d2.v_p), esc_v, atol=1e-6)
    d3 = call.run(held, far, PAPER, t=2.0 + float(PAPER.escape_hold_s) + 0.01)
    assert int(d3.mode) == Mode.APPROACH and int(d3.escape_action) == EscapeAction.NONE
    d4 = call.run(held, far, PAPER, esc=_esc(True, EscapeAction.LEFT, -esc_v), t=2.6)
    assert int(d4.mode) == Mode.ESCAPE and int(d4.escape_action) == EscapeAction.LEFT
    g = replace(s0, mode=jnp.asarray(Mode.GRASPED, jnp.int32), grasp_point=e_r[:3])
    for tg in (far, near, lost):
        d = call.run(g, tg, PAPER, esc=_esc(True, EscapeAction.UP, esc_v))
        assert int(d.mode) == Mode.GRASPED and bool(d.gripper)
