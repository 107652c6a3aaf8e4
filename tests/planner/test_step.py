"""plan_step (docs/architecture.md, "The contract"): phases on constructed observations, fuzzing, vmap, NumPy reference, for
the paper's readings (``paper_params()``) and the shipped planner (``PlannerParams()``).

Oracle: ``ariojax.reference.step.plan_step`` (all NumPy references composed), hand-derived values and
the kinematic closed loop (q integrated with the commanded rates; ray-cast box scenes, ``scenes``).
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ariojax.npmath import mat_from_rotvec
from ariojax.params import PlannerParams, camera_params, paper_params, replace
from ariojax.planner import Mode, init_state, plan_step
from ariojax.planner.types import EscapeAction, Observation, TargetObs
from ariojax.reference import step as ref
from ariojax.reference.repulsive import repulsive_terms
from ariojax.robot import load_robot_params

import scenes  # tests/planner is on sys.path
from scenes import PARAM_SETS

W, H = 80, 60
CAM = camera_params(W, H)
PARAMS = PlannerParams()
PAPER = paper_params()
PNAMES = sorted(PARAM_SETS)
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

@pytest.mark.parametrize("pname", PNAMES)
def test_search_then_approach_when_the_target_appears(robot, step, pname):
    """SEARCH at home without P_ext commands nothing; the target appears: APPROACH with V_p toward it."""
    params = PARAM_SETS[pname]
    s0 = init_state(robot)
    s1, cmd, info = step(s0, frame(robot, found=False, t=1.0), params)
    assert int(cmd.mode) == Mode.SEARCH and not bool(cmd.gripper)
    assert float(jnp.linalg.norm(info.v_p)) < 1e-3
    s2, cmd, info = step(s1, frame(robot, found=True, uv=(50.0, 25.0), d=0.6, t=1.0 + float(params.dt_plan)), params)
    assert int(cmd.mode) == Mode.APPROACH
    # attraction toward the target: V_p's translation points at it (no obstacle near)
    kin = ref.forward_kinematics(np.asarray(robot.q_home, float), robot)
    t_cam = np.array([(50 - CAM.cx) * 0.6 / CAM.fx, (25 - CAM.cy) * 0.6 / CAM.fy, 0.6]) - np.asarray(robot.e_cam)
    want = kin.r_cam @ t_cam
    got = np.asarray(info.v_p)[:3]
    assert np.dot(got, want) / (np.linalg.norm(got) * np.linalg.norm(want)) > 0.999
    _assert_sane(robot, s2, cmd, info)


@pytest.mark.parametrize("pname", PNAMES)
def test_lost_target_gives_search_toward_p_ext(robot, step, pname):
    """Eq (9) toward the caller's P_ext: the paper's (P_ext - E) / dt_plan; the shipped servo: att_gain (P_ext -
    E - alpha V_prev) / dt_plan, V_prev the APPROACH command still in flight."""
    params = PARAM_SETS[pname]
    s, _, _ = step(init_state(robot), frame(robot, found=True, t=1.0), params)
    assert int(s.mode) == Mode.APPROACH
    e_r = ref.gripper_pose(np.asarray(robot.q_home, float), robot)     # NumPy chain (no eager JAX ops)
    step_e = np.array([0.0, 0.02, 0.01, 0.0, 0.0, 0.0])
    s2, cmd, info = step(s, frame(robot, found=False, t=1.0 + float(params.dt_plan), p_ext=e_r + step_e), params)
    assert int(cmd.mode) == Mode.SEARCH
    lag = float(params.lat_comp) * min(float(params.alpha), float(params.dt_plan))
    want = float(params.att_gain) * (step_e - lag * np.asarray(s.v_prev, float)) / float(params.dt_plan)
    np.testing.assert_allclose(np.asarray(info.v_p), want, atol=1e-4)         # no obstacle near
    if pname == "paper":
        np.testing.assert_allclose(np.asarray(info.v_p), [0, 0.08, 0.04, 0, 0, 0], atol=1e-4)
        j = ref.jacobian(ref.forward_kinematics(np.asarray(robot.q_home, float), robot))
        np.testing.assert_allclose(j @ np.asarray(cmd.qdot, float), np.asarray(info.v_p), atol=2e-3)


def test_a_lost_target_is_searched_for_where_it_was_last_seen(robot, step):
    """search_turn = 1: a target measured once (to the left), then lost, without P_ext: SEARCH turns the home
    pose toward its last estimate (the base yaw rate more to the left than with search_turn = 0, the paper's
    home pose at the current yaw); both as the reference."""
    np_robot = _to_np(robot)
    yaw_rate = {}
    for turn in (0.0, 1.0):
        params = replace(PARAMS, search_turn=turn)
        s, rs = init_state(robot), ref.init_state()
        seen = frame(robot, found=True, uv=(8.0, 30.0), d=0.6, t=1.0)     # left of the image centre
        lost = frame(robot, found=False, t=1.0 + float(params.dt_plan))
        for f in (seen, lost):
            got = step(s, f, params)
            want = ref.plan_step(rs, _to_np(f), params, np_robot)
            _compare(robot, got, want, what=f"search_turn {turn}")
            s, rs = got[0], want[0]
        assert bool(s.att.seen) and int(got[1].mode) == Mode.SEARCH
        x_f = np.asarray(s.att.x_f)
        assert np.arctan2(x_f[1], x_f[0]) > 0.1                          # the estimate lies to the left
        yaw_rate[turn] = float(got[1].qdot[0])
    assert yaw_rate[1.0] > yaw_rate[0.0] + 0.1


def test_wall_ahead_triggers_escape_and_it_is_held(robot, step):
    """The paper: V_repf along -z opposing V_attf -> ESCAPE, replayed for escape_hold_s although the wall has
    gone, then APPROACH."""
    dt = float(PAPER.dt_plan)
    s, _, _ = step(init_state(robot), frame(robot, d=0.6, t=1.0), PAPER)
    s, cmd, info = step(s, frame(robot, d=0.6, wall=True, t=1.0 + dt), PAPER)
    assert bool(info.local_minimum) and int(cmd.mode) == Mode.ESCAPE
    assert int(info.escape_action) in (EscapeAction.ROTATE, EscapeAction.UP, EscapeAction.LEFT, EscapeAction.RIGHT)
    action = int(info.escape_action)
    s, cmd, info = step(s, frame(robot, d=0.6, t=1.0 + 2 * dt), PAPER)
    assert int(cmd.mode) == Mode.ESCAPE and int(info.escape_action) == action
    s, cmd, info = step(s, frame(robot, d=0.6, t=1.0 + dt + float(PAPER.escape_hold_s) + 0.05), PAPER)
    assert int(cmd.mode) == Mode.APPROACH


def test_corridor_escape_waits_until_the_corridor_has_been_clear(robot, step):
    """The shipped planner: the wall blocks the corridor -> an UP / LEFT / RIGHT escape toward its goal; the
    wall gone (free space seen where it was, so the memory lets it go too), E waits in place (V_p = the
    repulsion: none here; UP keeps turning the camera onto the target) until the corridor has been clear for
    clear_hold_s, then APPROACH."""
    dt = float(PARAMS.dt_plan)

    def seen(**kw):    # a background behind everything: free space is visible wherever the wall is not
        f = frame(robot, d=0.6, **kw)
        return replace(f, depth=jnp.where(f.depth > 0, f.depth, 0.95))
    s, _, _ = step(init_state(robot), seen(t=1.0), PARAMS)
    s, cmd, info = step(s, seen(wall=True, t=1.0 + dt), PARAMS)
    assert bool(info.local_minimum) and int(cmd.mode) == Mode.ESCAPE
    assert int(info.escape_action) in (EscapeAction.UP, EscapeAction.LEFT, EscapeAction.RIGHT)
    assert float(np.linalg.norm(np.asarray(s.esc_goal) - np.asarray(ref.forward_kinematics(
        np.asarray(robot.q_home, float), robot).p_grip))) > 0.02
    t_clear = 1.0 + dt                                  # the last blocked step
    for t, mode in ((t_clear + dt, Mode.ESCAPE), (t_clear + float(PARAMS.clear_hold_s) - 0.05, Mode.ESCAPE),
                    (t_clear + float(PARAMS.clear_hold_s) + 0.05, Mode.APPROACH)):
        s1, cmd, info = step(s, seen(t=t), PARAMS)
        assert int(cmd.mode) == mode, t
        if mode == Mode.ESCAPE:
            np.testing.assert_allclose(np.asarray(info.v_p)[:3], 0.0, atol=1e-6)
    # the paper's hold knows nothing of the corridor
    assert float(PAPER.clear_hold_s) == 0.0


def test_grasp_approach_grasp_and_lift_in_closed_loop(robot, step):
    """The paper: near target -> GRASP_APPROACH (blind, base still) -> GRASPED (closed) -> lift; q integrated;
    perception ignored meanwhile."""
    params = PAPER
    dt = float(params.dt_plan)
    q = np.asarray(robot.q_home, float)
    s = init_state(robot)
    s, cmd, _ = step(s, frame(robot, d=0.6, q=q, t=0.0), params)
    assert int(cmd.mode) == Mode.APPROACH
    s, cmd, info = step(s, frame(robot, d=0.25, q=q, t=dt), params)      # |D(T, E)| = 0.15 < d_g
    assert int(cmd.mode) == Mode.GRASP_APPROACH and not bool(cmd.gripper)
    gp = np.asarray(s.grasp_point, float)
    kin = ref.forward_kinematics(q, robot)
    np.testing.assert_allclose(gp, kin.p_grip + kin.r_cam @ np.array([0, 0, 0.15]), atol=0.01)
    modes = []
    t = dt
    for _ in range(30):
        q = q + np.asarray(cmd.qdot, float) * dt
        t += dt
        # the camera now sees garbage / nothing: perception must be ignored
        s, cmd, info = step(s, frame(robot, found=bool(len(modes) % 2), d=0.3, q=q, t=t, seed=len(modes)), params)
        modes.append(int(cmd.mode))
        if int(cmd.mode) == Mode.GRASP_APPROACH:
            assert float(jnp.linalg.norm(cmd.v_base)) == 0.0
        if modes[-1] == Mode.GRASPED:
            break
    assert modes[-1] == Mode.GRASPED, modes
    assert set(modes[:-1]) <= {Mode.GRASP_APPROACH}
    assert bool(cmd.gripper)
    np.testing.assert_allclose(ref.forward_kinematics(q, robot).p_grip, gp, atol=float(params.grasp_tol))
    z0 = ref.forward_kinematics(q, robot).p_grip[2]
    z_max = z0
    for _ in range(20):                       # default P_ext: lift by 0.15 m, then home; gripper closed
        q = q + np.asarray(cmd.qdot, float) * dt
        t += dt
        s, cmd, info = step(s, frame(robot, found=True, d=0.25, q=q, t=t), params)
        assert int(cmd.mode) == Mode.GRASPED and bool(cmd.gripper)
        z_max = max(z_max, ref.forward_kinematics(q, robot).p_grip[2])
    assert bool(s.lifted)
    assert z_max > z0 + 0.15 - float(params.grasp_tol)
    home = ref.forward_kinematics(np.asarray(robot.q_home, float), robot).p_grip
    np.testing.assert_allclose(ref.forward_kinematics(q, robot).p_grip, home, atol=0.01)


TARGET_BOX = scenes.box((0.74, 0.0, 0.745), (0.05, 0.05, 0.09))
SCENES = {
    "free": [TARGET_BOX, scenes.table(0.70)],
    "posts": [TARGET_BOX, scenes.table(0.70), scenes.box((0.62, 0.06, 0.80), (0.01, 0.07, 0.25)),
              scenes.box((0.62, -0.06, 0.80), (0.01, 0.07, 0.25))],
    "gap": [TARGET_BOX, scenes.table(0.70), scenes.box((0.62, 0.1, 0.80), (0.01, 0.08, 0.5)),
            scenes.box((0.62, -0.1, 0.80), (0.01, 0.08, 0.5))],
}


def _closed_loop(robot, step, params, boxes, n, blind_after_grasp=True, reference=False, start_q=None):
    """n steps on a ray-cast scene, q and the base integrated with the JAX command; after the jaws close the
    camera sees nothing (the target is held). With ``reference`` every step is compared with the NumPy
    reference, each on its own state. Returns the list of (state, command, info, q)."""
    np_robot = _to_np(robot)
    q = np.asarray(robot.q_home if start_q is None else start_q, float)
    s, rs, t = init_state(robot), ref.init_state(), 0.0
    dt = float(params.dt_plan)
    out = []
    for k in range(n):
        held = blind_after_grasp and int(s.mode) == Mode.GRASPED
        obs = scenes.observe([] if held else boxes, q, t, np_robot, CAM, target=None if held else 0)
        got = step(s, jax.tree.map(jnp.asarray, obs), params)
        if reference:
            rs_next = ref.plan_step(rs, obs, params, np_robot)
            _compare(robot, got, rs_next, what=f"step {k}")
            rs = rs_next[0]
        s, cmd, info = got
        out.append((s, cmd, info, q.copy()))
        q = q + np.asarray(cmd.qdot, float) * dt
        boxes = scenes.shift(boxes, np.asarray(cmd.v_base, float) * dt)
        t += dt
    return out


def test_grasp_then_retreat_along_the_recorded_path(robot, step):
    """The shipped planner on a target standing on a table: APPROACH, GRASP_APPROACH, GRASPED; then (the camera
    blind) a lift by lift_height, back through the recorded waypoints newest first (each raised by the lift,
    its orientation restored), ending at the path's start."""
    params = PARAMS
    run = _closed_loop(robot, step, params, SCENES["free"], 75)
    modes = [int(c.mode) for _, c, _, _ in run]
    k_grasp = modes.index(Mode.GRASPED)
    assert Mode.APPROACH in modes[:k_grasp] and Mode.GRASP_APPROACH in modes[:k_grasp]
    assert set(modes[k_grasp:]) == {Mode.GRASPED}
    s_g = run[k_grasp][0]
    n_path = int(s_g.path_n)
    path_p, path_r = np.asarray(s_g.path_p, float)[:n_path], np.asarray(s_g.path_r, float)[:n_path]
    assert n_path >= 3
    # the path: E every path_step (each waypoint more than path_step from the one before)
    assert np.all(np.linalg.norm(np.diff(path_p, axis=0), axis=1) > float(params.path_step) - 1e-6)
    lift = float(params.lift_height) * np.array([0.0, 0.0, 1.0])
    e_at = [ref.forward_kinematics(q, robot) for _, _, _, q in run]
    k_lifted = next(k for k in range(k_grasp, len(run)) if bool(run[k][0].lifted))
    lift_point = np.asarray(s_g.grasp_point, float) + lift      # (no gap crossed: straight up)
    assert np.linalg.norm(e_at[k_lifted].p_grip - lift_point) < float(params.grasp_tol)
    assert all(e_at[k].p_grip[2] > e_at[k_grasp].p_grip[2] - 0.01 for k in range(k_grasp, k_lifted + 1))
    # the retrace: path_i counts down through the path, each waypoint (raised) reached within path_tol
    visited = []
    for k in range(k_lifted, len(run)):
        i = int(run[k][0].path_i)
        if not visited or visited[-1] != i:
            visited.append(i)
    assert visited[0] == n_path - 1 and visited[-1] == -1 and visited == sorted(visited, reverse=True)
    for i in range(n_path - 1):
        dists = [np.linalg.norm(e_at[k].p_grip - (path_p[i] + lift)) for k in range(k_lifted, len(run))]
        assert min(dists) < float(params.path_tol) + 0.01, i
    # at the end: the path's start raised by the lift, its orientation the first waypoint's
    end = e_at[-1]
    np.testing.assert_allclose(end.p_grip, path_p[0] + lift, atol=0.02)
    assert np.linalg.norm(ref.rotvec_from_mat(end.r_grip @ mat_from_rotvec(path_r[0]).T)) < 0.1


def test_the_mask_of_an_unconfirmed_target_is_no_obstacle(robot, step):
    """mask_always: a target mask over a near blob with the target not found: the shipped planner leaves its
    pixels out of the repulsion, the paper counts them (the difference: the mask's pixels in C)."""
    f = frame(robot, found=True, d=0.2)
    f = replace(f, target=replace(f.target, found=jnp.asarray(False)))
    s0 = init_state(robot)
    _, _, paper = step(s0, f, PAPER)
    _, _, shipped = step(s0, f, PARAMS)
    mask = np.asarray(f.target.mask)
    depth = np.asarray(f.depth, float)
    in_c = repulsive_terms(np.where(mask, depth, 0.0), np.zeros_like(mask), PARAMS, CAM, np.asarray(robot.e_cam)).n
    assert in_c > 10
    assert int(paper.n_obstacle_px) - int(shipped.n_obstacle_px) == in_c
    assert float(np.linalg.norm(np.asarray(paper.v_rep))) > float(np.linalg.norm(np.asarray(shipped.v_rep)))


def test_a_remembered_obstacle_still_repels_once_too_near_to_see(robot, step):
    """A block near E (in C) seen once, then too near for the camera (invalid pixels): the shipped planner's
    memory keeps repelling from it; the paper (no memory) has nothing left."""
    seen = frame(robot, obstacle=(50, 62, 22, 34, 0.18), t=1.0)
    depth = np.asarray(seen.depth).copy()
    depth[22:34, 50:62] = 0.0
    blind = replace(seen, depth=jnp.asarray(depth), t=jnp.float32(1.1))
    for params, remembered in ((PARAMS, True), (PAPER, False)):
        s, _, info0 = step(init_state(robot), seen, params)
        assert int(info0.n_obstacle_px) > 0
        _, _, info = step(s, blind, params)
        if remembered:
            assert int(info.n_obstacle_px) >= 1 and float(np.linalg.norm(np.asarray(info.v_rep))) > 1e-3
        else:
            assert int(info.n_obstacle_px) == 0 and np.array_equal(np.asarray(info.v_rep), np.zeros(3))


def test_state_out_has_the_types_of_state_in(robot):
    """The returned state can be fed back (lax.scan carry): same tree, shapes, dtypes and weak types."""
    s0 = init_state(robot)
    out = jax.eval_shape(lambda s, o: plan_step(s, o, PARAMS, robot), s0, frame(robot))
    assert jax.tree.structure(out[0]) == jax.tree.structure(s0)
    for a, b in zip(jax.tree.leaves(jax.eval_shape(lambda: s0)), jax.tree.leaves(out[0])):
        assert (a.shape, a.dtype, a.weak_type) == (b.shape, b.dtype, b.weak_type)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf, None, 1e30], ids=["nan", "inf", "-inf", "clean", "huge"])
@pytest.mark.parametrize("pname", PNAMES)
def test_one_non_finite_depth_pixel_is_flagged_and_changes_nothing_else(robot, step, bad, pname):
    """A single NaN or +-inf pixel sets ``info.sanitized`` (and is an invalid pixel like 0: the command
    equals that of the frame with 0 there); a clean frame, or one with huge finite (invalid) depths, does
    not set it."""
    params = PARAM_SETS[pname]
    obs = frame(robot, obstacle=(5, 20, 20, 40, 0.25))
    s0 = init_state(robot)
    depth = np.asarray(obs.depth).copy()
    depth[25, 10] = 0.0
    _, cmd0, info0 = step(s0, replace(obs, depth=jnp.asarray(depth)), params)
    if bad is not None:
        depth[25, 10] = bad
        if bad == 1e30:
            depth[0, :] = bad
    _, cmd, info = step(s0, replace(obs, depth=jnp.asarray(depth)), params)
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


@pytest.mark.parametrize("pname", PNAMES)
@settings(max_examples=50, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                    HealthCheck.too_slow])
@given(case=garbage())
def test_fuzzed_outputs_always_finite_and_within_limits(robot, step, pname, case):
    params = PARAM_SETS[pname]
    obs, mode, q = case
    state = replace(init_state(robot), mode=jnp.asarray(mode, jnp.int32))
    s, cmd, info = step(state, obs, params)
    _assert_sane(robot, s, cmd, info)
    # a second step from the returned state stays sane too
    s2, cmd2, info2 = step(s, obs, params)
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


def test_jit_vmap_over_16_observations_and_planner_params_equals_single_calls(robot, step):
    """One jit(vmap(plan_step)) over a batch of 16 (state, observation, PlannerParams): obs and state differ
    per item; the params alternate between the paper's and the shipped set, each with one of 4 values of
    (gamma, v_max, c_ax, dls_lambda); each item equals the single call. (One compile serves both batch axes:
    tests stay short on 2 cores.)"""
    frames, states, obs_b, st_b = _mixed_batch(robot, 16)
    vals = dict(gamma=[2.0, 4.0, 8.0, 16.0], v_max=[0.1, 0.2, 0.25, 0.4], c_ax=[0.05, 0.08, 0.1, 0.15],
                dls_lambda=[0.0, 0.02, 0.05, 0.1])
    pset = [PNAMES[(i // 4) % 2] for i in range(16)]              # every frame kind under both sets
    per_item = [replace(PARAM_SETS[pset[i]], **{k: v[(i + i // 4) % 4] for k, v in vals.items()}) for i in range(16)]
    batch = jax.tree.map(lambda *xs: jnp.asarray(np.stack([np.asarray(x, np.float32) for x in xs])), *per_item)
    batched = jax.jit(jax.vmap(lambda s, o, p: plan_step(s, o, p, robot)))
    out_b = batched(st_b, obs_b, batch)
    modes = {name: set() for name in PNAMES}
    for i in range(16):
        one = step(states[i], frames[i], per_item[i])
        modes[pset[i]].add(int(one[1].mode))
        for a, b in zip(jax.tree.leaves(one), jax.tree.leaves(out_b)):
            np.testing.assert_allclose(np.asarray(b[i]), np.asarray(a), atol=2e-5, rtol=1e-5)
    assert all(len(m) >= 3 for m in modes.values()), modes
    # the params axis matters: the same frame under the two parameter sets gives different commands
    a = step(states[1], frames[1], PAPER)[1].qdot
    b = step(states[1], frames[1], PARAMS)[1].qdot
    assert not np.allclose(np.asarray(a), np.asarray(b))


# ----------------------------------------------------------------------------- NumPy reference

def _fields(tree, prefix=""):
    """{dotted field name: NumPy array} of a (nested) dataclass."""
    if dataclasses.is_dataclass(tree):
        out = {}
        for fl in dataclasses.fields(tree):
            out.update(_fields(getattr(tree, fl.name), prefix + fl.name + "."))
        return out
    return {prefix[:-1]: np.asarray(tree)}


def _compare_states(got, want, what=""):
    """Every PlannerState field of the JAX state against the reference's (the memory on its occupied slots)."""
    g, w = _fields(got), _fields(want)
    assert set(g) == set(w), set(g) ^ set(w)
    ok = g["mem.ok"]
    np.testing.assert_array_equal(ok, w["mem.ok"], err_msg=f"{what} mem.ok")
    for k in ("mem.p", "mem.t", "mem.sup"):
        g[k], w[k] = g[k][ok], np.asarray(w[k])[ok]
    for k in g:
        a, b = g[k], np.asarray(w[k])
        assert a.shape == b.shape, (what, k)
        if np.issubdtype(a.dtype, np.floating):
            np.testing.assert_allclose(a, b.astype(float), atol=2e-4, rtol=1e-4, err_msg=f"{what} state.{k}")
        else:
            np.testing.assert_array_equal(a, b.astype(a.dtype), err_msg=f"{what} state.{k}")


def _compare(robot, got, want, atol=2e-4, what=""):
    s, cmd, info = got
    rs, rcmd, rinfo = want
    assert int(cmd.mode) == int(rcmd.mode) and bool(cmd.gripper) == bool(rcmd.gripper), what
    np.testing.assert_allclose(np.asarray(info.v_att), rinfo.v_att, atol=atol, err_msg=what)
    np.testing.assert_allclose(np.asarray(info.v_rep), rinfo.v_rep, atol=atol, err_msg=what)
    np.testing.assert_allclose(np.asarray(info.v_p), rinfo.v_p, atol=atol, err_msg=what)
    np.testing.assert_allclose(float(info.d_min), rinfo.d_min, atol=atol, err_msg=what)
    assert int(info.n_obstacle_px) == int(rinfo.n_obstacle_px), what
    assert bool(info.local_minimum) == bool(rinfo.local_minimum), what
    assert int(info.escape_action) == int(rinfo.escape_action), what
    assert bool(info.sanitized) == bool(rinfo.sanitized), what
    if int(info.escape_action) == EscapeAction.ROTATE:     # (the coarse labelling vs the reference's exact one)
        assert abs(float(info.phi_gap) - rinfo.phi_gap) < 0.03, what
        assert float(info.w_gap) == pytest.approx(rinfo.w_gap, rel=0.05), what
    np.testing.assert_allclose(float(info.manipulability), rinfo.manipulability, rtol=2e-3, atol=1e-6)
    np.testing.assert_allclose(np.asarray(cmd.qdot), rcmd.qdot, atol=5e-3, err_msg=what)
    np.testing.assert_allclose(np.asarray(cmd.wheels), rcmd.wheels, atol=1e-2, err_msg=what)
    np.testing.assert_allclose(np.asarray(cmd.v_base), rcmd.v_base, atol=atol, err_msg=what)
    _compare_states(s, rs, what)


def _constructed_cases(robot):
    far_q = np.asarray(robot.q_home, float) + np.array([0.3, 0.4, 0.35, -0.6, 0.2, 0.1])
    return {
        "search_home": [frame(robot, found=False, q=far_q)],
        "approach_obstacle": [frame(robot, uv=(48.0, 26.0), d=0.45, obstacle=(12, 30, 18, 42, 0.21), t=1.0),
                              frame(robot, uv=(47.0, 27.0), d=0.44, obstacle=(16, 34, 18, 42, 0.2), t=1.25)],
        "escape_wall": [frame(robot, d=0.6, t=1.0), frame(robot, d=0.6, wall=True, t=1.25),
                        frame(robot, d=0.6, t=1.35)],
        "grasp_approach": [frame(robot, d=0.25, uv=(42.0, 31.0)), frame(robot, d=0.18, uv=(42.0, 31.0), t=1.1)],
        "lost_with_p_ext": [frame(robot, t=1.0), frame(robot, found=False, t=1.25,
                                                       p_ext=[0.5, 0.1, 0.9, 0.0, 1.0, 0.0])],
        "garbage": [frame(robot, t=1.0), Observation(**{**frame(robot, t=1.25).__dict__,
                                                       "depth": jnp.full((H, W), jnp.nan, F32).at[:, :40].set(0.2),
                                                       "q": jnp.asarray(robot.q_home).at[2].set(jnp.nan)})],
    }


@pytest.mark.parametrize("pname", PNAMES)
def test_equals_numpy_reference_on_constructed_observations(robot, step, pname):
    """Short sequences of constructed frames: every command, info and state field against the reference."""
    params = PARAM_SETS[pname]
    np_robot = _to_np(robot)
    for name, seq in _constructed_cases(robot).items():
        s, rs = init_state(robot), ref.init_state()
        for k, f in enumerate(seq):
            got = step(s, f, params)
            want = ref.plan_step(rs, _to_np(f), params, np_robot)
            _compare(robot, got, want, what=f"{name} {k}")
            s, rs = got[0], want[0]
        if name == "escape_wall":
            assert int(got[1].mode) == Mode.ESCAPE
        if name == "approach_obstacle":
            assert int(got[2].n_obstacle_px) > 0


@pytest.mark.parametrize("pname", PNAMES)
@pytest.mark.parametrize("scene, n", [("free", 30), ("posts", 12), ("gap", 12)])
def test_equals_numpy_reference_in_closed_loop(robot, step, pname, scene, n):
    """Ray-cast scenes with q and the base integrated: a free approach (through the grasp and the lift with
    the shipped planner), two posts before the target (escapes), a gap between two bars (ROTATE with the
    shipped planner); each step against the reference, each on its own state."""
    run = _closed_loop(robot, step, PARAM_SETS[pname], SCENES[scene], n, reference=True)
    modes = [int(c.mode) for _, c, _, _ in run]
    actions = [int(i.escape_action) for _, _, i, _ in run]
    if scene == "free" and pname == "default":
        assert Mode.GRASP_APPROACH in modes and Mode.GRASPED in modes
    if scene != "free":
        assert Mode.ESCAPE in modes
    if scene == "gap" and pname == "default":
        assert EscapeAction.ROTATE in actions


@pytest.mark.slow
@pytest.mark.parametrize("pname", PNAMES)
def test_equals_numpy_reference_at_320x240(robot, pname):
    """The benchmark's resolution (one test at 320x240)."""
    import sys
    from pathlib import Path
    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
    from bench_plan_step import make_case
    params = PARAM_SETS[pname]
    f = jax.jit(lambda s, o, p: plan_step(s, o, p, robot))
    for case in ("approach", "escape"):
        cam, s, obs = make_case(case, 320, 240, robot)
        got = f(s, obs, params)
        want = ref.plan_step(ref.init_state(), _to_np(obs), params, _to_np(robot))
        _compare(robot, got, want, what=case)
