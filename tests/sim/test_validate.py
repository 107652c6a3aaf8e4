"""Bad scenes give a clear ValueError naming the scene field, on the host, before any compilation."""

import dataclasses

import jax
import numpy as np
import pytest

from ariojax.sim.paths import PathKind, make_path
from ariojax.sim.scene import SceneSpec, build_world, make_body, make_scene, make_sensor, stack_scenes
from ariojax.sim.validate import validate_scenes


@pytest.fixture(scope="module")
def world():
    return build_world(SceneSpec(target_shape="capsule", obstacle_shapes=("box", "sphere")))


def _scene(world, obstacles=(), table_pos=(0.75, 0, 0.35), target_pos=(0.65, 0.0, 0.78), **kw):
    table = make_body("box", [0.25, 0.4, 0.35], pos=table_pos)
    target = make_body("capsule", [0.03, 0.05], rgba=(0.9, 0.1, 0.1, 1), pos=target_pos)
    return make_scene(world.spec, world.robot, target=target, table=table, obstacles=list(obstacles), **kw)


def test_a_good_scene_passes(world):
    validate_scenes(world, _scene(world, [make_body("box", [0.03, 0.03, 0.05], pos=(0.60, 0.15, 0.80))]))


def test_target_inside_an_obstacle(world):
    s = _scene(world, [None, make_body("sphere", [0.05], pos=(0.66, 0.01, 0.80))])
    with pytest.raises(ValueError, match=r"scene\.target is inside scene\.obstacles\[1\]"):
        validate_scenes(world, s)


def test_robot_starting_in_collision(world):
    # E is at (0.505, 0, 0.811) in the home pose: a box there hits the gripper
    s = _scene(world, [make_body("box", [0.04, 0.04, 0.04], pos=(0.50, 0.0, 0.81))])
    with pytest.raises(ValueError, match=r"robot starts in collision.*'(gripper|finger)_.*scene\.obstacles\[0\]"):
        validate_scenes(world, s)
    # a table pushed into the chassis (chassis front at x = 0.25)
    with pytest.raises(ValueError, match=r"robot starts in collision: robot geom 'base_chassis' penetrates scene\.table"):
        validate_scenes(world, _scene(world, table_pos=(0.45, 0, 0.35), target_pos=(0.40, 0.0, 0.78)))
    # the base turned and moved so that the mast touches an obstacle
    s = _scene(world, [make_body("box", [0.05, 0.05, 0.05], pos=(-1.0, 0.1, 0.5))], base=(-1.0, 0.0, np.pi))
    with pytest.raises(ValueError, match=r"scene\.base / scene\.q_arm: the robot starts in collision"):
        validate_scenes(world, s)


def test_nan_in_a_pose(world):
    good = _scene(world)
    bad_target = dataclasses.replace(good.target, path=make_path(PathKind.STATIC, (0.65, np.nan, 0.78)))
    with pytest.raises(ValueError, match=r"scene\.target\.path\.p0 has a non-finite value nan at index \[1\]"):
        validate_scenes(world, dataclasses.replace(good, target=bad_target))
    with pytest.raises(ValueError, match=r"scene\.base has a non-finite"):
        validate_scenes(world, dataclasses.replace(good, base=np.array([0.0, np.inf, 0.0], np.float32)))
    # in a batch the message names the scene index and the obstacle slot
    obs = good.obstacles
    bad = dataclasses.replace(good, obstacles=dataclasses.replace(
        obs, path=dataclasses.replace(obs.path, p1=np.asarray(obs.path.p1).copy())))
    bad.obstacles.path.p1[1, 2] = np.nan
    with pytest.raises(ValueError, match=r"scene\[1\]\.obstacles\[1\]\.path\.p1 has a non-finite"):
        validate_scenes(world, stack_scenes([good, bad]))


def test_range_errors_name_the_field(world):
    with pytest.raises(ValueError, match=r"scene\.sensor\.drop_p = 1\.5"):
        validate_scenes(world, _scene(world, sensor=make_sensor(drop_p=1.5)))
    with pytest.raises(ValueError, match=r"scene\.q_arm\[1\] = 3\.0 outside the joint range"):
        validate_scenes(world, _scene(world, q_arm=[0.0, 3.0, 1.9, -0.2, 0.0]))
    with pytest.raises(ValueError, match=r"scene\.obstacles\[0\]\.size .* must be positive"):
        validate_scenes(world, _scene(world, [make_body("box", [0.03, 0.0, 0.05], pos=(0.6, 0.15, 0.8))]))


def test_run_rejects_a_bad_scene_before_building_the_rollout(tmp_path, monkeypatch):
    """``ariojax run`` validates before it builds (and so compiles) the rollout."""
    import ariojax.sim.rollout as ro
    from ariojax.sim.episode import run_episode

    def boom(*a, **k):
        raise AssertionError("make_rollout called before validation")
    monkeypatch.setattr(ro, "make_rollout", boom)
    bad = tmp_path / "bad.toml"
    bad.write_text("""
[table]
size = [0.25, 0.4, 0.35]
pos = [0.75, 0.0, 0.35]
[target]
shape = "capsule"
size = [0.03, 0.05]
pos = [0.65, 0.0, 0.78]
[[obstacles]]
shape = "sphere"
size = [0.05]
pos = [0.66, 0.01, 0.80]
""")
    with pytest.raises(ValueError, match=r"scene\.target is inside scene\.obstacles\[0\]"):
        run_episode(bad, tmp_path / "out", log=lambda *_: None)
    assert not (tmp_path / "out" / "metrics.json").exists()
