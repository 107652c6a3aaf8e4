"""Motion decision, Sec. III-C (eqs 7-10, base motion, phases); oracles: hand values and ariojax.reference.decision."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ariojax.kinematics import forward_kinematics, gripper_pose, so3_exp
from ariojax.params import PlannerParams, camera_params, replace
from ariojax.planner import decision
from ariojax.planner.control import joint_rates
from ariojax.planner.escape import EscapeResult
from ariojax.planner.types import AttractiveState, EscapeAction, Mode, PivotState, PlannerState, TargetObs
from ariojax.reference import decision as ref
from ariojax.reference.step import gripper_pose as np_gripper_pose
from ariojax.reference.step import jacobian as np_jac, forward_kinematics as np_fk
from ariojax.robot import load_robot_params

PARAMS = PlannerParams()
CAM = camera_params(80, 60)
F32 = jnp.float32


@pytest.fixture(scope="module")
def robot():
    return load_robot_params()


@pytest.fixture(scope="module")
def decide_jit(robot):
    return jax.jit(lambda *a: decision.decide(*a[:-1], robot, a[-1], CAM))


def init_state(robot):
    """A fresh state (as plan_step's init_state; built here so this module does not import step.py)."""
    z = lambda *s: jnp.zeros(s, F32)  # noqa: E731
    return PlannerState(att=AttractiveState(s_att=z(6), e_r=z(6), t=z(), valid=jnp.asarray(False)),
                        pivot=PivotState(v_rep_r=z(3), t=z(), valid=jnp.asarray(False)),
                        mode=jnp.asarray(0, jnp.int32), escape_action=jnp.asarray(0, jnp.int32), escape_until=z(),
                        grasp_point=z(3), step=jnp.asarray(0, jnp.int32), escape_v_p=z(6), lifted=jnp.asarray(False))


def _esc(local_minimum=False, action=EscapeAction.NONE, v_p=np.zeros(6)):
    z = jnp.asarray(0.0, F32)
    return EscapeResult(local_minimum=jnp.asarray(local_minimum), action=jnp.asarray(int(action), jnp.int32),
                        v_p=jnp.asarray(v_p, F32), phi_gap=z, w_gap=z, d_top=z, d_left=z, d_right=z,
                        gap_found=jnp.asarray(False))


def _target(found, uv, d, mask=None):
    mask = np.zeros((CAM.height, CAM.width), bool) if mask is None else mask
    return TargetObs(found=jnp.asarray(found), uv=jnp.asarray(uv, F32), d=jnp.asarray(d, F32),
                     wh=jnp.asarray([10.0, 10.0], F32), phi=jnp.asarray(0.0, F32), theta=jnp.asarray(0.0, F32),
                     mask=jnp.asarray(mask))


def test_p_ext_velocity_hand_values():
    e_r = jnp.asarray([0.5, 0.0, 0.8, 0.0, 0.0, 0.0], F32)
    v = decision.p_ext_velocity(e_r + jnp.asarray([0.01, -0.02, 0.0, 0.0, 0.0, 0.1], F32), e_r, PARAMS)
    np.testing.assert_allclose(np.asarray(v), [0.04, -0.08, 0.0, 0.0, 0.0, 0.4], atol=1e-6)
    # far away: translation clipped to v_max, rotation to omega_max, directions kept
    v = np.asarray(decision.p_ext_velocity(e_r + jnp.asarray([3.0, 4.0, 0.0, 0.0, 2.0, 0.0], F32), e_r, PARAMS))
    np.testing.assert_allclose(v[:3], [0.6 * 0.25, 0.8 * 0.25, 0.0], atol=1e-6)
    np.testing.assert_allclose(v[3:], [0.0, float(PARAMS.omega_max), 0.0], atol=1e-6)


def test_p_ext_velocity_rotation_is_the_relative_rotation():
    """The angular part is log(R_ext R_E^T)/dt: integrating it for dt from R_E lands on R_ext."""
    rng = np.random.default_rng(0)
    p = replace(PARAMS, omega_max=100.0, v_max=100.0)
    for _ in range(20):
        e_r, p_ext = rng.normal(size=6), rng.normal(size=6)
        e_r[3:] *= 0.8
        p_ext[3:] *= 0.8
        v = np.asarray(decision.p_ext_velocity(jnp.asarray(p_ext, F32), jnp.asarray(e_r, F32), p), float)
        r_end = np.asarray(so3_exp(jnp.asarray(v[3:] * float(p.dt_plan), F32))) @ np.asarray(so3_exp(jnp.asarray(e_r[3:], F32)))
        np.testing.assert_allclose(r_end, np.asarray(so3_exp(jnp.asarray(p_ext[3:], F32))), atol=2e-5)
        np.testing.assert_allclose(v, ref.p_ext_velocity(p_ext, e_r, p), rtol=1e-4, atol=1e-4)


def test_potential_vector_eq10():
    v_atf = jnp.asarray([0.2, 0.0, 0.0, 0.1, 0.0, 0.0], F32)
    v = np.asarray(decision.potential_vector(v_atf, jnp.asarray([0.0, 0.2, 0.0], F32), PARAMS))
    np.testing.assert_allclose(v, [0.25 / np.sqrt(2), 0.25 / np.sqrt(2), 0.0, 0.1, 0.0, 0.0], atol=1e-6)
    v = np.asarray(decision.potential_vector(v_atf, jnp.asarray([-0.1, 0.05, 0.0], F32), PARAMS))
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
    v_fwd, v_base = decision.base_motion(jnp.asarray(target, F32), q, robot, PARAMS)
    np.testing.assert_allclose(np.asarray(v_base), expect, atol=1e-6)
    np.testing.assert_allclose(float(v_fwd), np.linalg.norm(expect), atol=1e-6)
    f, b = ref.base_motion(np.array(target), yaw, robot, PARAMS)
    np.testing.assert_allclose(np.asarray(v_base), b, atol=1e-6)


def test_base_and_arm_do_not_add_up_twice(robot):
    """Arm rates for V_p - v_base plus the base translation give back V_p at the gripper."""
    q = np.array([0.2, 0.1, -1.0, 1.7, -0.3, 0.2])
    v_p = jnp.asarray([0.2, 0.05, -0.03, 0.0, 0.0, 0.0], F32)
    _, v_base = decision.base_motion(jnp.asarray([1.2, 0.3, 0.7], F32), jnp.asarray(q, F32), robot, PARAMS)
    assert float(jnp.linalg.norm(v_base)) > 0.1
    v_arm = decision.arm_share(v_p, v_base)
    j = np_jac(np_fk(q, robot))
    qdot, _ = joint_rates(jnp.asarray(j, F32), v_arm, jnp.asarray(q, F32), robot, replace(PARAMS, dls_lambda=0.0))
    total = j @ np.asarray(qdot, float) + np.concatenate([np.asarray(v_base), np.zeros(4)])
    np.testing.assert_allclose(total, np.asarray(v_p), atol=1e-4)


def test_home_pose_keeps_base_yaw(robot):
    q = jnp.asarray([0.7, 0.3, -0.5, 1.0, 0.2, 0.1], F32)
    home = decision.home_kinematics(q, robot)
    q_home = np.asarray(robot.q_home, float).copy()
    q_home[0] = 0.7
    np.testing.assert_allclose(np.asarray(home.p_grip), np_gripper_pose(q_home, robot)[:3], atol=1e-5)
    np.testing.assert_allclose(np.asarray(home.r_grip), np_fk(q_home, robot).r_grip, atol=1e-5)


def test_grasp_point_is_the_mask_point_closest_to_e(robot):
    """A tilted plane seen through a mask: the closest mask pixel to E, moved into B0."""
    h, w = CAM.height, CAM.width
    vv, uu = np.mgrid[0:h, 0:w]
    depth = (0.30 + 0.002 * (uu - 40) + 0.001 * (vv - 30)).astype(np.float32)
    mask = (np.abs(uu - 50) < 8) & (np.abs(vv - 25) < 6)
    x = (uu - CAM.cx) * depth / CAM.fx
    y = (vv - CAM.cy) * depth / CAM.fy
    e = np.asarray(robot.e_cam, float)
    d2 = np.where(mask, (x - e[0]) ** 2 + (y - e[1]) ** 2 + (depth - e[2]) ** 2, np.inf)
    k = np.unravel_index(np.argmin(d2), d2.shape)
    q = jnp.asarray(robot.q_home)
    kin = forward_kinematics(q, robot)
    gp = decision.grasp_point(jnp.asarray(depth), _target(True, [50.0, 25.0], 0.3, mask), robot.e_cam,
                              kin.p_grip, kin.r_cam, CAM)
    p = np.array([x[k], y[k], depth[k]])
    want = np.asarray(kin.p_grip) + np.asarray(kin.r_cam) @ (p - e)
    np.testing.assert_allclose(np.asarray(gp), want, atol=1e-5)
    np.testing.assert_allclose(np.asarray(gp), ref.grasp_point(depth, _target(True, [50.0, 25.0], 0.3, mask), e,
                                                              np.asarray(kin.p_grip), np.asarray(kin.r_cam), CAM),
                               atol=1e-5)


@pytest.fixture(scope="module")
def kin_fns(robot):
    return (jax.jit(lambda q: forward_kinematics(q, robot)),)


def _random_case(rng, robot, kin_fns):
    """Random decide() inputs covering every phase and transition."""
    q = np.asarray(robot.q_home, float) + rng.normal(size=6) * 0.2
    e_r = np_gripper_pose(q, robot)
    r_wrist = np_fk(q, robot).r_cam
    mode = int(rng.integers(0, 5))
    t = float(rng.uniform(0, 10))
    near = rng.random() < 0.4
    d = float(rng.uniform(0.16, 0.28) if near else rng.uniform(0.35, 0.9))
    uv = [float(rng.uniform(30, 50)), float(rng.uniform(22, 38))]
    found = bool(rng.random() < 0.7)
    mask = np.zeros((CAM.height, CAM.width), bool)
    mask[int(uv[1]) - 4:int(uv[1]) + 4, int(uv[0]) - 4:int(uv[0]) + 4] = found
    depth = np.where(mask, d, rng.uniform(0.0, 1.2, size=mask.shape)).astype(np.float32)
    gp = e_r[:3] + (rng.normal(size=3) * 0.01 if rng.random() < 0.5 else rng.normal(size=3) * 0.1)
    lift = gp + np.array([0, 0, 0.15])
    if rng.random() < 0.3:
        e_r = e_r.copy()
        e_r[:3] = lift + rng.normal(size=3) * 0.005
    state = replace(init_state(robot), mode=jnp.asarray(mode, jnp.int32),
                    escape_until=jnp.asarray(t + rng.uniform(-0.5, 0.5), F32),
                    escape_action=jnp.asarray(int(rng.integers(1, 5)), jnp.int32),
                    escape_v_p=jnp.asarray(rng.normal(size=6) * 0.2, F32), grasp_point=jnp.asarray(gp, F32),
                    lifted=jnp.asarray(bool(rng.random() < 0.3)))
    esc = _esc(bool(rng.random() < 0.4), int(rng.integers(1, 5)), rng.normal(size=6) * 0.3)
    v_attf = np.concatenate([rng.normal(size=3) * 0.1, rng.normal(size=3) * 0.3])
    s_attf = np.concatenate([rng.normal(size=3) * 0.3 + [0.4, 0, 0], rng.normal(size=3) * 0.2])
    v_repf = rng.normal(size=3) * 0.1
    p_ext = np.concatenate([e_r[:3] + rng.normal(size=3) * 0.3, rng.normal(size=3)])
    has_p_ext = bool(rng.random() < 0.5)
    target = _target(found, uv, d, mask)
    d_min = float(rng.choice([100.0, rng.uniform(0.0, 0.3)]))   # no obstacle, or one at a random distance
    kin = replace(kin_fns[0](jnp.asarray(q, F32)), p_grip=jnp.asarray(e_r[:3], F32))
    args = [state, target, jnp.asarray(depth), jnp.asarray(v_attf, F32), jnp.asarray(s_attf, F32),
            jnp.asarray(v_repf, F32), esc, kin, jnp.asarray(q, F32),
            jnp.asarray(t, F32), jnp.asarray(p_ext, F32), jnp.asarray(has_p_ext), jnp.asarray(d_min, F32)]
    home_q = np.asarray(robot.q_home, float).copy()
    home_q[0] = q[0]
    np_args = [state, target, depth, v_attf, s_attf, v_repf, esc, e_r, r_wrist, q, t, p_ext, has_p_ext,
               np_gripper_pose(home_q, robot)]
    return args, np_args, d_min


@pytest.fixture(scope="module")
def decide_ga_jit(robot):
    """decide with its d_min argument: (..., params, d_min)."""
    return jax.jit(lambda *a: decision.decide(*a[:-2], robot, a[-2], CAM, d_min=a[-1]))


def test_decide_equals_reference_on_random_cases(robot, decide_ga_jit, kin_fns):
    rng = np.random.default_rng(5)
    seen = set()
    for i in range(150):
        args, np_args, d_min = _random_case(rng, robot, kin_fns)
        got = decide_ga_jit(*args[:-1], PARAMS, args[-1])
        want = ref.decide(*np_args, robot, PARAMS, CAM, d_min=d_min)
        seen.add((int(args[0].mode), int(got.mode)))
        assert int(got.mode) == want["mode"], i
        for k in ("v_p", "v_arm", "v_base", "escape_v_p", "grasp_point"):
            np.testing.assert_allclose(np.asarray(getattr(got, k)), want[k], atol=3e-5, err_msg=f"{k} case {i}")
        for k in ("v_fwd", "escape_until"):
            np.testing.assert_allclose(float(getattr(got, k)), want[k], atol=3e-5, err_msg=f"{k} case {i}")
        for k in ("gripper", "escape_action", "lifted"):
            assert getattr(got, k).item() == want[k], (k, i)
    # every forward transition of the phase machine occurred
    for pair in [(0, 0), (0, 1), (0, 2), (0, 3), (1, 0), (1, 1), (1, 2), (1, 3), (2, 2), (2, 1), (2, 3),
                 (3, 3), (3, 4), (4, 4)]:
        assert pair in seen, pair


def test_phase_rules(robot, decide_jit):
    """Hand-made cases: appear -> APPROACH, near -> GRASP_APPROACH, lost -> SEARCH toward P_ext, escape hold."""
    q = jnp.asarray(robot.q_home)
    e_r = gripper_pose(q, robot)
    kin = forward_kinematics(q, robot)
    z6, z3 = jnp.zeros(6, F32), jnp.zeros(3, F32)
    depth = jnp.zeros((CAM.height, CAM.width), F32)
    s0 = init_state(robot)

    def run(state, target, esc=_esc(), t=1.0, p_ext=z6, has=False, v_attf=z6):
        return decide_jit(state, target, depth, v_attf, z6, z3, esc, kin, q, jnp.asarray(t, F32),
                          p_ext, jnp.asarray(has), PARAMS)

    far = _target(True, [40.0, 30.0], 0.6)
    near = _target(True, [40.0, 30.0], 0.25)     # |D(T, E)| = 0.15 < d_g
    lost = _target(False, [40.0, 30.0], 0.0)
    assert int(run(s0, lost).mode) == Mode.SEARCH
    d = run(s0, far, v_attf=jnp.asarray([0.1, 0, 0, 0, 0, 0], F32))
    assert int(d.mode) == Mode.APPROACH and np.allclose(np.asarray(d.v_p)[:3], [0.1, 0, 0], atol=1e-6)
    d = run(replace(s0, mode=jnp.asarray(Mode.APPROACH, jnp.int32)), near)
    assert int(d.mode) == Mode.GRASP_APPROACH and not bool(d.gripper)
    # lost target: SEARCH toward the caller's P_ext (eq 9)
    p_ext = e_r + jnp.asarray([0.0, 0.0, 0.02, 0.0, 0.0, 0.0], F32)
    d = run(replace(s0, mode=jnp.asarray(Mode.APPROACH, jnp.int32)), lost, p_ext=p_ext, has=True)
    assert int(d.mode) == Mode.SEARCH
    np.testing.assert_allclose(np.asarray(d.v_p), [0, 0, 0.08, 0, 0, 0], atol=2e-5)
    # escape: chosen, held while t < escape_until (even if the local minimum is gone), then re-evaluated
    esc_v = np.array([0.0, 0.0, 0.1, 0.0, 0.0, 0.0])
    d = run(replace(s0, mode=jnp.asarray(Mode.APPROACH, jnp.int32)), far, _esc(True, EscapeAction.UP, esc_v), t=2.0)
    assert int(d.mode) == Mode.ESCAPE and int(d.escape_action) == EscapeAction.UP
    np.testing.assert_allclose(float(d.escape_until), 2.0 + float(PARAMS.escape_hold_s), atol=1e-6)
    held = replace(s0, mode=d.mode, escape_action=d.escape_action, escape_until=d.escape_until, escape_v_p=d.escape_v_p)
    d2 = run(held, far, _esc(False), t=2.25)
    assert int(d2.mode) == Mode.ESCAPE and int(d2.escape_action) == EscapeAction.UP
    np.testing.assert_allclose(np.asarray(d2.v_p), esc_v, atol=1e-6)
    d3 = run(held, far, _esc(False), t=2.0 + float(PARAMS.escape_hold_s) + 0.01)
    assert int(d3.mode) == Mode.APPROACH and int(d3.escape_action) == EscapeAction.NONE
    d4 = run(held, far, _esc(True, EscapeAction.LEFT, -esc_v), t=2.6)
    assert int(d4.mode) == Mode.ESCAPE and int(d4.escape_action) == EscapeAction.LEFT
    # GRASPED is absorbing and keeps the gripper closed even with the target in view
    g = replace(s0, mode=jnp.asarray(Mode.GRASPED, jnp.int32), grasp_point=e_r[:3])
    for tg in (far, near, lost):
        d = run(g, tg, _esc(True, EscapeAction.UP, esc_v))
        assert int(d.mode) == Mode.GRASPED and bool(d.gripper)


def test_grasp_approach_waits_for_a_clear_way(robot, decide_ga_jit):
    """Target within d_g but an obstacle point of C nearer to E than the target -> APPROACH (no blind
    approach), in the JAX planner and the reference; the same target with the way clear (no obstacle,
    or one farther than the target) -> GRASP_APPROACH; ga_clear = 0 gives the bare d_g test."""
    q = np.asarray(robot.q_home, float)
    e_r = np_gripper_pose(q, robot)
    r_wrist = np_fk(q, robot).r_cam
    kin = forward_kinematics(jnp.asarray(q, F32), robot)
    z6, z3 = np.zeros(6), np.zeros(3)
    mask = np.zeros((CAM.height, CAM.width), bool)
    mask[26:34, 36:44] = True
    # an obstacle (a plate) between E and the target, nearer to E than the target
    depth = np.where(mask, 0.25, 0.0).astype(np.float32)
    depth[10:20, 36:44] = 0.17
    target = _target(True, [40.0, 30.0], 0.25, mask)           # |D(T, E)| = 0.15 < d_g
    state = replace(init_state(robot), mode=jnp.asarray(Mode.APPROACH, jnp.int32))
    dist_t = 0.15

    def both(d_min, params=PARAMS):
        got = decide_ga_jit(state, target, jnp.asarray(depth), jnp.asarray(z6, F32), jnp.asarray(z6, F32),
                            jnp.asarray(z3, F32), _esc(), kin, jnp.asarray(q, F32), jnp.asarray(1.0, F32),
                            jnp.asarray(z6, F32), jnp.asarray(False), params, jnp.asarray(d_min, F32))
        want = ref.decide(state, target, depth, z6, z6, z3, _esc(), e_r, r_wrist, q, 1.0, z6, False, e_r,
                          robot, params, CAM, d_min=d_min)
        assert int(got.mode) == want["mode"], d_min
        return int(got.mode)

    assert both(0.08) == Mode.APPROACH                     # obstacle 8 cm from E, target 15 cm
    assert both(dist_t * 0.95) == Mode.APPROACH
    assert both(dist_t * 1.05) == Mode.GRASP_APPROACH      # the obstacle is beyond the target
    assert both(100.0) == Mode.GRASP_APPROACH              # no obstacle point in C
    assert both(0.08, replace(PARAMS, ga_clear=0.0)) == Mode.GRASP_APPROACH
    # with a local minimum reported, the escape runs instead of the blind approach
    got = decide_ga_jit(state, target, jnp.asarray(depth), jnp.asarray(z6, F32), jnp.asarray(z6, F32),
                        jnp.asarray(z3, F32), _esc(True, EscapeAction.UP, np.array([0, 0, 0.1, 0, 0, 0.0])), kin,
                        jnp.asarray(q, F32), jnp.asarray(1.0, F32), jnp.asarray(z6, F32), jnp.asarray(False),
                        PARAMS, jnp.asarray(0.08, F32))
    assert int(got.mode) == Mode.ESCAPE
    # once in GRASP_APPROACH the guard no longer applies (transitions only go forward)
    ga = replace(state, mode=jnp.asarray(Mode.GRASP_APPROACH, jnp.int32),
                 grasp_point=jnp.asarray(e_r[:3] + [0.1, 0, 0], F32))
    got = decide_ga_jit(ga, target, jnp.asarray(depth), jnp.asarray(z6, F32), jnp.asarray(z6, F32),
                        jnp.asarray(z3, F32), _esc(), kin, jnp.asarray(q, F32), jnp.asarray(1.0, F32),
                        jnp.asarray(z6, F32), jnp.asarray(False), PARAMS, jnp.asarray(0.08, F32))
    assert int(got.mode) == Mode.GRASP_APPROACH
