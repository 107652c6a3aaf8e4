"""ariojax.hw.mujoco_driver: the RobotDriver over the C simulator: frames, differential drive, held commands,
grasp ground truth, clocks, deadman (the simulation itself: tests/sim/test_mujoco_c.py)."""

import math

import numpy as np
import pytest

from ariojax.robot import load_camera_params, load_robot_params
from ariojax.sim.paths import PathKind, make_path
from ariojax.sim.scene import SceneSpec, build_world, make_body, make_scene, make_sensor
from ariojax.hw.driver import check_frame
from ariojax.hw.mujoco_driver import MujocoDriver

W, H = 40, 30


@pytest.fixture(scope="module")
def robot():
    return load_robot_params()


@pytest.fixture(scope="module")
def world():
    return build_world(SceneSpec(target_shape="capsule", obstacle_shapes=("box",)))


@pytest.fixture(scope="module")
def camera():
    return load_camera_params(width=W, height=H)


def _scene(world, robot, target_path=None, target_pos=(0.66, 0.0, 0.785), sensor=None, obstacle=True, table=True):
    target = make_body("capsule", [0.025, 0.06], rgba=(0.9, 0.1, 0.1, 1.0), pos=target_pos, path=target_path)
    table = make_body("box", [0.30, 0.60, 0.35], rgba=(0.55, 0.42, 0.30, 1.0), pos=(0.92, 0.0, 0.35)) if table else None
    obs = [make_body("box", [0.03, 0.05, 0.08], rgba=(0.2, 0.3, 0.9, 1.0), pos=(0.64, 0.15, 0.78))] if obstacle else []
    return make_scene(world.spec, robot, target=target, table=table, obstacles=obs,
                      q_arm=[0.0, -1.5, 2.4, -0.6, 0.0], sensor=sensor or make_sensor())


def test_frame_is_the_simulators_render_bgr_with_the_target_mask(world, robot, camera):
    drv = MujocoDriver(world, _scene(world, robot), camera)
    f = drv.read_frame()
    check_frame(f, camera)
    fr = drv.sim.render()   # the same instant: the same image
    np.testing.assert_array_equal(f.color, fr.rgb[..., ::-1])
    np.testing.assert_array_equal(f.depth, drv.sim.measure(fr.depth))   # noise-free sensor: range only
    np.testing.assert_array_equal(f.segmentation, fr.seg == world.target_geom)
    assert f.segmentation.sum() > 0 and f.seq == 0 and drv.read_frame().seq == 1
    assert f.color.shape == (2 * H, 2 * W, 3)


def test_differential_drive(world, robot, camera):
    drv = MujocoDriver(world, _scene(world, robot, obstacle=False, table=False), camera)  # nothing to bump into
    r, b = float(robot.wheel_radius), float(robot.track)
    drv.send_wheels(np.array([1.5, 1.5]))            # v = r * 1.5 = 0.12 m/s straight ahead
    drv.wait_until(2.0)
    od = drv.read_odometry()
    assert od.x == pytest.approx(2.0 * r * 1.5, rel=0.03) and abs(od.y) < 1e-3 and abs(od.yaw) < 1e-3
    drv.send_wheels(np.array([-1.0, 1.0]))           # w = r * 2 / b = 0.4 rad/s on the spot
    drv.wait_until(4.0)
    od2 = drv.read_odometry()
    assert od2.yaw == pytest.approx(2.0 * r * 2.0 / b, rel=0.03)
    assert math.hypot(od2.x - od.x, od2.y - od.y) < 2e-3
    assert drv.read_joints().q[0] == pytest.approx(od2.yaw)
    drv.send_wheels(np.array([1.0, 1.0]))            # forward along the new heading only (non-holonomic)
    drv.wait_until(5.0)
    od3 = drv.read_odometry()
    step = np.array([od3.x - od2.x, od3.y - od2.y])
    heading = np.array([math.cos(od2.yaw), math.sin(od2.yaw)])
    assert np.linalg.norm(step) == pytest.approx(r * 1.0, rel=0.1)
    assert abs(step @ np.array([-heading[1], heading[0]])) < 0.1 * np.linalg.norm(step)


def test_arm_servo_stop_keeps_gripper(world, robot, camera):
    drv = MujocoDriver(world, _scene(world, robot, obstacle=False), camera)
    q0 = drv.read_joints().q
    qdot = np.array([0.0, 0.3, 0.0, -0.2, 0.0, 0.5])
    drv.send_joint_rates(qdot)
    drv.send_gripper(True)
    drv.wait_until(1.0)
    dq = drv.read_joints().q - q0
    np.testing.assert_allclose(dq[1:], qdot[1:], atol=0.03)
    drv.stop()
    q1 = drv.read_joints().q
    drv.wait_until(1.5)
    np.testing.assert_allclose(drv.read_joints().q, q1, atol=0.02)     # stopped
    assert np.max(np.abs(drv.sim.d.qvel[world.index.chain_dof])) < 0.02
    qdot_now, v, w = drv.commanded
    assert not qdot_now.any() and v == 0.0 and w == 0.0
    assert np.all(drv.sim.d.qpos[world.index.finger_qpos] < 0.005)              # gripper still closed


def test_grasp_attaches_and_lift_succeeds(world, robot, camera):
    probe = MujocoDriver(world, _scene(world, robot, obstacle=False), camera)
    e = probe.grip_position()                    # target centred between the open jaws
    drv = MujocoDriver(world, _scene(world, robot, target_pos=e, obstacle=False), camera)
    drv.wait_until(0.3)
    assert not drv.attached                      # open gripper: nothing attached
    drv.send_gripper(True)
    drv.wait_until(0.8)
    assert drv.attached and not drv.grasped
    z0 = drv.target_position()[2]
    drv.send_joint_rates(np.array([0.0, 0.0, -0.4, 0.0, 0.0, 0.0]))   # shoulder pitch up: lift
    drv.wait_until(1.8)
    drv.stop()
    drv.read_frame()
    np.testing.assert_allclose(drv.target_position() - drv.grip_position(), e - e, atol=0.02)  # carried
    assert drv.target_position()[2] - z0 >= float(drv.scene.lift_height)
    assert drv.grasped
    assert 1.0 < drv.t_grasp < 1.8
    drv.send_gripper(False)                      # opening releases; success stays latched
    drv.wait_until(2.3)
    assert not drv.attached and drv.grasped


def test_realtime_clock_catches_up(world, robot, camera):
    wall = [100.0]
    slept = []

    def sleep(dt):
        slept.append(dt)
        wall[0] += dt

    drv = MujocoDriver(world, _scene(world, robot, obstacle=False), camera, realtime=True, sleep=sleep,
                       wall=lambda: wall[0])
    wall[0] += 7.0                               # compiling: the clock has not started yet
    assert drv.now() == 0.0
    drv.wait_until(0.5)
    assert slept == [pytest.approx(0.5)] and drv.sim.time == pytest.approx(0.5, abs=0.006)
    wall[0] += 0.3                               # the loop computed for 0.3 s
    js = drv.read_joints()                       # the simulation caught up, holding the command
    assert js.t == pytest.approx(0.8, abs=0.006) and drv.now() == pytest.approx(0.8)
    drv.wait_until(0.7)                          # already past: no sleep
    assert len(slept) == 1


def test_deadman_ends_a_held_command_after_its_bound_in_simulated_time(world, robot, camera):
    """Armed, the simulated actuators execute a command for the bound only (here 0.4 s of a 2 s wait
    without a new command); unarmed, the same command runs the whole wait."""
    qdot = np.array([0.0, 0.3, 0.0, 0.0, 0.0, 0.0])
    r = float(robot.wheel_radius)
    moved, driven = {}, {}
    for armed in (True, False):
        drv = MujocoDriver(world, _scene(world, robot, obstacle=False), camera)
        if armed:
            drv.set_command_timeout(0.4)
        q0 = drv.read_joints().q[1]
        drv.send_joint_rates(qdot)
        drv.send_wheels(np.array([1.0, 1.0]))
        drv.wait_until(2.0)
        moved[armed] = drv.read_joints().q[1] - q0
        driven[armed] = drv.read_odometry().x
        qdot_now, v, w = drv.commanded
        if armed:
            assert not qdot_now.any() and v == 0.0 and w == 0.0 and drv.deadman_trips == 1
        else:
            assert qdot_now[1] == 0.3 and drv.deadman_trips == 0
    assert moved[True] == pytest.approx(0.3 * 0.4, abs=0.03)
    assert moved[False] == pytest.approx(0.3 * 2.0, abs=0.05)
    assert driven[True] == pytest.approx(r * 0.4, rel=0.25) and driven[False] == pytest.approx(r * 2.0, rel=0.1)


def test_deadman_in_real_time_stops_the_robot_while_the_loop_is_blocked(world, robot, camera):
    """Real time: the loop sends a command, then blocks for 3 s (wall clock) inside some call; when it
    comes back, the simulation has executed the command for the bound only, stopped at t + bound."""
    wall = [50.0]
    drv = MujocoDriver(world, _scene(world, robot, obstacle=False), camera, realtime=True, sleep=lambda dt: None,
                       wall=lambda: wall[0])
    drv.set_command_timeout(0.6)
    q0 = drv.read_joints().q[1]
    drv.send_joint_rates(np.array([0.0, 0.3, 0.0, 0.0, 0.0, 0.0]))
    wall[0] += 3.0                                # a hung call: nothing reaches the driver for 3 s
    js = drv.read_joints()
    assert js.t == pytest.approx(3.0, abs=0.011)
    assert js.q[1] - q0 == pytest.approx(0.3 * 0.6, abs=0.03)
    assert drv.deadman_trips == 1 and not drv.commanded[0].any()
