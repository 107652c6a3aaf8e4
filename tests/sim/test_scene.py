"""The scene model: SceneSpec checks and the optional MJX broad-phase limit (max_geom_pairs)."""

import jax
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from ariojax.sim.scene import SceneSpec, build_world


@pytest.mark.parametrize("bad", [-1, 1.5, True, "8"])
def test_max_geom_pairs_must_be_a_non_negative_integer(bad):
    with pytest.raises(ValueError, match="SceneSpec.max_geom_pairs"):
        SceneSpec(max_geom_pairs=bad)


def _touching(world):
    """MJX data with obstacle 0 (a 5 cm box) centred on the gripper site: it penetrates the gripper."""
    m = world.mj_model
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    pos = np.array(d.mocap_pos)
    pos[world.obstacle_mocap[0]] = d.site_xpos[world.index.grip_site]
    return mjx.make_data(world.model).replace(mocap_pos=jax.numpy.asarray(pos, jax.numpy.float32))


def test_max_geom_pairs_limits_the_contacts_and_keeps_a_penetrating_one():
    full, lean = build_world(SceneSpec()), build_world(SceneSpec(max_geom_pairs=2))
    # the numeric MJX's broad phase reads, and fewer candidate contacts than with every pair
    i = mujoco.mj_name2id(lean.mj_model, mujoco.mjtObj.mjOBJ_NUMERIC, "max_geom_pairs")
    assert i >= 0 and lean.mj_model.numeric_data[lean.mj_model.numeric_adr[i]] == 2.0
    assert mujoco.mj_name2id(full.mj_model, mujoco.mjtObj.mjOBJ_NUMERIC, "max_geom_pairs") == -1
    n_full = full.data0._impl.contact.dist.shape[0]
    n_lean = lean.data0._impl.contact.dist.shape[0]
    assert 0 < n_lean < n_full
    # the box pressed into the gripper is among the nearest pairs: both models see the same
    # penetrating gripper-obstacle contacts and the same constraint response
    fwd = jax.jit(mjx.forward)
    out = {}
    for name, w in (("full", full), ("lean", lean)):
        d = fwd(w.model, _touching(w))
        c = d._impl.contact
        pen = np.asarray(c.dist) < 0
        obstacle = np.asarray(c.geom2)[pen] == w.obstacle_geoms[0]
        pairs = {(int(a), int(b)) for a, b in zip(np.asarray(c.geom1)[pen], np.asarray(c.geom2)[pen])}
        out[name] = (pairs, int(obstacle.sum()), np.asarray(d.qacc))
    assert out["full"][1] > 0, "the test scene must press the obstacle into the robot"
    assert out["full"][0] == out["lean"][0]
    np.testing.assert_allclose(out["lean"][2], out["full"][2], rtol=1e-4, atol=1e-4)
    # the limit is not exact by construction: with k = 1 the box touches both fingers (two box-box
    # pairs) and one of them is dropped
    one = build_world(SceneSpec(max_geom_pairs=1))
    c = fwd(one.model, _touching(one))._impl.contact
    pen = np.asarray(c.dist) < 0
    pairs = {(int(a), int(b)) for a, b in zip(np.asarray(c.geom1)[pen], np.asarray(c.geom2)[pen])}
    assert len(pairs) == len(out["full"][0]) - 1
