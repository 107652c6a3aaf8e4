"""Control, Sec. IV (eq 11): DLS, velocity scaling, joint-range clip, wheels; oracle: ariojax.reference.control."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ariojax.kinematics import jacobian
from ariojax.params import PlannerParams, paper_params, replace
from ariojax.planner import control
from ariojax.reference import control as ref
from ariojax.reference.step import forward_kinematics as np_fk
from ariojax.reference.step import jacobian as np_jac
from ariojax.robot import load_robot_params

from scenes import PARAM_SETS  # tests/planner is on sys.path

PARAMS = PlannerParams()
PAPER = paper_params()


@pytest.fixture(scope="module")
def robot():
    return load_robot_params()


@pytest.fixture(scope="module")
def fns(robot):
    jac = jax.jit(lambda q: jacobian(q, robot))
    rates = jax.jit(lambda j, v, q, p: control.joint_rates(j, v, q, robot, p))
    dls = jax.jit(control.dls_solve)
    scale = jax.jit(control.scale_to_limits)
    clip = jax.jit(lambda qd, q, dt: control.clip_to_range(qd, q, robot, dt))
    return dict(jac=jac, rates=rates, dls=dls, scale=scale, clip=clip)


def _random_q(rng, robot, n, margin=0.3):
    lo = np.asarray(robot.q_min, float) + margin
    hi = np.asarray(robot.q_max, float) - margin
    lo[0], hi[0] = -np.pi, np.pi
    return rng.uniform(lo, hi, size=(n, 6))


def test_jacobian_oracle_agrees(robot, fns):
    """The NumPy chain used by the references equals the JAX Jacobian (both tested against MuJoCo elsewhere)."""
    rng = np.random.default_rng(0)
    for q in _random_q(rng, robot, 10):
        np.testing.assert_allclose(np.asarray(fns["jac"](jnp.asarray(q, jnp.float32))),
                                   np_jac(np_fk(q, robot)), atol=2e-5)


@pytest.mark.parametrize("undamped", [False, True])
def test_within_limits_j_qdot_reproduces_v_p(robot, fns, undamped):
    """The paper's eq (11) (J^+ V_p, unweighted): non-singular q, a small V_p, no limit active: J qdot = V_p
    (w >= dls_w0 with the default damping, or any w >= 1e-3 with dls_lambda = 0)."""
    params = replace(PAPER, dls_lambda=0.0) if undamped else PAPER
    w_min = 1e-3 if undamped else 1.02 * float(PARAMS.dls_w0)
    rng = np.random.default_rng(1)
    checked = 0
    for q in _random_q(rng, robot, 1000):
        j = np_jac(np_fk(q, robot))
        if ref.manipulability(j) < w_min:
            continue
        v = rng.normal(size=6)
        v = v / np.linalg.norm(v) * 0.02
        ref_qdot, ref_w = ref.joint_rates(j, v, q, robot, params)
        if np.max(np.abs(ref_qdot)) >= 0.99:   # a scaled solution does not reproduce V_p: not this test
            continue
        qdot, w = fns["rates"](jnp.asarray(j, jnp.float32), jnp.asarray(v, jnp.float32),
                               jnp.asarray(q, jnp.float32), params)
        qdot = np.asarray(qdot, float)
        np.testing.assert_allclose(j @ qdot, v, atol=2e-5)
        np.testing.assert_allclose(qdot, ref_qdot, atol=1e-4)
        np.testing.assert_allclose(float(w), ref_w, rtol=1e-3)
        checked += 1
        if checked == 20:
            break
    assert checked >= 10


def test_damped_solution_matches_reference_near_singularity(robot, fns):
    """Below dls_w0 the solve equals the damped normal equations of the reference."""
    rng = np.random.default_rng(2)
    checked = 0
    for q in _random_q(rng, robot, 400):
        j = np_jac(np_fk(q, robot))
        w = ref.manipulability(j)
        if not 1e-5 < w < 0.8 * float(PARAMS.dls_w0):
            continue
        v = rng.normal(size=6) * 0.1
        got, gw = fns["dls"](jnp.asarray(j, jnp.float32), jnp.asarray(v, jnp.float32), PARAMS)
        want, _ = ref.dls_solve(j, v, float(PARAMS.dls_lambda), float(PARAMS.dls_w0))
        np.testing.assert_allclose(np.asarray(got), want, rtol=2e-3, atol=2e-4)
        checked += 1
        if checked == 10:
            break
    assert checked >= 5


@settings(max_examples=60, deadline=None)
@given(qdot=st.lists(st.floats(-100, 100), min_size=6, max_size=6),
       lim=st.lists(st.floats(0.1, 5.0), min_size=6, max_size=6))
def test_scaling_never_exceeds_a_limit_and_keeps_direction(fns, qdot, lim):
    qdot, lim = np.array(qdot), np.array(lim)
    out = np.asarray(fns["scale"](jnp.asarray(qdot, jnp.float32), jnp.asarray(lim, jnp.float32)), float)
    assert np.all(np.abs(out) <= lim * (1 + 1e-5))
    s = max(1.0, np.max(np.abs(qdot) / lim))
    np.testing.assert_allclose(out * s, qdot, rtol=1e-5, atol=1e-5)     # one common factor
    np.testing.assert_allclose(out, ref.scale_to_limits(qdot, lim), rtol=1e-5, atol=1e-6)


@settings(max_examples=80, deadline=None)
@given(frac=st.lists(st.floats(-0.5, 1.5), min_size=6, max_size=6),
       qdot=st.lists(st.floats(-3, 3), min_size=6, max_size=6),
       dt=st.floats(0.01, 2.0))
def test_no_joint_driven_past_its_range(robot, fns, frac, qdot, dt):
    """Inside: q + qdot dt stays in range; outside: only motion back toward it; never beyond qdot_max."""
    q_min, q_max = np.asarray(robot.q_min, float), np.asarray(robot.q_max, float)
    q_min[0], q_max[0] = -3.0, 3.0                    # base yaw is unlimited (+-1e3): test a finite range too
    rob = replace(robot, q_min=jnp.asarray(q_min, jnp.float32), q_max=jnp.asarray(q_max, jnp.float32))
    q = (q_min + np.array(frac) * (q_max - q_min)).astype(np.float32).astype(float)
    qdot = np.array(qdot)
    out = np.asarray(control.clip_to_range(jnp.asarray(qdot, jnp.float32), jnp.asarray(q, jnp.float32),
                                           rob, jnp.float32(dt)), float)
    qd_max = np.asarray(robot.qdot_max, float)
    assert np.all(np.abs(out) <= qd_max * (1 + 1e-6))
    inside = (q >= q_min) & (q <= q_max)
    nxt = q + out * dt
    tol = 1e-5 * (1 + np.abs(q))
    assert np.all(nxt[inside] >= q_min[inside] - tol[inside])
    assert np.all(nxt[inside] <= q_max[inside] + tol[inside])
    assert np.all(out[q < q_min] >= 0) and np.all(out[q > q_max] <= 0)
    np.testing.assert_allclose(out, ref.clip_to_range(qdot, q, q_min, q_max, qd_max, dt), atol=2e-5)


SINGULAR = {
    "stretched": [0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    "stretched_pitched": [0.3, 0.5, -0.7, 0.0, 0.0, 1.0],
    "stretched_up": [0.0, 0.0, -np.pi / 2, 0.0, 0.0, 0.0],
    "elbow_straight_wrist_bent": [0.0, 0.2, -0.4, 0.0, 0.9, -0.5],
}


@pytest.mark.parametrize("name", sorted(SINGULAR))
@pytest.mark.parametrize("eps", [0.0, 1e-5, 1e-3])
def test_finite_and_bounded_at_and_near_singularities(robot, fns, name, eps):
    rng = np.random.default_rng(3)
    q = np.array(SINGULAR[name]) + eps * rng.normal(size=6)
    j = fns["jac"](jnp.asarray(q, jnp.float32))
    for p in (PARAMS, replace(PARAMS, dls_lambda=0.0)):
        for _ in range(5):
            v = np.concatenate([rng.normal(size=3) * 0.25, rng.normal(size=3)])
            qdot, w = fns["rates"](j, jnp.asarray(v, jnp.float32), jnp.asarray(q, jnp.float32), p)
            qdot = np.asarray(qdot)
            assert np.all(np.isfinite(qdot)) and np.isfinite(float(w))
            assert np.all(np.abs(qdot) <= np.asarray(robot.qdot_max) * (1 + 1e-6))
            raw, w = fns["dls"](j, jnp.asarray(v, jnp.float32), p)
            assert np.all(np.isfinite(np.asarray(raw)))
            lam2 = float(control.dls_damping(w, p))
            if lam2 > 1e-4:   # the DLS bound |J^T (J J^T + l^2 I)^-1 v| <= |v| / (2 l)
                assert np.linalg.norm(np.asarray(raw)) <= np.linalg.norm(v) / (2 * np.sqrt(lam2)) * 1.01
    if eps == 0.0 and name.startswith("stretched"):
        assert float(control.manipulability(j)) < 1e-4


@pytest.mark.parametrize("pname", sorted(PARAM_SETS))
def test_joint_rates_equal_the_reference(robot, fns, pname):
    """Eq (11) on the weighted task, scaling and clip against the reference, random q (a few near-singular)
    and V_p (some beyond the joint limits)."""
    params = PARAM_SETS[pname]
    rng = np.random.default_rng(4)
    for q in _random_q(rng, robot, 25, margin=0.05):
        j = np_jac(np_fk(q, robot))
        v = np.concatenate([rng.normal(size=3) * 0.2, rng.normal(size=3) * 0.6])
        want, w_ref = ref.joint_rates(j, v, q, robot, params)
        got, w = fns["rates"](jnp.asarray(j, jnp.float32), jnp.asarray(v, jnp.float32), jnp.asarray(q, jnp.float32),
                              params)
        np.testing.assert_allclose(np.asarray(got), want, atol=2e-3)
        np.testing.assert_allclose(float(w), w_ref, rtol=2e-3, atol=1e-6)


def _weighted_lstsq(j, v, q, yaw_weight, yaw_center):
    """The weighted eq (11) solved by hand: least squares of [W J; mu e_1^T] qdot = [W v; -mu q_1]."""
    wt = np.diag([1, 1, 1, 1, 1, yaw_weight])
    a = np.vstack([wt @ j, yaw_center * np.eye(6)[1]])
    b = np.concatenate([wt @ v, [-yaw_center * control.SHOULDER_RATE * q[1]]])
    return np.linalg.lstsq(a, b, rcond=None)[0]


@pytest.fixture(scope="module")
def q_regular(robot):
    q = np.asarray(robot.q_home, float) + np.array([0.0, 0.4, 0.2, -0.3, 0.1, 0.2])
    assert ref.manipulability(np_jac(np_fk(q, robot))) > 1e-3       # regular (the tests below solve undamped)
    return q


def test_yaw_weight_lowers_the_gripper_yaw_rows_influence(robot, fns, q_regular):
    """A pure gripper yaw about B0's z, with the centring row on: a lower yaw_weight leaves more of the yaw
    undone (the task trades it for the centred shoulder); each solution is the hand-built weighted least
    squares (undamped: dls_lambda = 0)."""
    q = q_regular
    j = np_jac(np_fk(q, robot))
    v = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.1])       # small: no joint reaches its speed limit
    err = {}
    for yw in (1.0, 0.3):
        p = replace(PARAMS, yaw_weight=yw, yaw_center=0.3, dls_lambda=0.0)
        qd = np.asarray(fns["rates"](jnp.asarray(j, jnp.float32), jnp.asarray(v, jnp.float32),
                                     jnp.asarray(q, jnp.float32), p)[0], float)
        np.testing.assert_allclose(qd, _weighted_lstsq(j, v, q, yw, 0.3), atol=2e-4)
        err[yw] = abs((j @ qd)[5] - v[5])
    assert err[0.3] > 2.0 * err[1.0]
    # the paper's J^+ V_p meets the yaw exactly
    qd = np.asarray(fns["rates"](jnp.asarray(j, jnp.float32), jnp.asarray(v, jnp.float32),
                                 jnp.asarray(q, jnp.float32), replace(PAPER, dls_lambda=0.0))[0], float)
    np.testing.assert_allclose(j @ qd, v, atol=1e-4)


def test_yaw_center_turns_the_shoulder_yaw_back(robot, fns, q_regular):
    """V_p = 0 with the shoulder yawed by 0.4 rad: the centring row turns the shoulder back toward 0 and the
    base yaw takes the gripper's yaw over (they turn the same way about parallel axes); the paper's eq (11)
    commands nothing (undamped: dls_lambda = 0)."""
    q = q_regular
    j = np_jac(np_fk(q, robot))
    zero = jnp.zeros(6, jnp.float32)
    qd = np.asarray(fns["rates"](jnp.asarray(j, jnp.float32), zero, jnp.asarray(q, jnp.float32),
                                 replace(PARAMS, dls_lambda=0.0))[0], float)
    np.testing.assert_allclose(qd, _weighted_lstsq(j, np.zeros(6), q, float(PARAMS.yaw_weight),
                                                   float(PARAMS.yaw_center)), atol=2e-4)
    assert qd[1] < -0.02                       # back toward 0 from q_1 = +0.4
    assert qd[0] > 0.5 * abs(qd[1])            # the base turns on (the shoulder's yaw handed to the base)
    assert np.linalg.norm((j @ qd)[:3]) < 0.02 * abs(qd[1])   # ... E nearly still
    qd = np.asarray(fns["rates"](jnp.asarray(j, jnp.float32), zero, jnp.asarray(q, jnp.float32), PAPER)[0], float)
    np.testing.assert_allclose(qd, 0.0, atol=1e-7)


def test_wheel_speeds_hand_values(robot):
    r, b = float(robot.wheel_radius), float(robot.track)
    np.testing.assert_allclose(np.asarray(control.wheel_speeds(0.2, 0.0, robot)), [0.2 / r, 0.2 / r], rtol=1e-6)
    np.testing.assert_allclose(np.asarray(control.wheel_speeds(0.0, 1.0, robot)), [-b / 2 / r, b / 2 / r], rtol=1e-6)
    for v, w in [(0.1, 0.5), (-0.05, -0.8), (0.3, 1.0)]:
        left, right = np.asarray(control.wheel_speeds(v, w, robot), float)
        np.testing.assert_allclose([r * (left + right) / 2, r * (right - left) / b], [v, w], atol=1e-6)
        np.testing.assert_allclose([left, right], ref.wheel_speeds(v, w, r, b), rtol=1e-6, atol=1e-6)


def test_vmap_over_params(robot, fns):
    q = jnp.asarray([0.1, 0.2, -0.9, 1.5, 0.1, 0.3], jnp.float32)
    j = fns["jac"](q)
    v = jnp.asarray([0.1, -0.05, 0.08, 0.2, -0.3, 0.1], jnp.float32)
    lams = jnp.asarray([0.0, 0.02, 0.05, 0.2], jnp.float32)
    w0s = jnp.asarray([0.001, 0.01, 0.02, 0.05], jnp.float32)
    batch = replace(PARAMS, dls_lambda=lams, dls_w0=w0s)
    axes = replace(PARAMS, **{f.name: (0 if f.name in ("dls_lambda", "dls_w0") else None)
                              for f in dataclasses.fields(PlannerParams) if not f.metadata.get("static")})
    got, _ = jax.vmap(lambda p: control.joint_rates(j, v, q, robot, p), in_axes=(axes,))(batch)
    for i in range(4):
        one, _ = fns["rates"](j, v, q, replace(PARAMS, dls_lambda=lams[i], dls_w0=w0s[i]))
        np.testing.assert_allclose(np.asarray(got[i]), np.asarray(one), atol=1e-6)
