"""plan_step (DESIGN.md section 2): phases on constructed observations, fuzzing, vmap, NumPy reference.

Oracle: ``ariojax.reference.step.plan_step`` (all NumPy references composed), hand-derived values and
the kinematic closed loop (q integrated with the commanded rates).
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ariojax.params import PlannerParams, camera_params, replace
from ariojax.planner import Mode, init_state, plan_step
from ariojax.planner.types import EscapeAction, Observation, TargetObs
from ariojax.reference import step as ref
from ariojax.robot import load_robot_params

W, H = 80, 60
CAM = camera_params(W, H)
PARAMS = PlannerParams()
F32 = jnp.float32


@pytest.fixture(scope="module")
def robot():
    return load_robot_params()


@pytest.fixture(scope="module")
def step(robot):
    """plan_step jitted once for the module (camera from the depth shape: the documented default)."""
    return jax.jit(lambda s, o, p: plan_step(s, o, p, robot))


def _to_np(tree):
    return jax.tree.map(np.asarray, tree)


def frame(robot, *, found=True, uv=(40.0, 30.0), d=0.6, obstacle=None, wall=False, q=None, t=1.0,
          p_ext=None, table=True, seed=0):
    """A constructed observation: optional table plane, a target blob, an obstacle box or a wall."""
    rng = np.random.default_rng(seed)
    vv, uu = np.mgrid[0:H, 0:W].astype(np.float32)
    depth = np.where(vv > 0.5 * H, 0.9, 0.0) if table else np.zeros((H, W))
    mask = (np.abs(uu - uv[0]) <= 5) & (np.abs(vv - uv[1]) <= 6) & found
    depth = np.where(mask, d, depth)
    if obstacle is not None:                      # (u0, u1, v0, v1, depth)
        u0, u1, v0, v1, od = obstacle
        depth = np.where((uu >= u0) & (uu < u1) & (vv >= v0) & (vv < v1), od, depth)
    if wall:                                      # straight ahead, in front of the target, target hidden by it
        depth = np.where((np.abs(uu - 40) < 22) & (np.abs(vv - 30) < 18) & ~mask, 0.2, depth)
    depth = depth + rng.normal(0, 0.001, depth.shape) * (depth > 0)
    target = TargetObs(found=jnp.asarray(found), uv=jnp.asarray(uv, F32), d=jnp.asarray(d if found else 0.0, F32),
                       wh=jnp.asarray([11.0, 13.0], F32), phi=jnp.asarray(0.1, F32), theta=jnp.asarray(0.0, F32),
                       mask=jnp.asarray(mask))
    q = robot.q_home if q is None else q
    return Observation(depth=jnp.asarray(depth, F32), target=target, q=jnp.asarray(q, F32), t=jnp.asarray(t, F32),
                       p_ext=jnp.zeros(6, F32) if p_ext is None else jnp.asarray(p_ext, F32),
                       has_p_ext=jnp.asarray(p_ext is not None))


def _assert_sane(robot, state, cmd, info):
    for tree in (state, cmd, info):
        for x in jax.tree.leaves(tree):
            x = np.asarray(x)
            if np.issubdtype(x.dtype, np.floating):
                assert np.all(np.isfinite(x))
    assert np.all(np.abs(np.asarray(cmd.qdot)) <= np.asarray(robot.qdot_max) * (1 + 1e-6))
    assert 0.0 <= float(np.linalg.norm(np.asarray(cmd.v_base))) <= float(robot.v_base_max) + 1e-6


# ----------------------------------------------------------------------------- phases

def test_search_then_approach_when_the_target_appears(robot, step):
    s0 = init_state(robot)
    s1, cmd, info = step(s0, frame(robot, found=False, t=1.0), PARAMS)
    assert int(cmd.mode) == Mode.SEARCH and not bool(cmd.gripper)
    # no P_ext: the home pose; at home already -> V_p ~ 0
    assert float(jnp.linalg.norm(info.v_p)) < 1e-3
    s2, cmd, info = step(s1, frame(robot, found=True, uv=(50.0, 25.0), d=0.6, t=1.25), PARAMS)
    assert int(cmd.mode) == Mode.APPROACH
    # attraction toward the target: V_p's translation points at it (no obstacle near)
    kin = ref.forward_kinematics(np.asarray(robot.q_home, float), robot)
    t_cam = np.array([(50 - CAM.cx) * 0.6 / CAM.fx, (25 - CAM.cy) * 0.6 / CAM.fy, 0.6]) - np.asarray(robot.e_cam)
    want = kin.r_cam @ t_cam
    got = np.asarray(info.v_p)[:3]
    assert np.dot(got, want) / (np.linalg.norm(got) * np.linalg.norm(want)) > 0.999
    _assert_sane(robot, s2, cmd, info)


def test_lost_target_gives_search_toward_p_ext(robot, step):
    s, _, _ = step(init_state(robot), frame(robot, found=True, t=1.0), PARAMS)
    assert int(s.mode) == Mode.APPROACH
    e_r = ref.gripper_pose(np.asarray(robot.q_home, float), robot)     # NumPy chain (no eager JAX ops)
    p_ext = e_r + np.array([0.0, 0.02, 0.01, 0.0, 0.0, 0.0])
    s, cmd, info = step(s, frame(robot, found=False, t=1.25, p_ext=p_ext), PARAMS)
    assert int(cmd.mode) == Mode.SEARCH
    np.testing.assert_allclose(np.asarray(info.v_p), [0, 0.08, 0.04, 0, 0, 0], atol=1e-4)   # eq (9), no obstacle
    j = ref.jacobian(ref.forward_kinematics(np.asarray(robot.q_home, float), robot))
    np.testing.assert_allclose(j @ np.asarray(cmd.qdot, float), np.asarray(info.v_p), atol=2e-3)


def test_wall_ahead_triggers_escape_and_it_is_held(robot, step):
    s, _, _ = step(init_state(robot), frame(robot, d=0.6, t=1.0), PARAMS)
    s, cmd, info = step(s, frame(robot, d=0.6, wall=True, t=1.25), PARAMS)
    assert bool(info.local_minimum) and int(cmd.mode) == Mode.ESCAPE
    assert int(info.escape_action) in (EscapeAction.ROTATE, EscapeAction.UP, EscapeAction.LEFT, EscapeAction.RIGHT)
    action = int(info.escape_action)
    # held for escape_hold_s although the wall has gone
    s, cmd, info = step(s, frame(robot, d=0.6, t=1.5), PARAMS)
    assert int(cmd.mode) == Mode.ESCAPE and int(info.escape_action) == action
    s, cmd, info = step(s, frame(robot, d=0.6, t=1.25 + float(PARAMS.escape_hold_s) + 0.05), PARAMS)
    assert int(cmd.mode) == Mode.APPROACH


def test_grasp_approach_grasp_and_lift_in_closed_loop(robot, step):
    """Near target -> GRASP_APPROACH (blind, base still) -> GRASPED (closed) -> lift; q integrated."""
    q = np.asarray(robot.q_home, float)
    s = init_state(robot)
    s, cmd, _ = step(s, frame(robot, d=0.6, q=q, t=0.0), PARAMS)
    assert int(cmd.mode) == Mode.APPROACH
    s, cmd, info = step(s, frame(robot, d=0.25, q=q, t=0.25), PARAMS)      # |D(T, E)| = 0.15 < d_g
    assert int(cmd.mode) == Mode.GRASP_APPROACH and not bool(cmd.gripper)
    gp = np.asarray(s.grasp_point, float)
    kin = ref.forward_kinematics(q, robot)
    np.testing.assert_allclose(gp, kin.p_grip + kin.r_cam @ np.array([0, 0, 0.15]), atol=0.01)
    modes = []
    t = 0.25
    for _ in range(30):
        q = q + np.asarray(cmd.qdot, float) * float(PARAMS.dt_plan)
        t += float(PARAMS.dt_plan)
        # the camera now sees garbage / nothing: perception must be ignored
        s, cmd, info = step(s, frame(robot, found=bool(len(modes) % 2), d=0.3, q=q, t=t, seed=len(modes)), PARAMS)
        modes.append(int(cmd.mode))
        if int(cmd.mode) == Mode.GRASP_APPROACH:
            assert float(jnp.linalg.norm(cmd.v_base)) == 0.0
        if modes[-1] == Mode.GRASPED:
            break
    assert modes[-1] == Mode.GRASPED, modes
    assert set(modes[:-1]) <= {Mode.GRASP_APPROACH}
    assert bool(cmd.gripper)
    np.testing.assert_allclose(ref.forward_kinematics(q, robot).p_grip, gp, atol=float(PARAMS.grasp_tol))
    z0 = ref.forward_kinematics(q, robot).p_grip[2]
    z_max = z0
    for _ in range(20):                       # default P_ext: lift by 0.15 m, then home; gripper closed
        q = q + np.asarray(cmd.qdot, float) * float(PARAMS.dt_plan)
        t += float(PARAMS.dt_plan)
        s, cmd, info = step(s, frame(robot, found=True, d=0.25, q=q, t=t), PARAMS)
        assert int(cmd.mode) == Mode.GRASPED and bool(cmd.gripper)
        z_max = max(z_max, ref.forward_kinematics(q, robot).p_grip[2])
    assert bool(s.lifted)
    assert z_max > z0 + 0.15 - float(PARAMS.grasp_tol)
    home = ref.forward_kinematics(np.asarray(robot.q_home, float), robot).p_grip
    np.testing.assert_allclose(ref.forward_kinematics(q, robot).p_grip, home, atol=0.01)


def test_state_out_has_the_types_of_state_in(robot):
    """The returned state can be fed back (lax.scan carry): same tree, shapes, dtypes and weak types."""
    s0 = init_state(robot)
    out = jax.eval_shape(lambda s, o: plan_step(s, o, PARAMS, robot), s0, frame(robot))
    assert jax.tree.structure(out[0]) == jax.tree.structure(s0)
    for a, b in zip(jax.tree.leaves(jax.eval_shape(lambda: s0)), jax.tree.leaves(out[0])):
        assert (a.shape, a.dtype, a.weak_type) == (b.shape, b.dtype, b.weak_type)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf, None, 1e30], ids=["nan", "inf", "-inf", "clean", "huge"])
def test_one_non_finite_depth_pixel_is_flagged_and_changes_nothing_else(robot, step, bad):
    """A single NaN or +-inf pixel sets ``info.sanitized`` (and is an invalid pixel like 0: the command
    equals that of the frame with 0 there); a clean frame, or one with huge finite (invalid) depths, does
    not set it."""
    obs = frame(robot, obstacle=(5, 20, 20, 40, 0.25))
    s0 = init_state(robot)
    depth = np.asarray(obs.depth).copy()
    depth[25, 10] = 0.0
    _, cmd0, info0 = step(s0, replace(obs, depth=jnp.asarray(depth)), PARAMS)
    if bad is not None:
        depth[25, 10] = bad
        if bad == 1e30:
            depth[0, :] = bad
    _, cmd, info = step(s0, replace(obs, depth=jnp.asarray(depth)), PARAMS)
    assert bool(info.sanitized) == (bad is not None and not np.isfinite(bad))
    assert not bool(info0.sanitized)
    np.testing.assert_allclose(np.asarray(cmd.qdot), np.asarray(cmd0.qdot), rtol=1e-5, atol=1e-7)


# ----------------------------------------------------------------------------- fuzzing

@st.composite
def garbage(draw):
    seed = draw(st.integers(0, 2 ** 31 - 1))
    rng = np.random.default_rng(seed)
    kind = draw(st.sampled_from(["nan", "inf", "neg", "mixed", "clean", "huge"]))
    depth = rng.uniform(0.0, 1.2, (H, W))
    sel = rng.random((H, W)) < draw(st.floats(0.0, 1.0))
    fill = {"nan": np.nan, "inf": np.inf, "neg": -0.5, "huge": 1e30, "clean": 0.5}.get(kind)
    if kind == "mixed":
        fill = rng.choice([np.nan, np.inf, -np.inf, -1.0, 0.0, 1e30], size=(H, W))
    depth = np.where(sel, fill, depth)
    q_mode = draw(st.sampled_from(["inside", "outside", "nan", "huge"]))
    lo, hi = np.asarray(load_robot_params().q_min, float), np.asarray(load_robot_params().q_max, float)
    lo[0], hi[0] = -4.0, 4.0
    q = rng.uniform(lo, hi)
    if q_mode == "outside":
        q = q + rng.choice([-1, 1], 6) * rng.uniform(0.1, 2.0, 6) * (rng.random(6) < 0.5) + (hi - lo) * (rng.random(6) < 0.2)
    elif q_mode == "nan":
        q[rng.integers(0, 6)] = rng.choice([np.nan, np.inf])
    elif q_mode == "huge":
        q = q * 1e6
    t = draw(st.sampled_from([0.0, 1.0, 1e30, -1e30, np.nan, np.inf, 3.3e8]))
    found = draw(st.booleans())
    uv = rng.uniform(-50, 150, 2)
    d = draw(st.sampled_from([0.0, -0.2, 0.17, 0.3, 0.9, 5.0, np.nan, np.inf]))
    phi = draw(st.sampled_from([0.0, 3.0, -100.0, np.nan]))
    mask = rng.random((H, W)) < 0.2
    has_p = draw(st.booleans())
    p_ext = rng.normal(size=6) * draw(st.sampled_from([0.0, 1.0, 100.0, np.nan]))
    mode = draw(st.integers(0, 4))
    target = TargetObs(found=jnp.asarray(found), uv=jnp.asarray(uv, F32), d=jnp.asarray(d, F32),
                       wh=jnp.asarray([10.0, 10.0], F32), phi=jnp.asarray(phi, F32), theta=jnp.asarray(0.0, F32),
                       mask=jnp.asarray(mask))
    obs = Observation(depth=jnp.asarray(depth, F32), target=target, q=jnp.asarray(q, F32), t=jnp.asarray(t, F32),
                      p_ext=jnp.asarray(p_ext, F32), has_p_ext=jnp.asarray(has_p))
    return obs, mode, q


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                    HealthCheck.too_slow])
@given(case=garbage())
def test_fuzzed_outputs_always_finite_and_within_limits(robot, step, case):
    obs, mode, q = case
    state = replace(init_state(robot), mode=jnp.asarray(mode, jnp.int32))
    s, cmd, info = step(state, obs, PARAMS)
    _assert_sane(robot, s, cmd, info)
    # a second step from the returned state stays sane too
    s2, cmd2, info2 = step(s, obs, PARAMS)
    _assert_sane(robot, s2, cmd2, info2)
    qd = np.asarray(cmd.qdot, float)
    q32 = np.asarray(obs.q, float)
    finite = np.isfinite(q32)
    below = finite & (q32 < np.asarray(robot.q_min))
    above = finite & (q32 > np.asarray(robot.q_max))
    assert np.all(qd[below] >= 0) and np.all(qd[above] <= 0)       # outside the range: only back toward it
    bad_input = (not np.all(np.isfinite(np.asarray(obs.depth)))) or (not np.all(finite)) or not np.isfinite(float(obs.t))
    if bad_input:
        assert bool(info.sanitized)


# ----------------------------------------------------------------------------- batching

def _mixed_batch(robot, n):
    rng = np.random.default_rng(7)
    frames, states = [], []
    for i in range(n):
        kind = i % 4
        q = np.asarray(robot.q_home, float) + rng.normal(size=6) * 0.1
        if kind == 0:
            f = frame(robot, found=False, q=q, t=1.0 + i, seed=i)
        elif kind == 1:
            f = frame(robot, uv=(30 + i, 28.0), d=0.5 + 0.01 * i, q=q, obstacle=(10, 30, 20, 40, 0.2), seed=i)
        elif kind == 2:
            f = frame(robot, d=0.6, wall=True, q=q, seed=i)
        else:
            f = frame(robot, d=0.25, q=q, seed=i)
        frames.append(f)
        states.append(replace(init_state(robot), mode=jnp.asarray(i % 3, jnp.int32)))
    stack = lambda xs: jax.tree.map(lambda *a: jnp.stack(a), *xs)  # noqa: E731
    return frames, states, stack(frames), stack(states)


def test_jit_vmap_over_16_observations_and_4_planner_params_equals_single_calls(robot, step):
    """One jit(vmap(plan_step)) over a batch of 16 (state, observation, PlannerParams): obs and state differ
    per item, the params take 4 different values (gamma, v_max, c_ax, dls_lambda); each item equals the
    single call. (One compile serves both batch axes: tests stay short on 2 cores.)"""
    frames, states, obs_b, st_b = _mixed_batch(robot, 16)
    vals = dict(gamma=[2.0, 4.0, 8.0, 16.0], v_max=[0.1, 0.2, 0.25, 0.4], c_ax=[0.05, 0.08, 0.1, 0.15],
                dls_lambda=[0.0, 0.02, 0.05, 0.1])
    per_item = [replace(PARAMS, **{k: jnp.asarray(v[i % 4], F32) for k, v in vals.items()}) for i in range(16)]
    batch = replace(PARAMS, **{k: jnp.asarray([v[i % 4] for i in range(16)], F32) for k, v in vals.items()})
    axes = replace(PARAMS, **{fl.name: (0 if fl.name in vals else None)
                              for fl in dataclasses.fields(PlannerParams) if not fl.metadata.get("static")})
    batched = jax.jit(jax.vmap(lambda s, o, p: plan_step(s, o, p, robot), in_axes=(0, 0, axes)))
    out_b = batched(st_b, obs_b, batch)
    modes, by_params = set(), {}
    for i in range(16):
        one = step(states[i], frames[i], per_item[i])
        modes.add(int(one[1].mode))
        for a, b in zip(jax.tree.leaves(one), jax.tree.leaves(out_b)):
            np.testing.assert_allclose(np.asarray(b[i]), np.asarray(a), atol=2e-5, rtol=1e-5)
    assert len(modes) >= 3
    # the params axis matters: the same frame under two parameter sets gives different commands
    f = frames[1]
    a = step(states[1], f, per_item[0])[1].qdot
    b = step(states[1], f, per_item[3])[1].qdot
    assert not np.allclose(np.asarray(a), np.asarray(b))


# ----------------------------------------------------------------------------- NumPy reference

def _compare(robot, got, want, atol=2e-4):
    s, cmd, info = got
    rs, rcmd, rinfo = want
    assert int(cmd.mode) == int(rcmd.mode) and bool(cmd.gripper) == bool(rcmd.gripper)
    np.testing.assert_allclose(np.asarray(info.v_att), rinfo.v_att, atol=atol)
    np.testing.assert_allclose(np.asarray(info.v_rep), rinfo.v_rep, atol=atol)
    np.testing.assert_allclose(np.asarray(info.v_p), rinfo.v_p, atol=atol)
    np.testing.assert_allclose(float(info.d_min), rinfo.d_min, atol=atol)
    assert int(info.n_obstacle_px) == int(rinfo.n_obstacle_px)
    assert bool(info.local_minimum) == bool(rinfo.local_minimum)
    assert int(info.escape_action) == int(rinfo.escape_action)
    assert bool(info.sanitized) == bool(rinfo.sanitized)
    np.testing.assert_allclose(float(info.manipulability), rinfo.manipulability, rtol=2e-3, atol=1e-6)
    np.testing.assert_allclose(np.asarray(cmd.qdot), rcmd.qdot, atol=5e-3)
    np.testing.assert_allclose(np.asarray(cmd.wheels), rcmd.wheels, atol=1e-2)
    np.testing.assert_allclose(np.asarray(cmd.v_base), rcmd.v_base, atol=atol)
    np.testing.assert_allclose(np.asarray(s.grasp_point), rs.grasp_point, atol=atol)


def _np_state(state):
    return _to_np(state)


def test_equals_numpy_reference_on_constructed_observations(robot, step):
    np_robot = _to_np(robot)
    far_q = np.asarray(robot.q_home, float) + np.array([0.3, 0.4, 0.35, -0.6, 0.2, 0.1])
    cases = {
        "search_home": [frame(robot, found=False, q=far_q)],
        "approach_obstacle": [frame(robot, uv=(48.0, 26.0), d=0.45, obstacle=(12, 30, 18, 42, 0.21), t=1.0),
                              frame(robot, uv=(47.0, 27.0), d=0.44, obstacle=(16, 34, 18, 42, 0.2), t=1.25)],
        "escape_wall": [frame(robot, d=0.6, t=1.0), frame(robot, d=0.6, wall=True, t=1.25)],
        "grasp_approach": [frame(robot, d=0.25, uv=(42.0, 31.0))],
        "lost_with_p_ext": [frame(robot, t=1.0), frame(robot, found=False, t=1.25,
                                                       p_ext=[0.5, 0.1, 0.9, 0.0, 1.0, 0.0])],
        "garbage": [frame(robot, t=1.0), Observation(**{**frame(robot, t=1.25).__dict__,
                                                       "depth": jnp.full((H, W), jnp.nan, F32).at[:, :40].set(0.2),
                                                       "q": jnp.asarray(robot.q_home).at[2].set(jnp.nan)})],
    }
    for name, seq in cases.items():
        s, rs = init_state(robot), ref.init_state()
        for f in seq:
            got = step(s, f, PARAMS)
            want = ref.plan_step(rs, _to_np(f), PARAMS, np_robot)
            _compare(robot, got, want)
            s, rs = got[0], want[0]
        if name == "escape_wall":
            assert bool(got[2].local_minimum)
        if name == "approach_obstacle":
            assert int(got[2].n_obstacle_px) > 0


@pytest.mark.slow
def test_equals_numpy_reference_at_320x240(robot):
    """The benchmark's resolution (one test at 320x240)."""
    import sys
    from pathlib import Path
    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
    from bench_plan_step import make_case
    f = jax.jit(lambda s, o: plan_step(s, o, PARAMS, robot))
    for case in ("approach", "escape"):
        cam, s, obs = make_case(case, 320, 240, robot)
        got = f(s, obs)
        want = ref.plan_step(ref.init_state(), _to_np(obs), PARAMS, _to_np(robot))
        _compare(robot, got, want)
