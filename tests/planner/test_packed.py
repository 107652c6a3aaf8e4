"""ariojax.planner.packed: the robot's single-step call (configuration bound, I/O packed) gives what
``jax.jit(plan_step)`` gives, and the NumPy reference; packing round-trips; bad shapes are named.

Oracles: ``jax.jit(plan_step)`` on the same inputs (the contract being repackaged), the NumPy reference
``ariojax.reference.step.plan_step``, and the trees themselves (round trips are exact).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ariojax.params import PlannerParams, camera_params, replace
from ariojax.planner import init_state, plan_step
from ariojax.planner import packed as pk
from ariojax.planner.types import Mode
from ariojax.reference import step as ref
from ariojax.robot import load_robot_params

from test_step import frame  # tests/planner is on sys.path (pytest rootdir-relative import)

CAM = camera_params(80, 60)
PARAMS = PlannerParams()


@pytest.fixture(scope="module")
def robot():
    return load_robot_params()


@pytest.fixture(scope="module")
def single(robot):
    return pk.single_step(PARAMS, robot, CAM)


@pytest.fixture(scope="module")
def jitted(robot):
    """jax.jit(plan_step), params as arguments and the camera from the depth's shape (= CAM): the very
    program test_step.py compiles, so JAX's persistent cache compiles it once for both modules."""
    step = jax.jit(lambda s, o, p: plan_step(s, o, p, robot))
    return lambda s, o: step(s, o, PARAMS)


def _np(tree):
    return jax.tree.map(np.asarray, tree)


def _assert_trees_close(got, want, atol=1e-5):
    assert jax.tree.structure(got) == jax.tree.structure(want)
    for g, w in zip(jax.tree.leaves(got), jax.tree.leaves(want)):
        g, w = np.asarray(g), np.asarray(w)
        assert g.shape == w.shape and g.dtype == w.dtype
        if np.issubdtype(w.dtype, np.floating):
            np.testing.assert_allclose(g, w, rtol=1e-5, atol=atol)
        else:
            np.testing.assert_array_equal(g, w)


def test_pack_unpack_round_trips_exactly(robot, jitted):
    """init_state and a plan_step result: unpack(pack(x)) == x bit for bit; the jnp packing inside jit
    gives the same arrays as the host packing; NumPy views come back, no copies."""
    s, cmd, info = jitted(init_state(robot), frame(robot))
    for tree in (init_state(robot), (s, cmd, info)):
        lay = pk.layout_of(tree)
        host = pk.pack_np(tree, lay)
        assert [a.dtype for a in host] == list(lay.dtypes) and [a.size for a in host] == list(lay.sizes)
        back = pk.unpack(host, lay)
        assert jax.tree.structure(back) == jax.tree.structure(tree)
        for b, x in zip(jax.tree.leaves(back), jax.tree.leaves(tree)):
            np.testing.assert_array_equal(np.asarray(b), np.asarray(x))
            assert np.asarray(b).dtype == np.asarray(x).dtype
        inside = jax.jit(lambda t: pk.pack_jnp(t, lay))(tree)
        for a, b in zip(inside, host):
            np.testing.assert_array_equal(np.asarray(a), b)
        one_d = [b for b in jax.tree.leaves(back) if np.ndim(b) == 1]
        assert all(np.shares_memory(b, host[0]) or any(np.shares_memory(b, h) for h in host) for b in one_d)


def test_a_skipped_leaf_is_passed_through(robot):
    obs = _np(frame(robot))
    lay = pk.layout_of(obs, skip=("depth", "target.mask"))
    assert "depth" in lay.names and lay.slots[lay.names.index("depth")] is None
    host = pk.pack_np(obs, lay)
    assert sum(lay.sizes) == sum(np.size(x) for x in jax.tree.leaves(obs)) - 2 * CAM.width * CAM.height
    back = pk.unpack(host, lay, (obs.depth, obs.target.mask))
    assert back.depth is obs.depth and back.target.mask is obs.target.mask
    np.testing.assert_array_equal(back.q, obs.q)


def test_single_step_equals_jit_plan_step_over_a_closed_loop_episode(robot, single, jitted):
    """Six frames (target found with an obstacle, then lost, a wall ahead, NaN depth pixels, found
    again), each path threading its own state: the same states, commands and infos; NumPy leaves."""
    rng = np.random.default_rng(3)
    obs_list = [frame(robot, obstacle=(5, 20, 20, 40, 0.25), t=0.25), frame(robot, found=False, t=0.5),
                frame(robot, wall=True, t=0.75), frame(robot, t=1.0), frame(robot, t=1.25),
                frame(robot, obstacle=(50, 70, 10, 30, 0.3), t=1.5)]
    depth = np.asarray(obs_list[3].depth).copy()
    depth[rng.random(depth.shape) < 0.05] = np.nan
    obs_list[3] = replace(obs_list[3], depth=jnp.asarray(depth))
    s_j, s_p = init_state(robot), init_state(robot)
    modes, flags = [], []
    for obs in obs_list:
        s_j, c_j, i_j = jitted(s_j, obs)
        s_p, c_p, i_p = single(s_p, _np(obs))
        _assert_trees_close((s_p, c_p, i_p), (s_j, c_j, i_j))
        assert all(isinstance(x, (np.ndarray, np.generic)) for x in jax.tree.leaves((s_p, c_p, i_p)))
        modes.append(int(c_p.mode))
        flags.append(bool(i_p.sanitized))
    assert Mode.SEARCH in modes and Mode.APPROACH in modes
    assert flags == [False, False, False, True, False, False]


def test_a_state_not_returned_by_the_step_is_packed_afresh(robot, single, jitted):
    """The step reuses the packed arrays only of the state it returned last: an edited state (or one from
    elsewhere) must be used as given."""
    obs = _np(frame(robot, obstacle=(5, 20, 20, 40, 0.25)))
    s1, _, _ = single(init_state(robot), obs)
    edited = replace(s1, mode=np.int32(Mode.GRASPED), lifted=np.bool_(True))
    _assert_trees_close(single(edited, obs), jitted(edited, obs))
    _assert_trees_close(single(s1, obs), jitted(s1, obs))


def test_single_step_equals_the_numpy_reference(robot, single):
    obs = _np(frame(robot, obstacle=(5, 20, 20, 40, 0.25)))
    s0 = _np(init_state(robot))
    _, cmd, info = single(s0, obs)
    _, rcmd, rinfo = ref.plan_step(s0, obs, PARAMS, _np(robot), CAM)
    np.testing.assert_allclose(cmd.qdot, rcmd.qdot, rtol=1e-3, atol=2e-4)
    np.testing.assert_allclose(info.v_rep, rinfo.v_rep, rtol=1e-3, atol=2e-4)
    assert int(cmd.mode) == int(rcmd.mode)


def test_inputs_of_other_dtypes_are_cast_and_compile_once(robot, single):
    obs = _np(frame(robot))
    loose = replace(obs, depth=np.asarray(obs.depth, np.float64), q=[float(x) for x in obs.q], t=1.0,
                    target=replace(obs.target, found=True, d=0.6))
    a = single(init_state(robot), obs)
    b = single(init_state(robot), loose)
    _assert_trees_close(b, a, atol=1e-6)
    assert single.jitted._cache_size() == 1


@pytest.mark.parametrize("field, bad, name", [
    ("depth", np.zeros((59, 80), np.float32), "obs.depth"),
    ("q", np.zeros(5, np.float32), "obs.q"),
    ("mask", np.zeros((60, 81), bool), "obs.target.mask"),
    ("uv", np.zeros(3, np.float32), "obs.target.uv"),
])
def test_a_wrong_shape_is_a_value_error_naming_the_field(robot, single, field, bad, name):
    obs = _np(frame(robot))
    if field in ("mask", "uv"):
        obs = replace(obs, target=replace(obs.target, **{field: bad}))
    else:
        obs = replace(obs, **{field: bad})
    with pytest.raises(ValueError, match=name.replace(".", r"\.") + ":"):
        single(init_state(robot), obs)


def test_a_missing_field_or_a_foreign_tree_is_a_value_error(robot, single):
    obs = replace(_np(frame(robot)), p_ext=None)
    with pytest.raises(ValueError, match=r"^obs\.p_ext: expected shape \(6,\), got \(\)"):
        single(init_state(robot), obs)
    with pytest.raises(ValueError, match=r"^state: not of the structure"):
        single({"mode": 0}, _np(frame(robot)))


def test_a_wrong_state_shape_is_named(robot, single):
    s = init_state(robot)
    s = replace(s, att=replace(s.att, s_att=np.zeros(5, np.float32)))
    with pytest.raises(ValueError, match=r"state\.att\.s_att:"):
        single(s, _np(frame(robot)))
