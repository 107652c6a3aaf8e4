"""The fused ray caster (render(method="fused"), the default) against vmapped mjx.ray (method="mjx").

Oracle: ``mjx.ray`` itself (the unoptimised path). Scenes: the clutter family (boxes, capsules,
spheres on a table, inactive slots parked and transparent) and the dynamic_obstacle family, seen
from random arm poses, plus the floor plane. The fused caster must give the same segmentation and
RGB on every pixel and the same depth up to float32 rounding, and need less than half the
temporary memory (XLA's memory analysis of the compiled batch).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from mujoco import mjx

from ariojax import scenario as sc
from ariojax.robot import load_camera_params, load_robot_params
from ariojax.sim.paths import path_position, path_quat
from ariojax.sim.render import render, visible_geoms
from ariojax.sim.scene import build_world, park_position, scene_model

W, H = 40, 30


def _start(world, scene, q_arm):
    """Model and kinematics (camera poses too) of one scene at t = 0, arm at q_arm, mocap bodies on their paths."""
    m, idx = world.mj_model, world.index
    model = scene_model(world, scene)
    qpos = jnp.asarray(m.qpos0, jnp.float32).at[idx.base_xy_qpos].set(scene.base[:2])
    qpos = qpos.at[idx.chain_qpos[0]].set(scene.base[2]).at[idx.chain_qpos[1:]].set(q_arm)
    pos = jnp.zeros((m.nmocap, 3)).at[world.target_mocap].set(path_position(scene.target.path, 0.0))
    pos = pos.at[world.table_mocap].set(path_position(scene.table.path, 0.0))
    quat = jnp.zeros((m.nmocap, 4)).at[:, 0].set(1.0).at[world.target_mocap].set(path_quat(scene.target.path, 0.0))
    park = jnp.asarray([park_position(i) for i in range(world.spec.n_obstacles)], jnp.float32)
    op = jax.vmap(path_position, in_axes=(0, None))(scene.obstacles.path, 0.0)
    pos = pos.at[world.obstacle_mocap].set(jnp.where(scene.obstacles.active[:, None], op, park))
    quat = quat.at[world.obstacle_mocap].set(jax.vmap(path_quat, in_axes=(0, None))(scene.obstacles.path, 0.0))
    d = world.data0.replace(qpos=qpos, mocap_pos=pos, mocap_quat=quat)
    return model, mjx.camlight(model, mjx.kinematics(model, d))


def _frames(world, camera, scenes, q_arm, method):
    cam = world.index.wrist_cam

    def one(s, q):
        model, d = _start(world, s, q)
        return render(model, d, cam, camera, method=method)
    return jax.jit(jax.vmap(one))(scenes, q_arm)


@pytest.fixture(scope="module", params=["clutter", "dynamic_obstacle"])
def family_scenes(request):
    fam = sc.load_family(sc.resolve_family_path(request.param))
    world = build_world(sc.merged_spec([fam]))
    n = 6
    scenes = sc.sample(fam, jax.random.PRNGKey(3), n, load_robot_params(), spec=world.spec)
    rng = np.random.default_rng(7)
    q0 = np.asarray(world.robot.q_home)[1:]
    # random arm poses around home: the camera sweeps table, objects, floor and empty space
    q_arm = jnp.asarray(q0 + rng.uniform(-0.6, 0.6, (n, 5)), jnp.float32)
    return world, scenes, q_arm


def test_fused_equals_mjx_ray(family_scenes):
    world, scenes, q_arm = family_scenes
    camera = load_camera_params(width=W, height=H, color_scale=1.0)
    a = _frames(world, camera, scenes, q_arm, "fused")
    b = _frames(world, camera, scenes, q_arm, "mjx")
    seg_a, seg_b = np.asarray(a.seg), np.asarray(b.seg)
    np.testing.assert_array_equal(seg_a, seg_b)
    np.testing.assert_array_equal(np.asarray(a.rgb), np.asarray(b.rgb))
    da, db = np.asarray(a.depth), np.asarray(b.depth)
    np.testing.assert_array_equal(da > 0, db > 0)
    rel = np.abs(da - db) / np.maximum(db, 1e-6)
    # float32 rounding of the same formulas in another order: ~1e-7 typically, larger only where a
    # ray grazes a sphere or capsule (the quadratic's root is ill-conditioned there)
    assert rel.max() < 5e-4
    assert np.percentile(rel, 99) < 2e-6 and rel.mean() < 1e-6
    assert np.mean(da == db) > 0.5       # most pixels are bit-identical
    # the scenes exercise the caster: the table, the target, obstacles and the floor (or no hit) are seen
    seen = set(np.unique(seg_b).tolist())
    assert world.table_geom in seen and len(seen & set(world.obstacle_geoms.tolist())) >= 1
    assert (seg_b == -1).any() or 0 in seen
    # inactive slots are invisible in both
    act = np.asarray(scenes.obstacles.active)
    for i, g in enumerate(world.obstacle_geoms):
        if not act[:, i].any():
            assert int(g) not in seen


def test_fused_memory_is_per_pixel_not_per_geom():
    fam = sc.load_family(sc.resolve_family_path("clutter"))
    world = build_world(sc.merged_spec([fam]))
    n, w, h = 8, 80, 60
    camera = load_camera_params(width=w, height=h, color_scale=1.0)
    scenes = sc.sample(fam, jax.random.PRNGKey(0), n, load_robot_params(), spec=world.spec)
    q = jnp.tile(jnp.asarray(world.robot.q_home)[1:], (n, 1))
    cam = world.index.wrist_cam
    n_geoms = len(visible_geoms(world.model))
    assert n_geoms == 15  # floor, table, target, 12 obstacle slots

    def temp_bytes(method):
        def one(s, qq):
            model, d = _start(world, s, qq)
            return render(model, d, cam, camera, method=method)
        return jax.jit(jax.vmap(one)).lower(scenes, q).compile().memory_analysis().temp_size_in_bytes

    pixels = n * w * h
    fused, ref = temp_bytes("fused"), temp_bytes("mjx")
    assert ref >= n_geoms * pixels * 4            # mjx.ray: a float per geom and pixel at least
    # fused: no geoms x pixels distance table for the argmin (XLA CPU still keeps some per-geom
    # intermediates: measured 298 vs 860 bytes per pixel with 15 geoms)
    assert fused < ref / 2


def test_render_method_is_checked():
    world = build_world(sc.merged_spec([sc.load_family(sc.resolve_family_path("dynamic_obstacle"))]))
    camera = load_camera_params(width=8, height=6, color_scale=1.0)
    with pytest.raises(ValueError, match="method"):
        render(world.model, world.data0, world.index.wrist_cam, camera, method="warp")
