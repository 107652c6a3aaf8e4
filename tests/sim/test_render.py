"""Wrist-camera rendering (ariojax/sim/render.py) against MuJoCo C's mj_ray and mj_multiRay.

Scene sizes go in through ``scene_model`` (batched geom fields); the MuJoCo C oracle gets them
independently, compiled into the MJCF (``_compiled_scene``, MjSpec) for mj_multiRay, and written into a
copy of the model for mj_ray. The C simulator's model (``scene_mj_model``: the same writer, bounding
volumes refitted) casts the compiled model's rays. Ray directions for the oracle are derived here from
MuJoCo's camera frame (x right, y up, looking along -z), not from the renderer's optical-frame code.
"""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from ariojax.robot import load_camera_params
from ariojax.sim.paths import PathKind, make_path
from ariojax.sim.render import BACKGROUND_RGB, render
from ariojax.sim.scene import (SceneSpec, build_world, compose_spec, make_body, make_scene, scene_bodies,
                               scene_mj_model, scene_model, stack_scenes)
from ariojax.sim.validate import host_model

W, H = 40, 30
GROUPS = np.array([1, 1, 0, 1, 1, 1], np.uint8)
NEAR = 3.0  # m: 1e-4 m agreement below this depth (float32 MJX vs float64 C: 1e-5 relative far away)


@pytest.fixture(scope="module")
def world():
    return build_world(SceneSpec(target_shape="capsule", obstacle_shapes=("box", "capsule", "sphere")))


@pytest.fixture(scope="module")
def camera():
    return load_camera_params(width=W, height=H, color_scale=1.0)


def _scene(world, k: float):
    """Scenes differing in sizes, poses, colours and which obstacles are active."""
    table = make_body("box", [0.25 + 0.05 * k, 0.4, 0.35], rgba=(0.6, 0.45, 0.3, 1), pos=(0.75, 0, 0.35))
    target = make_body("capsule", [0.03 + 0.01 * k, 0.05], rgba=(0.9, 0.1, 0.1 + 0.2 * k, 1),
                       pos=(0.62, 0.02 * k, 0.78 + 0.01 * k))
    rot = make_path(PathKind.STATIC, (0.58, 0.08, 0.80), quat0=(np.cos(0.3 * k), 0, 0, np.sin(0.3 * k)))
    obs = [make_body("box", [0.03, 0.06 + 0.02 * k, 0.05], rgba=(0.1, 0.1, 0.9, 1), path=rot),
           make_body("capsule", [0.02, 0.08], rgba=(0.1, 0.9, 0.1, 1), pos=(0.55, -0.12, 0.80)) if k != 1 else None,
           make_body("sphere", [0.03 + 0.01 * k], rgba=(0.9, 0.9, 0.1, 1), pos=(0.66, -0.02, 0.90))]
    q_arm = np.array([0.1 * k, -1.2, 1.9, -0.2 + 0.1 * k, 0.2 * k])
    return make_scene(world.spec, world.robot, target=target, table=table, obstacles=obs, q_arm=q_arm,
                      base=(0.02 * k, -0.01 * k, 0.05 * k))


def _compiled_scene(world, scene) -> mujoco.MjModel:
    """The scene's sizes and colours in the MJCF, compiled by MuJoCo (inactive objects alpha 0)."""
    mspec = compose_spec(world.spec, world.source)
    names = ["table", "target"] + [f"obstacle_{i}" for i in range(world.spec.n_obstacles)]
    for name, b in zip(names, scene_bodies(scene)):
        g = mspec.geom(f"{name}_geom")
        g.size = np.asarray(b.size, float)
        g.rgba = np.asarray(b.rgba, float) * [1, 1, 1, float(bool(np.asarray(b.active)))]
    return mspec.compile()


def _oracle_dirs(d_host, cam_id, camera):
    """Pixel ray directions in the world from MuJoCo's camera frame (y up, looking along -z)."""
    v, u = np.mgrid[0:camera.height, 0:camera.width].astype(float)
    x = (u - float(camera.cx)) / float(camera.fx)
    y = (v - float(camera.cy)) / float(camera.fy)
    local = np.stack([x, -y, -np.ones_like(x)], -1).reshape(-1, 3)  # image down = camera -y
    return local @ d_host.cam_xmat[cam_id].reshape(3, 3).T


def _mjx_data(world, scene):
    """MJX data at the scene's start state, kinematics by MJX itself."""
    m_host, d_host = host_model(world, scene)
    d = mjx.put_data(world.mj_model, d_host)
    return d, m_host, d_host


@pytest.fixture(scope="module")
def render_fn(world, camera):
    def f(scene, d):
        model = scene_model(world, scene)
        d = mjx.camlight(model, mjx.kinematics(model, d))
        return render(model, d, world.index.wrist_cam, camera)
    return jax.jit(jax.vmap(f))


def test_depth_and_segmentation_equal_mj_ray_and_mj_multiRay(world, camera, render_fn):
    scenes = [_scene(world, k) for k in (0.0, 1.0, 2.0)]
    datas = [_mjx_data(world, s) for s in scenes]
    batch_d = jax.tree.map(lambda *x: jnp.stack(x), *[d for d, _, _ in datas])
    frames = render_fn(stack_scenes(scenes), batch_d)
    cam = world.index.wrist_cam
    for b, (scene, (_, m_host, d_host)) in enumerate(zip(scenes, datas)):
        dirs = _oracle_dirs(d_host, cam, camera)
        gid1 = np.zeros(1, np.int32)
        dist, gid = np.zeros(len(dirs)), np.zeros(len(dirs), np.int32)
        for i, v in enumerate(dirs):
            dist[i] = mujoco.mj_ray(m_host, d_host, d_host.cam_xpos[cam], v, GROUPS, 1, -1, gid1)
            gid[i] = gid1[0]
        depth = np.asarray(frames.depth[b]).reshape(-1)
        seg = np.asarray(frames.seg[b]).reshape(-1)
        want = np.where(gid >= 0, dist, 0.0)
        near = want < NEAR
        assert near.sum() > 300
        assert np.max(np.abs(depth - want)[near]) < 1e-4
        assert np.max(np.abs(depth - want) / np.maximum(want, 1.0)) < 2e-5   # far floor: float32
        np.testing.assert_array_equal(seg, gid)
        # the scene must actually exercise the renderer: several objects in view, no robot geom
        seen = set(gid.tolist())
        assert {world.table_geom, world.target_geom, int(world.obstacle_geoms[0])} <= seen
        assert not seen & set(world.index.robot_geoms.tolist())
        if b == 1:  # obstacle slot 1 inactive: invisible
            assert int(world.obstacle_geoms[1]) not in seen
        # mj_multiRay on a model compiled with the scene's sizes (its BVH fits them), and on the C
        # simulator's model of the scene (written, BVH refitted): the same hits
        for m_c in (_compiled_scene(world, scene), scene_mj_model(world, scene)):
            d_c = mujoco.MjData(m_c)
            d_c.qpos[:], d_c.mocap_pos[:], d_c.mocap_quat[:] = d_host.qpos, d_host.mocap_pos, d_host.mocap_quat
            mujoco.mj_kinematics(m_c, d_c)
            mujoco.mj_camlight(m_c, d_c)
            nrm = np.linalg.norm(dirs, axis=1)
            g2, d2 = np.zeros(len(dirs), np.int32), np.zeros(len(dirs))
            mujoco.mj_multiRay(m_c, d_c, d_c.cam_xpos[cam], (dirs / nrm[:, None]).reshape(-1), GROUPS, 1, -1, g2,
                               d2, None, len(dirs), 100.0)
            np.testing.assert_array_equal(seg, g2)
            want2 = np.where(g2 >= 0, d2 / nrm, 0.0)
            assert np.max(np.abs(depth - want2)[want2 < NEAR]) < 1e-4


def test_rgb_is_the_hit_geoms_flat_colour(world, camera, render_fn):
    scene = _scene(world, 0.0)
    d, m_host, _ = _mjx_data(world, scene)
    fr = render_fn(stack_scenes([scene]), jax.tree.map(lambda x: x[None], d))
    seg, rgb = np.asarray(fr.seg[0]), np.asarray(fr.rgb[0]).astype(int)
    col = np.where((m_host.geom_matid >= 0)[:, None], m_host.mat_rgba[np.maximum(m_host.geom_matid, 0)],
                   m_host.geom_rgba)[:, :3]
    want = np.where((seg >= 0)[..., None], np.round(col[np.maximum(seg, 0)] * 255), BACKGROUND_RGB)
    np.testing.assert_array_equal(rgb, want)
    tgt = seg == world.target_geom
    assert tgt.sum() > 10 and np.all(rgb[tgt] == [230, 26, 26])
