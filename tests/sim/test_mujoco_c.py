"""The MuJoCo C simulator (ariojax/sim/mujoco_c.py): camera vs MuJoCo's own mj_ray, paths, grasp, and the
same episode as the MJX rollout.

The episode test runs the rollout's closed loop (plan_step every dt_plan, commands after the latency,
held for dt_exec) on the C simulator and compares it with the session's compiled MJX rollout
(tests/sim/conftest.py) on the same noise-free scene: both engines run ``ariojax.sim.step``.
"""

import jax
import mujoco
import numpy as np
import pytest

from ariojax.params import PlannerParams
from ariojax.planner.step import init_state, plan_step
from ariojax.planner.types import Mode, Observation
from ariojax.robot import load_camera_params
from ariojax.sim import actuation
from ariojax.sim.metrics import metrics_to_dict
from ariojax.sim.mujoco_c import MujocoSim
from ariojax.perception.segmentation import segmentation_perception
from ariojax.sim.paths import PathKind, make_path
from ariojax.sim.scene import make_body, make_scene, make_sensor
from ariojax.sim.validate import validate_scenes

W, H = 40, 30
Q_ARM = [0.0, -1.5, 2.4, -0.6, 0.0]


@pytest.fixture(scope="module")
def world(sim_world):
    return sim_world


@pytest.fixture(scope="module")
def robot(sim_world):
    return sim_world.robot


@pytest.fixture(scope="module")
def camera():
    """The DS325's registration: colour at twice the depth resolution."""
    return load_camera_params(width=W, height=H)


def _scene(world, robot, target_path=None, target_pos=(0.66, 0.0, 0.785), sensor=None, obstacle=True, table=True,
           radius=0.025):
    target = make_body("capsule", [radius, 0.06], rgba=(0.9, 0.1, 0.1, 1.0), pos=target_pos, path=target_path)
    table = make_body("box", [0.30, 0.60, 0.35], rgba=(0.55, 0.42, 0.30, 1.0), pos=(0.92, 0.0, 0.35)) if table else None
    obs = [make_body("box", [0.03, 0.05, 0.08], rgba=(0.2, 0.3, 0.9, 1.0), pos=(0.64, 0.15, 0.78))] if obstacle else []
    return make_scene(world.spec, robot, target=target, table=table, obstacles=obs, q_arm=Q_ARM,
                      sensor=sensor or make_sensor())


def _run(sim, t_end, qdot=np.zeros(6), v=0.0, w=0.0, close=False):
    """Substeps executing one command until the simulated time reaches t_end."""
    while sim.time < t_end - 0.5 * sim.timestep:
        sim.substep(qdot, v, w, close)


def _geom_rgb(m, g):
    mat = m.geom_matid[g]
    return (m.mat_rgba[mat] if mat >= 0 else m.geom_rgba[g])[:3]


def test_camera_matches_mj_ray(world, robot, camera):
    sim = MujocoSim(world, _scene(world, robot), camera)
    fr = sim.render()
    depth = sim.measure(fr.depth)   # noise-free: the DS325 range only
    m, d = sim.m, sim.d
    cam = world.index.wrist_cam
    # MuJoCo's camera frame: x right, y up, looking along -z. A depth pixel (u, v) (v down) looks along
    # [(u - cx)/fx, -(v - cy)/fy, -1] there; mj_ray's distance in units of that vector is the z-depth.
    rot = d.cam_xmat[cam].reshape(3, 3)
    group = np.array([1, 1, 0, 1, 1, 1], np.uint8)
    rng = np.random.default_rng(0)
    n_target = 0
    for v, u in zip(rng.integers(0, H, 150), rng.integers(0, W, 150)):
        vec = rot @ np.array([(u - camera.cx) / camera.fx, -(v - camera.cy) / camera.fy, -1.0])
        gid = np.zeros(1, np.int32)
        z = mujoco.mj_ray(m, d, d.cam_xpos[cam], vec, group, 1, -1, gid)
        assert fr.depth[v, u] == pytest.approx(z if gid[0] >= 0 else 0.0, abs=1e-5)
        assert depth[v, u] == pytest.approx(z if (gid[0] >= 0 and 0.15 <= z <= 1.0) else 0.0, abs=1e-5)
        assert fr.seg[v, u] == gid[0]
        n_target += int(gid[0] == world.target_geom)
        # colour pixel (2u, 2v) is the same ray; its colour is the hit geom's flat colour
        if gid[0] >= 0:
            assert np.array_equal(fr.rgb[2 * v, 2 * u], np.rint(_geom_rgb(m, gid[0]) * 255).astype(np.uint8))
    assert n_target > 0  # the target is in view


def test_colour_resolution_twice_depth(world, robot, camera):
    fr = MujocoSim(world, _scene(world, robot), camera).render()
    assert fr.rgb.shape == (2 * H, 2 * W, 3) and fr.depth.shape == fr.seg.shape == (H, W)
    red = (fr.rgb[..., 0] > 200) & (fr.rgb[..., 1] < 60)
    assert red.sum() >= 3 * (fr.seg == world.target_geom).sum()  # ~4x the target's depth pixels


def test_sensor_noise_and_range(world, robot, camera):
    sim = MujocoSim(world, _scene(world, robot), camera)
    clean = sim.measure(sim.render().depth)
    noisy_sim = MujocoSim(world, _scene(world, robot, sensor=make_sensor(noise_k=0.02, drop_p=0.2)), camera, seed=3)
    noisy = noisy_sim.measure(noisy_sim.render().depth)
    both = (clean > 0) & (noisy > 0)
    dropped = (clean > 0) & (noisy == 0)
    assert 0.1 < dropped.sum() / (clean > 0).sum() < 0.35
    err = (noisy - clean)[both] / (0.02 * clean[both] ** 2)   # ~ N(0, 1)
    assert abs(err.mean()) < 0.3 and 0.7 < err.std() < 1.3
    assert np.all((clean == 0) | ((clean >= 0.15) & (clean <= 1.0)))


def test_target_follows_its_path(world, robot, camera):
    p0 = np.array([0.66, 0.0, 0.785])
    path = make_path(PathKind.LINE, p0, p1=p0 + [0.2, 0.0, 0.0], t0=1.0, speed=0.05)
    sim = MujocoSim(world, _scene(world, robot, target_path=path), camera)
    _run(sim, 3.0)
    sim.render()
    np.testing.assert_allclose(sim.target_position(), p0 + [0.05 * 2.0, 0, 0], atol=1e-4)


@pytest.mark.parametrize("radius", [0.025, 0.03])
def test_grasp_attaches_lift_succeeds_and_opening_releases(world, robot, camera, radius):
    """A target centred between the open jaws: attached when they close (also a 3 cm radius, 1 cm less
    than the opening: the grasp test reads the opening at the start of the substep, as in MJX), carried
    when the arm lifts, success latched; opening releases it where it is."""
    e = MujocoSim(world, _scene(world, robot, obstacle=False), camera).grip_position()
    sim = MujocoSim(world, _scene(world, robot, target_pos=e, obstacle=False, radius=radius), camera)
    _run(sim, 0.3)
    assert not sim.attached                      # open gripper: nothing attached
    _run(sim, 0.8, close=True)
    assert sim.attached and not sim.grasped
    z0 = sim.target_position()[2]
    _run(sim, 1.8, qdot=np.array([0.0, 0.0, -0.4, 0.0, 0.0, 0.0]), close=True)   # shoulder pitch up: lift
    sim.render()
    np.testing.assert_allclose(sim.target_position() - sim.grip_position(), 0.0, atol=0.02)  # carried
    assert sim.target_position()[2] - z0 >= float(sim.scene.lift_height)
    assert sim.grasped and 1.0 < sim.t_grasp < 1.8
    np.testing.assert_allclose(sim.d.qpos[world.index.finger_qpos], radius, atol=2e-3)   # jaws on the target
    held = sim.target_position()
    _run(sim, 2.3)                                # opening releases; success stays latched
    sim.render()
    assert not sim.attached and sim.grasped
    np.testing.assert_allclose(sim.target_position(), held, atol=0.01)   # left where it was released


def test_gripper_closed_away_from_target_attaches_nothing(world, robot, camera):
    sim = MujocoSim(world, _scene(world, robot, obstacle=False), camera)
    _run(sim, 1.0, close=True)
    assert not sim.attached


# ----------------------------------------------------------------------------- the same episode as MJX

def c_episode(world, scene, camera, config, params):
    """The rollout's closed loop (a noise-free scene, no observation delay) on the C simulator: per tick
    (p_grip (3,), attached, mode) and the simulator."""
    sim = MujocoSim(world, scene, camera)
    perceive = jax.jit(segmentation_perception(world.target_geom, camera, config.min_target_px, config.fit_theta))
    plan = jax.jit(lambda s, o: plan_step(s, o, params, world.robot, camera))
    executing = jax.jit(lambda q, t: actuation.executing(q, t, params.dt_exec))
    latency = float(scene.cmd_latency) if float(scene.cmd_latency) >= 0 else float(params.alpha)
    state, queue = init_state(world.robot), actuation.empty_queue(config.cmd_slots)
    n_sub = config.n_sub(sim.timestep)
    rows = []
    for i in range(config.n_ticks):
        t = i * config.dt_plan
        fr = sim.render()
        depth = sim.measure(fr.depth)
        obs = Observation(depth=depth, target=perceive(fr.rgb, depth, fr.seg), q=np.float32(sim.joints()),
                          t=np.float32(t), p_ext=scene.p_ext, has_p_ext=scene.has_p_ext)
        state, cmd, _ = plan(state, obs)
        queue = actuation.push(queue, cmd, t + latency, world.robot)
        rows.append((sim.grip_position(), sim.attached, int(cmd.mode)))
        for _ in range(n_sub):
            qdot, v, w, close = executing(queue, np.float32(sim.time))
            sim.substep(np.asarray(qdot), float(v), float(w), bool(close))
    return rows, sim


def test_c_and_mjx_episodes_agree(sim_world, sim_camera, sim_config, rollout_one):
    """A static target on the table (radius 3 cm), in reach: both engines approach it the same way, grasp
    and lift it at about the same time."""
    target = make_body("capsule", [0.03, 0.05], rgba=(0.9, 0.1, 0.1, 1.0), pos=(0.65, 0.0, 0.78))
    table = make_body("box", [0.25, 0.40, 0.35], rgba=(0.6, 0.45, 0.3, 1.0), pos=(0.75, 0.0, 0.35))
    scene = make_scene(sim_world.spec, sim_world.robot, target=target, table=table)
    validate_scenes(sim_world, scene)
    params = jax.tree.map(np.asarray, PlannerParams())
    met, traj = rollout_one(scene, PlannerParams(), jax.random.PRNGKey(0))
    met, traj = metrics_to_dict(met), jax.tree.map(np.asarray, traj)
    rows, sim = c_episode(sim_world, scene, sim_camera, sim_config, params)
    p_grip = np.stack([r[0] for r in rows])
    attached = np.array([r[1] for r in rows])
    modes = np.array([r[2] for r in rows])
    assert met["success"] and sim.grasped
    assert sim.t_grasp == pytest.approx(met["t_grasp"], abs=0.02)            # within two substeps
    assert np.max(np.linalg.norm(p_grip - traj.p_grip, axis=1)) < 0.01       # the same path, within 1 cm
    assert np.sum(attached != traj.attached) <= 1                             # attached at the same tick (+-1)
    assert np.mean(modes == traj.mode) >= 0.9 and Mode(modes[-1]) == Mode(traj.mode[-1]) == Mode.GRASPED
