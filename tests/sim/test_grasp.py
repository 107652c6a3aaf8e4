"""The geometric grasp region and attachment (ariojax/sim/grasp.py), hand-constructed cases."""

import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from ariojax.jmath import quat_to_mat
from ariojax.sim.grasp import carried_pose, grasp_region, in_grasp_region, relative_pose
from ariojax.sim.scene import SceneSpec, build_world


@pytest.fixture(scope="module")
def region():
    w = build_world(SceneSpec(obstacle_shapes=()))
    m, idx = w.mj_model, w.index
    fingers = [g for g in idx.gripper_geoms if m.geom(int(g)).name.startswith("finger_")]
    return grasp_region(m, w.grip_body, fingers, idx.finger_qpos)


def test_region_is_the_fingers_extent(region):
    # ario.xml: finger links at x = 0.045, finger boxes centred 0.035 further, half length 0.035, half height 0.012
    assert region.x_lo == pytest.approx(0.045) and region.x_hi == pytest.approx(0.115)
    assert region.z_lo == pytest.approx(-0.012) and region.z_hi == pytest.approx(0.012)
    assert region.open_max == pytest.approx(0.04)


def _inside(region, t_pos, shape="capsule", size=(0.03, 0.05, 0.0), t_rot=np.eye(3), opening=0.04):
    f = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
    return bool(in_grasp_region(region, f([0, 0, 0]), f(np.eye(3)), shape, f(size), f(t_pos), f(t_rot),
                                f(opening)))


def test_grasp_region_cases(region):
    # upright bottle (capsule along z) with its axis at x = 0.10 between the open jaws: inside
    assert _inside(region, [0.10, 0.0, 0.0])
    # bottle surface just reaching the fingertips (axis at x_hi + r - 1 mm): inside; 1 mm beyond: outside
    assert _inside(region, [0.115 + 0.03 - 0.001, 0.0, 0.0])
    assert not _inside(region, [0.115 + 0.03 + 0.001, 0.0, 0.0])
    # beside the jaws (centre outside the jaw slab): outside
    assert not _inside(region, [0.10, 0.045, 0.0])
    # too wide for the opening (r = 0.03 > opening 0.02): outside
    assert not _inside(region, [0.10, 0.0, 0.0], opening=0.02)
    # lying bottle across the jaws (axis along y): half width 0.08 > 0.04: outside
    lying = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], float)   # local z -> world y
    assert not _inside(region, [0.10, 0.0, 0.0], t_rot=lying)
    # bottle centre below the fingers but its body crossing the pinch area: inside
    assert _inside(region, [0.10, 0.0, -0.06])
    # ... entirely below (top cap under z_lo): outside
    assert not _inside(region, [0.10, 0.0, -0.012 - 0.08 - 0.001])
    # a small box between the jaws
    assert _inside(region, [0.08, 0.01, 0.0], shape="box", size=(0.02, 0.02, 0.02))


def test_carried_pose_inverts_relative_pose():
    rng = np.random.default_rng(0)
    for _ in range(5):
        qg, qt = rng.normal(size=4), rng.normal(size=4)
        qg, qt = qg / np.linalg.norm(qg), qt / np.linalg.norm(qt)
        pg, pt = rng.normal(size=3), rng.normal(size=3)
        rg = quat_to_mat(jnp.asarray(qg, jnp.float32))
        want = np.zeros(9)
        mujoco.mju_quat2Mat(want, qg)
        np.testing.assert_allclose(rg, want.reshape(3, 3), atol=1e-6)
        rp, rq = relative_pose(jnp.asarray(pg), rg, jnp.asarray(qg), jnp.asarray(pt), jnp.asarray(qt))
        p, q = carried_pose(jnp.asarray(pg), rg, jnp.asarray(qg), rp, rq)
        np.testing.assert_allclose(p, pt, atol=1e-5)
        np.testing.assert_allclose(np.abs(np.dot(q, qt)), 1.0, atol=1e-5)
