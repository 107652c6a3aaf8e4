"""Signed distances and support widths (ariojax/sim/geometry.py) against MuJoCo C's mj_geomDistance."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from ariojax.sim.geometry import sdf_world, support_halfwidth, surface_samples

PROBE_R = 0.002
XML = """
<mujoco><worldbody>
  <body name="obj" mocap="true"><geom name="obj" type="{shape}" size="{size}"/></body>
  <body name="probe" mocap="true"><geom name="probe" type="sphere" size="{r}"/></body>
</worldbody></mujoco>"""
SIZES = {"box": (0.05, 0.08, 0.03), "capsule": (0.03, 0.06, 0.0), "sphere": (0.04, 0.0, 0.0)}


def _rand_quat(rng):
    q = rng.normal(size=4)
    return q / np.linalg.norm(q)


@pytest.mark.parametrize("shape", ["box", "capsule", "sphere"])
def test_sdf_matches_mj_geomDistance(shape):
    size = SIZES[shape]
    m = mujoco.MjModel.from_xml_string(XML.format(shape=shape, size=" ".join(map(str, size)), r=PROBE_R))
    d = mujoco.MjData(m)
    rng = np.random.default_rng(0)
    f = jax.jit(lambda pos, rot, pts: sdf_world(shape, jnp.asarray(size, jnp.float32), pos, rot, pts))
    for _ in range(5):
        pos, q = rng.uniform(-0.2, 0.2, 3), _rand_quat(rng)
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, q)
        pts = pos + rng.uniform(-0.12, 0.12, (40, 3))
        d.mocap_pos[0], d.mocap_quat[0] = pos, q
        want = []
        for p in pts:
            d.mocap_pos[1] = p
            mujoco.mj_kinematics(m, d)
            want.append(mujoco.mj_geomDistance(m, d, 0, 1, 10.0, None) + PROBE_R)
        got = f(jnp.asarray(pos, jnp.float32), jnp.asarray(rot.reshape(3, 3), jnp.float32),
                jnp.asarray(pts, jnp.float32))
        np.testing.assert_allclose(got, want, atol=2e-5)


@pytest.mark.parametrize("shape", ["box", "capsule", "sphere"])
def test_support_halfwidth_is_the_extent_along_the_direction(shape):
    size = np.asarray(SIZES[shape])
    rng = np.random.default_rng(1)
    q = _rand_quat(rng)
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, q)
    rot = rot.reshape(3, 3)
    # brute force: many points on the surface, max projection onto the direction
    u = rng.normal(size=(20000, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    if shape == "box":
        local = np.sign(u) * size  # corners are the support points of a box
    elif shape == "capsule":
        local = u * size[0] + np.stack([0 * u[:, 0], 0 * u[:, 0], np.sign(u[:, 2]) * size[1]], 1)
    else:
        local = u * size[0]
    for _ in range(5):
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        brute = np.max((local @ rot.T) @ direction)
        got = float(support_halfwidth(shape, jnp.asarray(size, jnp.float32), jnp.asarray(rot, jnp.float32),
                                      jnp.asarray(direction, jnp.float32)))
        assert got == pytest.approx(brute, abs=2e-3 * size.max())
        assert got >= brute - 1e-6


def test_surface_samples_lie_on_the_box_surface():
    pts, rad = surface_samples("box", (0.01, 0.02, 0.03), n=5)
    assert pts.shape == (98, 3) and np.all(rad == 0)
    q = np.abs(pts) / np.array([0.01, 0.02, 0.03])
    assert np.allclose(q.max(axis=1), 1.0)
