"""The simulator step (ariojax/sim/step.py): mocap poses, finger target, grasp update, hand-derived values.

The world: a capsule target, two box obstacle slots. The gripper frame G is placed by hand (identity
unless stated), so the grasp region is the finger extent of ario.xml in world coordinates: x in
[0.045, 0.115], z in [-0.012, 0.012], jaws along y, open_max 0.04 (tests/sim/test_grasp.py).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ariojax.sim import step
from ariojax.sim.grasp import FIT_TOL
from ariojax.sim.paths import PathKind, make_path
from ariojax.sim.scene import TABLE_PARK, SceneSpec, build_world, make_body, make_scene, park_position
from ariojax.sim.step import GraspState, GripFrame

f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
Q_ARM = [0.1, -1.2, 1.9, -0.4, 0.3]


@pytest.fixture(scope="module")
def world():
    return build_world(SceneSpec(target_shape="capsule", obstacle_shapes=("box", "box")))


@pytest.fixture(scope="module")
def sm(world):
    return step.step_model(world)


def _grip(pos=(0.0, 0.0, 0.0), yaw=0.0) -> GripFrame:
    c, s = np.cos(yaw), np.sin(yaw)
    return GripFrame(pos=f32(pos), rot=f32([[c, -s, 0], [s, c, 0], [0, 0, 1]]),
                     quat=f32([np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]))


def _scene(world, target_path=None, target_pos=(0.08, 0.0, 0.0), radius=0.03, obstacles=(), table=None):
    target = make_body("capsule", [radius, 0.05], rgba=(0.9, 0.1, 0.1, 1), pos=target_pos, path=target_path)
    return make_scene(world.spec, world.robot, target=target, table=table, obstacles=list(obstacles),
                      base=(0.2, -0.1, 0.3), q_arm=Q_ARM, lift_height=0.05)


def _attached(rel_pos=(0.1, 0.0, 0.0), z=0.5) -> GraspState:
    gs = step.initial_grasp()
    return GraspState(attached=jnp.asarray(True), released=jnp.asarray(False), rel_pos=f32(rel_pos),
                      rel_quat=f32([1, 0, 0, 0]), hold_pos=gs.hold_pos, hold_quat=gs.hold_quat, z_attach=f32(z))


poses = jax.jit(step.mocap_poses, static_argnums=0)


def test_line_obstacle_position_at_t_and_parked_slots(world, sm):
    # LINE from y = 0.3 to y = -0.3 at 0.2 m/s from t0 = 0.5: rests before t0, 0.2 m along at t = 1.5, holds at p1
    line = make_body("box", [0.03] * 3, path=make_path(PathKind.LINE, (0.5, 0.3, 0.8), p1=(0.5, -0.3, 0.8),
                                                       speed=0.2, t0=0.5))
    scene = _scene(world, obstacles=[line, None])
    gs, grip = step.initial_grasp(), _grip()
    for t, want in [(0.2, (0.5, 0.3, 0.8)), (1.5, (0.5, 0.1, 0.8)), (10.0, (0.5, -0.3, 0.8))]:
        p = poses(sm, scene, f32(t), gs, grip)
        np.testing.assert_allclose(p.pos[sm.obstacle_mocap[0]], want, atol=1e-6)
        np.testing.assert_allclose(p.pos[sm.obstacle_mocap[1]], park_position(1), atol=1e-6)   # inactive slot
        np.testing.assert_allclose(p.pos[sm.table_mocap], TABLE_PARK, atol=1e-6)               # no table
        np.testing.assert_allclose(p.pos[sm.target_mocap], (0.08, 0.0, 0.0), atol=1e-7)        # static target
    assert p.pos.shape == (world.mj_model.nmocap, 3) and p.quat.shape == (world.mj_model.nmocap, 4)


def test_target_turns_on_its_path_and_its_rotation_matches(world, sm):
    # yaw_rate 0.5 rad/s from quat0 = identity: at t = 2 s the target is turned 1 rad about z
    path = make_path(PathKind.STATIC, (0.6, 0.0, 0.8), yaw_rate=0.5)
    p = poses(sm, _scene(world, target_path=path), f32(2.0), step.initial_grasp(), _grip())
    np.testing.assert_allclose(p.target_quat, [np.cos(0.5), 0, 0, np.sin(0.5)], atol=1e-6)
    np.testing.assert_allclose(p.target_rot, [[np.cos(1), -np.sin(1), 0], [np.sin(1), np.cos(1), 0], [0, 0, 1]],
                               atol=1e-6)
    np.testing.assert_allclose(p.quat[sm.target_mocap], p.target_quat)


def test_attached_target_is_carried_and_a_released_one_held(world, sm):
    scene = _scene(world, target_pos=(0.6, 0.0, 0.8))
    grip = _grip(pos=(1.0, 2.0, 3.0), yaw=np.pi / 2)      # G's x axis = world y
    p = poses(sm, scene, f32(1.0), _attached(rel_pos=(0.1, 0.0, 0.0)), grip)
    np.testing.assert_allclose(p.target_pos, [1.0, 2.1, 3.0], atol=1e-6)
    np.testing.assert_allclose(p.target_quat, grip.quat, atol=1e-6)
    np.testing.assert_allclose(p.pos[sm.target_mocap], [1.0, 2.1, 3.0], atol=1e-6)
    held = GraspState(attached=jnp.asarray(False), released=jnp.asarray(True), rel_pos=f32([0.1, 0, 0]),
                      rel_quat=f32([1, 0, 0, 0]), hold_pos=f32([0.3, 0.2, 0.9]), hold_quat=f32([0, 0, 0, 1]),
                      z_attach=f32(0.8))
    p = poses(sm, scene, f32(1.0), held, grip)
    np.testing.assert_allclose(p.target_pos, [0.3, 0.2, 0.9])
    np.testing.assert_allclose(p.target_quat, [0, 0, 0, 1])


def test_finger_target():
    ft = lambda close, attached, half: float(step.finger_target(jnp.asarray(close), jnp.asarray(attached),  # noqa: E731
                                                                f32(half), 0.04))
    assert ft(False, False, 0.03) == pytest.approx(0.04)          # open
    assert ft(False, True, 0.03) == pytest.approx(0.04)           # opening an attached grasp
    assert ft(True, False, 0.03) == 0.0                           # closed on nothing: fully
    assert ft(True, True, 0.03) == pytest.approx(0.03)            # closed on the target: its half width
    assert ft(True, True, 0.05) == pytest.approx(0.04) and ft(True, True, -0.01) == 0.0   # clipped


def test_controls_drive_along_the_heading_and_set_the_fingers(world, sm):
    scene = _scene(world)
    p = poses(sm, scene, f32(0.0), _attached(), _grip())
    qdot = f32([0.7, 0.1, 0.2, 0.3, 0.4, 0.5])
    ctrl = step.substep_controls(sm, scene, _attached(), _grip(), p, qdot, f32(0.1), f32(-0.2), jnp.asarray(True),
                                 f32(np.pi / 2))
    np.testing.assert_allclose(ctrl[sm.base_xy_act], [0.0, 0.1], atol=1e-7)   # heading +y
    assert float(ctrl[sm.chain_act[0]]) == pytest.approx(-0.2)                # yaw rate w, not qdot[0]
    np.testing.assert_allclose(ctrl[sm.chain_act[1:]], qdot[1:])
    # attached upright capsule (radius 0.03) closed across its axis: the jaws stop at its radius
    np.testing.assert_allclose(ctrl[sm.finger_act], [0.03, 0.03], atol=1e-7)


def test_initial_joints_and_controls(world, sm):
    q = step.initial_qpos(sm, world.mj_model.qpos0, _scene(world))
    np.testing.assert_allclose(q[sm.base_xy_qpos], [0.2, -0.1], atol=1e-7)
    np.testing.assert_allclose(q[sm.chain_qpos], [0.3] + Q_ARM, atol=1e-7)
    np.testing.assert_allclose(q[sm.finger_qpos], [0.04, 0.04], atol=1e-7)
    ctrl = step.initial_ctrl(sm)
    np.testing.assert_allclose(ctrl[sm.finger_act], [0.04, 0.04], atol=1e-7)
    assert float(jnp.sum(jnp.abs(ctrl))) == pytest.approx(0.08)


def _update(gs, close, inside, t_pos=(0.3, 0.0, 0.7), rel_pos=(0.1, 0.0, 0.0)):
    return step.update_grasp(gs, jnp.asarray(close), jnp.asarray(inside), f32(rel_pos), f32([1, 0, 0, 0]),
                             f32(t_pos), f32([1, 0, 0, 0]))


def test_update_grasp_attaches_only_closed_and_inside_then_holds_and_releases():
    gs = step.initial_grasp()
    assert not bool(_update(gs, close=False, inside=True).attached)     # open jaws around it
    assert not bool(_update(gs, close=True, inside=False).attached)     # closed elsewhere
    gs = _update(gs, close=True, inside=True, t_pos=(0.3, 0.0, 0.7), rel_pos=(0.1, 0.0, 0.0))
    assert bool(gs.attached) and not bool(gs.released)
    np.testing.assert_allclose(gs.rel_pos, [0.1, 0, 0])
    assert float(gs.z_attach) == pytest.approx(0.7)
    # held while closed, whatever the region test says; the pose at attachment is kept
    gs = _update(gs, close=True, inside=False, t_pos=(0.3, 0.0, 0.9), rel_pos=(0.5, 0.5, 0.5))
    assert bool(gs.attached)
    np.testing.assert_allclose(gs.rel_pos, [0.1, 0, 0])
    assert float(gs.z_attach) == pytest.approx(0.7)
    # opening releases it where it is now
    gs = _update(gs, close=False, inside=True, t_pos=(0.35, 0.05, 0.9))
    assert not bool(gs.attached) and bool(gs.released)
    np.testing.assert_allclose(gs.hold_pos, [0.35, 0.05, 0.9])
    # it stays released (held there) while open; closing on it again attaches it anew
    gs = _update(gs, close=False, inside=True, t_pos=(0.0, 0.0, 0.0))
    assert bool(gs.released) and not bool(gs.attached)
    np.testing.assert_allclose(gs.hold_pos, [0.35, 0.05, 0.9])
    gs = _update(gs, close=True, inside=True, t_pos=(0.35, 0.05, 0.9))
    assert bool(gs.attached) and not bool(gs.released)
    assert float(gs.z_attach) == pytest.approx(0.9)


grasp_step = jax.jit(step.grasp_step, static_argnums=1)


def _grasp_once(world, sm, opening, close=True, target_pos=(0.08, 0.0, 0.0), radius=0.03):
    scene = _scene(world, target_pos=target_pos, radius=radius)
    grip = _grip()
    p = poses(sm, scene, f32(0.0), step.initial_grasp(), grip)
    return grasp_step(step.initial_grasp(), sm, scene, grip, p, f32(opening), jnp.asarray(close))


def test_grasp_step_attaches_a_target_the_closing_jaws_fit_within_tolerance(world, sm):
    # an upright capsule of radius 0.03 centred between the jaws at x = 0.08: attached while the jaw
    # opening o >= r - FIT_TOL, not once the jaws have closed past it
    gs = _grasp_once(world, sm, opening=0.04)
    assert bool(gs.attached)
    np.testing.assert_allclose(gs.rel_pos, [0.08, 0.0, 0.0], atol=1e-7)
    np.testing.assert_allclose(gs.rel_quat, [1, 0, 0, 0], atol=1e-7)
    assert bool(_grasp_once(world, sm, opening=0.03 - FIT_TOL + 2e-4).attached)
    assert not bool(_grasp_once(world, sm, opening=0.03 - FIT_TOL - 2e-4).attached)
    assert not bool(_grasp_once(world, sm, opening=0.04, close=False).attached)          # not commanded closed
    assert not bool(_grasp_once(world, sm, opening=0.04, target_pos=(0.08, 0.05, 0.0)).attached)  # beside the jaws
    assert not bool(_grasp_once(world, sm, opening=0.04, target_pos=(0.20, 0.0, 0.0)).attached)   # past the tips


def test_grasp_success_needs_the_lift_height():
    gs = _attached(z=0.5)
    assert bool(step.grasp_success(gs, f32([0, 0, 0.5 + 0.05 + 1e-4]), f32(0.05)))
    assert not bool(step.grasp_success(gs, f32([0, 0, 0.5 + 0.05 - 1e-4]), f32(0.05)))
    assert not bool(step.grasp_success(step.initial_grasp(), f32([0, 0, 1.0]), f32(0.05)))
