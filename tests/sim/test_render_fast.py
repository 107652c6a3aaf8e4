"""The fused ray caster (render(method="fused"), the default) against vmapped mjx.ray (method="mjx").

Oracle: ``mjx.ray`` itself (the unoptimised path). Scenes: the clutter family (boxes, capsules,
spheres on a table, inactive slots parked and transparent), seen from random arm poses, plus the
floor plane. The fused caster must give the same segmentation and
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
from ariojax.sim.scene import SceneSpec, build_world, park_position, scene_model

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


@pytest.fixture(scope="module")
def clutter():
    """The clutter world (15 visible geoms: floor, table, target, 12 slots), 6 scenes, random arm poses
    around home (the camera sweeps table, objects, floor and empty space), and both casters compiled."""
    fam = sc.load_family(sc.resolve_family_path("clutter"))
    world = build_world(sc.merged_spec([fam]))
    n = 6
    scenes = sc.sample(fam, jax.random.PRNGKey(3), n, load_robot_params(), spec=world.spec)
    rng = np.random.default_rng(7)
    q_arm = jnp.asarray(np.asarray(world.robot.q_home)[1:] + rng.uniform(-0.6, 0.6, (n, 5)), jnp.float32)
    camera = load_camera_params(width=W, height=H, color_scale=1.0)
    cam = world.index.wrist_cam
    compiled = {}
    for method in ("fused", "mjx"):
        def one(s, q, method=method):
            model, d = _start(world, s, q)
            return render(model, d, cam, camera, method=method)
        compiled[method] = jax.jit(jax.vmap(one)).lower(scenes, q_arm).compile()
    return world, scenes, q_arm, compiled


@pytest.mark.slow   # two more render programs; the default caster is checked against MuJoCo C in test_render.py
def test_fused_equals_mjx_ray(clutter):
    world, scenes, q_arm, compiled = clutter
    a = compiled["fused"](scenes, q_arm)
    b = compiled["mjx"](scenes, q_arm)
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
    # the scenes exercise the caster: table, target, several obstacle shapes, and floor or no hit
    seen = set(np.unique(seg_b).tolist())
    assert world.table_geom in seen and world.target_geom in seen
    shapes = {world.spec.obstacle_shapes[i] for i, g in enumerate(world.obstacle_geoms) if int(g) in seen}
    assert len(shapes) >= 2
    assert (seg_b == -1).any() or 0 in seen
    # inactive slots are invisible in both
    act = np.asarray(scenes.obstacles.active)
    for i, g in enumerate(world.obstacle_geoms):
        if not act[:, i].any():
            assert int(g) not in seen


@pytest.mark.slow
def test_fused_memory_is_less_than_half(clutter):
    world, scenes, _, compiled = clutter
    n_geoms = len(visible_geoms(world.model))
    assert n_geoms == 15  # floor, table, target, 12 obstacle slots
    pixels = scenes.base.shape[0] * W * H
    fused = compiled["fused"].memory_analysis().temp_size_in_bytes
    ref = compiled["mjx"].memory_analysis().temp_size_in_bytes
    assert ref >= n_geoms * pixels * 4            # mjx.ray: a float per geom and pixel at least
    # fused: no geoms x pixels distance table for the argmin (XLA CPU still keeps some per-geom
    # intermediates: measured 298 vs 860 bytes per pixel at 80x60)
    assert fused < ref / 2


def test_render_method_is_checked():
    world = build_world(SceneSpec())
    camera = load_camera_params(width=8, height=6, color_scale=1.0)
    with pytest.raises(ValueError, match="method"):
        render(world.model, world.data0, world.index.wrist_cam, camera, method="warp")
