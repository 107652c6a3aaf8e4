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


def _touching_c(world):
    """MuJoCo C data with obstacle 0 (a 5 cm box) centred on the gripper site: it penetrates the gripper."""
    m = world.mj_model
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    d.mocap_pos[world.obstacle_mocap[0]] = d.site_xpos[world.index.grip_site]
    return d


def _mjx_contacts(world):
    """(penetrating (geom1, geom2) pairs, qacc) of MJX's mj_forward on the touching scene."""
    pos = jax.numpy.asarray(_touching_c(world).mocap_pos, jax.numpy.float32)
    d = jax.jit(mjx.forward)(world.model, mjx.make_data(world.model).replace(mocap_pos=pos))
    c = d._impl.contact
    pen = np.asarray(c.dist) < 0
    return {(int(a), int(b)) for a, b in zip(np.asarray(c.geom1)[pen], np.asarray(c.geom2)[pen])}, np.asarray(d.qacc)


def test_max_geom_pairs_limits_the_contacts_and_keeps_a_penetrating_one():
    full, lean = build_world(SceneSpec()), build_world(SceneSpec(max_geom_pairs=2))
    # the numeric MJX's broad phase reads, and fewer candidate contacts than with every pair
    i = mujoco.mj_name2id(lean.mj_model, mujoco.mjtObj.mjOBJ_NUMERIC, "max_geom_pairs")
    assert i >= 0 and lean.mj_model.numeric_data[lean.mj_model.numeric_adr[i]] == 2.0
    assert mujoco.mj_name2id(full.mj_model, mujoco.mjtObj.mjOBJ_NUMERIC, "max_geom_pairs") == -1
    assert 0 < lean.data0._impl.contact.dist.shape[0] < full.data0._impl.contact.dist.shape[0]
    # every pair, by MuJoCo C (the oracle): the box touches both fingers
    d = _touching_c(full)
    mujoco.mj_forward(full.mj_model, d)
    c = d.contact
    every = {(int(c.geom1[k]), int(c.geom2[k])) for k in range(d.ncon) if c.dist[k] < 0}
    assert len(every) == 2 and all(full.obstacle_geoms[0] in p for p in every)
    # k = 2 keeps both penetrating pairs and gives MuJoCo's response
    pairs, qacc = _mjx_contacts(lean)
    assert pairs == every
    np.testing.assert_allclose(qacc, d.qacc, rtol=1e-4, atol=1e-3)


@pytest.mark.slow  # one more MJX compile (~25 s on CI); it documents a limit, the test above the feature
def test_max_geom_pairs_one_drops_a_finger_contact():
    """The limit is not exact by construction: with k = 1 one finger's contact is dropped."""
    full = build_world(SceneSpec())
    d = _touching_c(full)
    mujoco.mj_forward(full.mj_model, d)
    c = d.contact
    every = {(int(c.geom1[k]), int(c.geom2[k])) for k in range(d.ncon) if c.dist[k] < 0}
    pairs1, qacc1 = _mjx_contacts(build_world(SceneSpec(max_geom_pairs=1)))
    assert len(pairs1) == 1 and pairs1 < every
    assert not np.allclose(qacc1, d.qacc, rtol=1e-4, atol=1e-3)
