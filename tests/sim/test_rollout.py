"""Closed-loop episodes (ariojax/sim/rollout.py): grasp, collisions, clearance, batch = single.

All use the session's compiled rollouts (tests/sim/conftest.py: 40x30, 2.5 s). The robot starts in its
home pose: E (grip_center) at (0.505, 0, 0.811), the wrist camera at (0.417, 0, 0.859) looking 29
degrees down; objects placed "out of view" are outside the camera's field of view or nearer than its
0.15 m range, so the planner does not react to them.
"""

import jax
import mujoco
import numpy as np
import pytest

from ariojax.params import PlannerParams, paper_params
from ariojax.planner.types import NO_OBSTACLE_DIST, Mode
from ariojax.sim.metrics import metrics_to_dict
from ariojax.sim.paths import PathKind, make_path
from ariojax.sim.rollout import check_rollout_inputs, make_rollout
from ariojax.sim.scene import (build_world, index_scene, make_body, make_scene, make_sensor, scene_mj_model,
                               stack_scenes)
from ariojax.sim.validate import validate_scenes

PARAMS = PlannerParams()
KEY = jax.random.PRNGKey(0)
TABLE = dict(shape="box", size=[0.25, 0.40, 0.35], rgba=(0.6, 0.45, 0.3, 1.0), pos=(0.75, 0.0, 0.35))


def _target(pos=(0.65, 0.0, 0.78), r=0.03):
    return make_body("capsule", [r, 0.05], rgba=(0.9, 0.1, 0.1, 1.0), pos=pos)


def _away_target():
    """A target behind the robot (never seen: the planner stays in SEARCH at the home pose)."""
    return _target(pos=(-1.2, 0.0, 0.3))


def _scene(world, target, table=True, obstacles=(), **kw):
    tb = make_body(**TABLE) if table else None
    return make_scene(world.spec, world.robot, target=target, table=tb, obstacles=list(obstacles), **kw)


def _line_box(p0, p1, speed, t0, half=0.03, yaw=0.0):
    q = (np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2))
    return make_body("box", [half] * 3, rgba=(0.2, 0.2, 0.9, 1.0),
                     path=make_path(PathKind.LINE, p0, p1=p1, speed=speed, t0=t0, quat0=q))


def _run(world, fn, scene, config, params=PARAMS, key=KEY):
    validate_scenes(world, scene)
    check_rollout_inputs(world, config, scene, params)
    met, traj = fn(scene, params, key)
    return metrics_to_dict(met), jax.tree.map(np.asarray, traj)


def test_static_target_in_reach_is_grasped(sim_world, rollout_one, sim_config):
    met, tr = _run(sim_world, rollout_one, _scene(sim_world, _target()), sim_config)
    assert met["success"] and met["ever_attached"] and met["attached"]
    assert 0.0 < met["t_grasp"] < sim_config.horizon_s
    assert not (met["gripper_contact"] or met["robot_contact"] or met["table_contact"])
    assert met["frames_found"] > 0 and Mode(met["final_mode"]) == Mode.GRASPED
    assert met["contact_cap_substeps"] == 0   # no contact cap in this model
    # independent of the metric: the recorded target rose >= 5 cm while attached and rides with E
    z0 = tr.p_target[0, 2]
    att = tr.attached
    assert att[-1] and np.max(tr.p_target[att, 2]) >= z0 + 0.05 - 0.005
    sep = np.linalg.norm(tr.p_target[att] - tr.p_grip[att], axis=1)
    assert np.ptp(sep) < 0.01                    # carried rigidly (1 substep of lag at <= 0.25 m/s)
    assert np.all(np.isfinite(tr.v_p)) and met["path_length"] > 0.1


def test_obstacle_driven_into_the_gripper_is_a_collision(sim_world, rollout_one, sim_config):
    # a box crossing the gripper along -y at E's height, 0.3 m/s from t = 0.25 s
    hit = _scene(sim_world, _away_target(), table=False,
                 obstacles=[_line_box((0.49, 0.35, 0.82), (0.49, -0.35, 0.82), 0.3, 0.25)])
    met, _ = _run(sim_world, rollout_one, hit, sim_config)
    assert met["gripper_contact"] and not met["robot_contact"]
    # first touch when the box's face (y - 0.03) meets the finger's outer face (y = 0.05): t ~ 1.15 s
    assert 1.0 < met["t_first_contact"] < 1.3
    assert met["min_gripper_clearance"] < 0.0 and met["min_clearance"] < 0.03
    # the same box 10 cm higher passes over the gripper: no contact, positive clearance
    miss = _scene(sim_world, _away_target(), table=False,
                  obstacles=[_line_box((0.49, 0.35, 0.95), (0.49, -0.35, 0.95), 0.3, 0.25)])
    met, _ = _run(sim_world, rollout_one, miss, sim_config)
    assert not (met["gripper_contact"] or met["robot_contact"]) and met["t_first_contact"] == -1.0
    assert 0.02 < met["min_gripper_clearance"] < 0.12
    # a box driven into the forearm (behind the camera) is a contact of the rest of the robot
    arm = _scene(sim_world, _away_target(), table=False,
                 obstacles=[_line_box((0.30, 0.35, 0.95), (0.30, -0.35, 0.95), 0.3, 0.25)])
    met, _ = _run(sim_world, rollout_one, arm, sim_config)
    assert met["robot_contact"] and not met["gripper_contact"]


def _box_sdf(p, centre, yaw, half):
    """Hand-derived distance from points p (N, 3) to a box turned by yaw about z."""
    c, s = np.cos(yaw), np.sin(yaw)
    r = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    q = np.abs((p - centre) @ r) - half
    return np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(axis=1), 0)


def test_clearance_equals_the_geometric_distance(sim_world, rollout_one, sim_config):
    boxes = [((0.49, 0.20, 0.82), 0.0, 0.03), ((0.50, -0.26, 0.80), np.pi / 6, 0.04)]
    obs = [make_body("box", [h] * 3, rgba=(0.2, 0.2, 0.9, 1),
                     path=make_path(PathKind.STATIC, c, quat0=(np.cos(y / 2), 0, 0, np.sin(y / 2))))
           for c, y, h in boxes]
    scene = _scene(sim_world, _away_target(), table=False, obstacles=obs)
    met, tr = _run(sim_world, rollout_one, scene, sim_config)
    assert not met["gripper_contact"] and met["frames_found"] == 0
    # the robot holds its home pose (SEARCH with nothing in view), so the clearance is constant
    m = scene_mj_model(sim_world, scene)
    d = mujoco.MjData(m)
    e_dist, g_dist = [], []
    grip = [g for g in sim_world.index.gripper_geoms if m.geom_contype[g]]
    for q, mp, mq in zip(tr.qpos, tr.mocap_pos, tr.mocap_quat):
        d.qpos[:], d.mocap_pos[:], d.mocap_quat[:] = q, mp, mq
        mujoco.mj_kinematics(m, d)
        e = d.site_xpos[sim_world.index.grip_site][None]
        e_dist.append(min(_box_sdf(e, np.array(c), y, h)[0] for c, y, h in boxes))
        g_dist.append(min(mujoco.mj_geomDistance(m, d, int(g), int(o), 1.0, None)
                          for g in grip for o in sim_world.obstacle_geoms))
    assert np.ptp(e_dist) < 1e-3
    assert met["min_clearance"] == pytest.approx(min(e_dist), abs=2e-4)
    assert min(e_dist) == pytest.approx(0.17, abs=0.005)             # box face at y = 0.17
    # gripper geoms (surface samples): never below the exact distance, here exact (parallel faces)
    assert min(g_dist) - 2e-4 <= met["min_gripper_clearance"] <= min(g_dist) + 1e-3
    assert min(g_dist) == pytest.approx(0.12, abs=0.005)             # finger face at y = 0.05


def test_no_obstacle_reports_no_obstacle_distance(sim_world, rollout_one, sim_config):
    met, _ = _run(sim_world, rollout_one, _scene(sim_world, _away_target(), table=False), sim_config)
    assert met["min_clearance"] == NO_OBSTACLE_DIST and met["min_gripper_clearance"] == NO_OBSTACLE_DIST
    assert not met["success"] and Mode(met["final_mode"]) == Mode.SEARCH


def random_scenes(world, n, seed=0):
    """n randomized valid scenes: target pose/size/colour, obstacles, sensor noise, latencies."""
    rng = np.random.default_rng(seed)
    scenes = []
    while len(scenes) < n:
        r, hl = rng.uniform(0.022, 0.035), rng.uniform(0.03, 0.06)
        tgt = make_body("capsule", [r, hl], rgba=(rng.uniform(0.7, 1), rng.uniform(0, 0.3), rng.uniform(0, 0.3), 1),
                        pos=(rng.uniform(0.58, 0.70), rng.uniform(-0.08, 0.08), 0.70 + r + hl))  # on the table
        obs = []
        for _ in range(2):
            if rng.random() < 0.5:
                y0 = rng.choice([-1, 1]) * rng.uniform(0.15, 0.3)
                kind = rng.integers(3)
                p0 = (rng.uniform(0.45, 0.7), y0, rng.uniform(0.78, 0.95))
                path = [make_path(PathKind.STATIC, p0),
                        make_path(PathKind.LINE, p0, p1=(p0[0], -y0, p0[2]), speed=rng.uniform(0.05, 0.3),
                                  t0=rng.uniform(0, 1)),
                        make_path(PathKind.SINUSOID, p0, amp=(0, 0.5 * y0, 0), freq=rng.uniform(0.2, 0.6))][kind]
                obs.append(make_body("box", rng.uniform(0.02, 0.05, 3), rgba=(0.2, 0.2, rng.uniform(0.5, 1), 1),
                                     path=path))
            else:
                obs.append(None)
        sensor = make_sensor(noise_k=rng.uniform(0, 0.02), drop_p=rng.uniform(0, 0.05),
                             delay_ticks=int(rng.integers(0, 3)), uv_noise_px=rng.uniform(0, 0.5))
        s = make_scene(world.spec, world.robot, target=tgt, table=make_body(**TABLE), obstacles=obs,
                       base=(rng.uniform(-0.03, 0.03), rng.uniform(-0.03, 0.03), rng.uniform(-0.1, 0.1)),
                       sensor=sensor, cmd_latency=float(rng.choice([-1.0, 0.1, 0.3])))
        try:
            validate_scenes(world, s)
        except ValueError:
            continue
        scenes.append(s)
    return stack_scenes(scenes)


@pytest.mark.slow  # its own batched compile (2-3 min on CI's 2 cores); the batched path runs by default in
# tests/test_sweep.py and tests/test_tune.py (batch-independence), the planner's vmap-equals-single in test_step.py
@pytest.mark.parametrize("n", [8, 64])
def test_vmap_over_scenes_equals_single_rollouts(sim_world, rollout_one, rollout_batch, sim_config, n):
    scenes = random_scenes(sim_world, n)   # (the first n of the 64-scene draw: one rng stream)
    keys = jax.random.split(jax.random.PRNGKey(7), 64)[:n]
    check_rollout_inputs(sim_world, sim_config, scenes, PARAMS)
    met_b, tr_b = rollout_batch(scenes, PARAMS, keys)
    met_b = jax.tree.map(np.asarray, met_b)
    for x in jax.tree.leaves(met_b):
        assert x.shape[0] == n and np.all(np.isfinite(x.astype(float)))
    assert 0 < met_b.success.sum() and met_b.frames_found.min() >= 0
    # the batch is not n copies of one episode
    assert len(np.unique(np.round(met_b.path_length, 4))) > n // 2
    for i in sorted({0, n // 3, (2 * n) // 3, n - 1}):
        met_1, tr_1 = rollout_one(index_scene(scenes, i), PARAMS, keys[i])
        for name, a in vars(jax.tree.map(np.asarray, met_1)).items():
            b = getattr(met_b, name)[i]
            if a.dtype == bool or np.issubdtype(a.dtype, np.integer):
                assert a == b, (i, name, a, b)
            else:
                assert a == pytest.approx(b, abs=2e-3, rel=1e-3), (i, name, a, b)
        np.testing.assert_allclose(np.asarray(tr_1.p_grip), np.asarray(tr_b.p_grip[i]), atol=2e-3)
        np.testing.assert_array_equal(np.asarray(tr_1.mode), np.asarray(tr_b.mode[i]))


@pytest.mark.slow  # one more batched MJX compile (minutes on 2 cores)
def test_capped_contacts_give_the_uncapped_episodes_where_not_flagged(sim_world, sim_camera, sim_config,
                                                                      rollout_batch):
    """The contact caps (k = 4 pairs a group, K = 16 solver rows, against 84 candidate contacts) on the
    64 random scenes: every episode the check does not flag is the uncapped model's episode. The paper's
    readings (at this rollout's period) drive the arm: they touch obstacles in some of these scenes, where
    the shipped planner touches none."""
    import dataclasses

    params = dataclasses.replace(paper_params(), dt_plan=PARAMS.dt_plan, alpha=PARAMS.alpha, dt_exec=PARAMS.dt_exec)

    capped = build_world(dataclasses.replace(sim_world.spec, max_geom_pairs=4, max_contact_points=16))
    assert capped.data0._impl.contact.dist.shape[0] == 16 < sim_world.data0._impl.contact.dist.shape[0]
    fn = jax.jit(jax.vmap(make_rollout(capped, sim_camera, sim_config), in_axes=(0, None, 0)))
    scenes = random_scenes(sim_world, 64)
    keys = jax.random.split(jax.random.PRNGKey(7), 64)
    full = jax.tree.map(np.asarray, rollout_batch(scenes, params, keys)[0])
    lean = jax.tree.map(np.asarray, fn(scenes, params, keys)[0])
    assert np.all(full.contact_cap_substeps == 0)
    ok = lean.contact_cap_substeps == 0
    touched = full.robot_contact | full.gripper_contact | full.table_contact
    # the check passes most episodes, and flags some without any contact (it flags where a cap may have
    # dropped a touching pair, not where contacts happened)
    assert ok.sum() >= 32 and (~ok & ~touched).any() and touched.any()
    for name, a in vars(full).items():
        b = getattr(lean, name)
        if name == "contact_cap_substeps":
            continue
        if a.dtype == bool or np.issubdtype(a.dtype, np.integer):
            np.testing.assert_array_equal(a[ok], b[ok], err_msg=name)
        else:
            np.testing.assert_allclose(a[ok], b[ok], atol=2e-3, rtol=1e-3, err_msg=name)
