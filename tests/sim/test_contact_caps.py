"""The MJX contact caps against MuJoCo C, and the check of what they may drop (ariojax.sim.contact_caps)."""

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from ariojax.sim import contact_caps
from ariojax.sim.scene import SceneSpec, build_world


def _touching_c(world):
    """MuJoCo C data with obstacle 0 (a 5 cm box) centred on the gripper site: it penetrates the gripper."""
    m = world.mj_model
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    d.mocap_pos[world.obstacle_mocap[0]] = d.site_xpos[world.index.grip_site]
    mujoco.mj_forward(m, d)
    return d


def _penetrating_c(d):
    c = d.contact
    return {(int(c.geom1[k]), int(c.geom2[k])) for k in range(d.ncon) if c.dist[k] < 0}


def _mjx_forward(world):
    """MJX's mj_forward on the touching scene (mocap poses from MuJoCo C)."""
    pos = jnp.asarray(_touching_c(world).mocap_pos, jnp.float32)
    return jax.jit(mjx.forward)(world.model, mjx.make_data(world.model).replace(mocap_pos=pos))


def _pairs(d):
    c = d._impl.contact
    pen = np.asarray(c.dist) < 0
    return {(int(a), int(b)) for a, b in zip(np.asarray(c.geom1)[pen], np.asarray(c.geom2)[pen])}


def _aabb_half_np(m, d_c, g):
    """World-axis half extents of geom g from MuJoCo C's pose (box, capsule, sphere)."""
    r, size = d_c.geom_xmat[g].reshape(3, 3), m.geom_size[g]
    if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX:
        return np.abs(r) @ size
    if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE:
        return np.abs(r[:, 2]) * size[1] + size[0]
    return np.full(3, size[0])


def _dropped_touching_np(world, d_c, k):
    """NumPy oracle: per group MJX culls at k, the pairs whose world boxes overlap but whose
    bounding-sphere gap ranks k or later (MJX keeps the k least gaps)."""
    m = world.mj_model
    out = []
    for _, g in contact_caps.capped_groups(m, k):
        gap = (np.linalg.norm(d_c.geom_xpos[g[:, 1]] - d_c.geom_xpos[g[:, 0]], axis=-1)
               - m.geom_rbound[g[:, 0]] - m.geom_rbound[g[:, 1]])
        rank = np.argsort(np.argsort(gap, kind="stable"), kind="stable")
        for (a, b), r in zip(g, rank):
            box = np.all(np.abs(d_c.geom_xpos[b] - d_c.geom_xpos[a])
                         <= _aabb_half_np(m, d_c, a) + _aabb_half_np(m, d_c, b))
            if box and r >= k:
                out.append((int(a), int(b)))
    return out


@pytest.mark.slow  # two more MJX models compiled; the cap check's own cases below stay in the default run
def test_capped_step_keeps_every_penetrating_contact_and_is_not_flagged():
    """k = 3 pairs a group and K = 16 solver rows: MuJoCo C's (uncapped) penetrating pairs and
    acceleration, and the check finds nothing the caps could have dropped."""
    world = build_world(SceneSpec(max_geom_pairs=3, max_contact_points=16))
    full = build_world(SceneSpec())
    d_c = _touching_c(full)
    every = _penetrating_c(d_c)
    assert len(every) == 2 and all(full.obstacle_geoms[0] in p for p in every)   # the box touches both fingers
    n_pen = int(np.sum(d_c.contact.dist[:d_c.ncon] < 0))
    assert 2 < n_pen < 16
    d = _mjx_forward(world)
    assert d._impl.contact.dist.shape == (16,)
    assert _pairs(d) == every and int(np.sum(np.asarray(d._impl.contact.dist) < 0)) == n_pen
    np.testing.assert_allclose(np.asarray(d.qacc), d_c.qacc, rtol=1e-4, atol=1e-3)
    assert not _dropped_touching_np(world, d_c, 3)
    assert not bool(contact_caps.cap_check(world.mj_model)(world.model, d))


def test_pair_cap_is_flagged_when_a_pair_that_can_touch_is_culled():
    """The box at the gripper: the palm's, both fingers' and the wrist's bounding spheres overlap it, but
    only the fingers' world boxes do (MuJoCo C: the fingers are the two pairs that touch), and they are
    the two nearest by sphere. A cap of 1 culls one that can touch and is flagged; 2 or more is not (the
    NumPy oracle ranks and boxes from MuJoCo C's poses)."""
    full = build_world(SceneSpec())
    d_c = _touching_c(full)
    d = full.data0.replace(geom_xpos=jnp.asarray(d_c.geom_xpos, jnp.float32),
                           geom_xmat=jnp.asarray(d_c.geom_xmat.reshape(-1, 3, 3), jnp.float32))
    flags = {}
    for k in (1, 2, 3, 4):
        world = build_world(SceneSpec(max_geom_pairs=k))
        flags[k] = bool(contact_caps.cap_check(world.mj_model)(world.model, d))
        assert flags[k] == bool(_dropped_touching_np(world, d_c, k)), k
    assert flags == {1: True, 2: False, 3: False, 4: False}


def test_pair_cap_ignores_a_big_bounding_sphere_that_cannot_touch():
    """A table top 10 cm below the gripper: its bounding sphere overlaps five robot boxes' (they rank
    first by sphere gap), its box none of them. The touching fingers rank 6th and 7th, so a cap of 6
    or less culls a pair that can touch (flagged), 7 keeps both (not flagged): the big sphere costs
    slots, not false flags."""
    full = build_world(SceneSpec())
    m = full.mj_model
    d_c = _touching_c(full)
    table = full.table_geom
    grip = d_c.site_xpos[full.index.grip_site]
    d_c.mocap_pos[full.table_mocap] = grip + np.array([0.0, 0.0, -0.45])   # top 10 cm below the gripper
    m.geom_size[table] = [0.3, 0.4, 0.35]
    m.geom_rbound[table] = np.linalg.norm(m.geom_size[table])
    mujoco.mj_forward(m, d_c)
    assert not any(table in p for p in _penetrating_c(d_c))
    d = full.data0.replace(geom_xpos=jnp.asarray(d_c.geom_xpos, jnp.float32),
                           geom_xmat=jnp.asarray(d_c.geom_xmat.reshape(-1, 3, 3), jnp.float32))
    model = full.model.tree_replace({"geom_size": jnp.asarray(m.geom_size, jnp.float32),
                                     "geom_rbound": jnp.asarray(m.geom_rbound, jnp.float32)})
    flags = {}
    for k in (2, 6, 7):
        world = build_world(SceneSpec(max_geom_pairs=k))
        flags[k] = bool(contact_caps.cap_check(world.mj_model)(model, d))
        assert flags[k] == bool(_dropped_touching_np(dataclasses.replace(world, mj_model=m), d_c, k)), k
    assert flags == {2: True, 6: True, 7: False}
def test_point_cap_is_flagged_when_every_kept_contact_is_active():
    """K kept contacts, all penetrating: a dropped one may have been active too. One inactive among
    them (the least-distance K): none dropped was active."""
    world = build_world(SceneSpec(max_contact_points=8))
    check = contact_caps.cap_check(world.mj_model)
    d0 = world.data0
    assert d0._impl.contact.dist.shape == (8,)
    deep = d0.tree_replace({"_impl.contact.dist": jnp.full(8, -0.01, jnp.float32)})
    assert bool(check(world.model, deep))
    one_free = d0.tree_replace({"_impl.contact.dist": jnp.full(8, -0.01, jnp.float32).at[7].set(0.02)})
    assert not bool(check(world.model, one_free))


def test_uncapped_model_is_never_flagged():
    world = build_world(SceneSpec())
    assert not contact_caps.has_caps(world.mj_model)
    d = world.data0.replace(geom_xpos=jnp.zeros_like(world.data0.geom_xpos))   # every sphere overlaps
    assert not bool(contact_caps.cap_check(world.mj_model)(world.model, d))


def test_point_cap_needs_one_condim():
    m = build_world(SceneSpec(max_contact_points=8)).mj_model
    g = int(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "finger_left"))
    m.geom_condim[g], m.geom_priority[g] = 3, 2   # its contacts: condim 3; the others' stay 1
    with pytest.raises(ValueError, match="more than one contact condim"):
        contact_caps.cap_check(m)


@pytest.mark.slow  # one more MJX compile (~25 s on CI); it documents a limit, the test above the feature
def test_pair_cap_of_one_drops_a_finger_contact():
    """Why the check exists: with k = 1 one finger's contact is dropped and the response differs."""
    full = build_world(SceneSpec())
    d_c = _touching_c(full)
    pairs1 = _pairs(_mjx_forward(build_world(SceneSpec(max_geom_pairs=1))))
    d1 = _mjx_forward(build_world(SceneSpec(max_geom_pairs=1)))
    assert len(pairs1) == 1 and pairs1 < _penetrating_c(d_c)
    assert not np.allclose(np.asarray(d1.qacc), d_c.qacc, rtol=1e-4, atol=1e-3)
