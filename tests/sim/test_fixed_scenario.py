"""The fixed-valued scenario TOML (ariojax/sim/scenario.py): the shipped file and clear errors."""

from pathlib import Path

import numpy as np
import pytest

from ariojax.robot import load_robot_params
from ariojax.sim.paths import PathKind
from ariojax.sim.scenario import load_scenario, parse_scenario

ROOT = Path(__file__).resolve().parents[2]
ROBOT = load_robot_params()
BASE = {"target": {"shape": "capsule", "size": [0.03, 0.05], "pos": [0.65, 0.0, 0.78]}}


def test_static_target_file():
    sc = load_scenario(ROOT / "scenarios" / "static_target.toml", ROBOT)
    assert sc.spec.target_shape == "capsule" and sc.spec.obstacle_shapes == ()
    assert (sc.width, sc.height, sc.config.horizon_s) == (80, 60, 20.0)
    np.testing.assert_allclose(sc.scene.target.path.p0, [0.65, 0.0, 0.78], atol=1e-6)
    np.testing.assert_allclose(sc.scene.target.size, [0.03, 0.05, 0.0], atol=1e-6)
    np.testing.assert_allclose(sc.scene.table.size, [0.25, 0.40, 0.35], atol=1e-6)
    assert bool(sc.scene.table.active) and float(sc.scene.lift_height) == pytest.approx(0.05)
    np.testing.assert_allclose(sc.scene.q_arm, np.asarray(ROBOT.q_home)[1:], atol=1e-6)


def test_obstacles_paths_and_orientation():
    data = dict(BASE, obstacles=[
        {"shape": "box", "size": [0.02, 0.1, 0.05], "pos": [0.5, 0.3, 0.8], "rpy": [0.0, 0.0, np.pi / 2],
         "path": {"kind": "line", "p1": [0.5, -0.3, 0.8], "speed": 0.1, "t0": 1.0}},
        {"shape": "sphere", "size": [0.04], "pos": [0.6, 0.0, 1.0],
         "path": {"kind": "waypoints", "waypoints": [[0.6, 0.2, 1.0], [0.5, 0.2, 1.0]], "speed": 0.2}}],
        sensor={"noise_k": 0.01, "delay_ticks": 3}, timing={"cmd_latency": 0.3}, planner={"gamma": 6.0})
    sc = parse_scenario(data, ROBOT, "t.toml")
    assert sc.spec.obstacle_shapes == ("box", "sphere")
    assert int(sc.scene.obstacles.path.kind[0]) == PathKind.LINE
    assert int(sc.scene.obstacles.path.n_waypoints[1]) == 2
    np.testing.assert_allclose(sc.scene.obstacles.path.quat0[0], [np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)],
                               atol=1e-6)
    assert int(sc.scene.sensor.delay_ticks) == 3 and sc.config.max_delay_ticks >= 3
    assert float(sc.scene.cmd_latency) == pytest.approx(0.3) and float(sc.params.gamma) == 6.0


@pytest.mark.parametrize("data, match", [
    ({"target": dict(BASE["target"], colour=[1, 0, 0])}, r"t\.toml: target\.colour: unknown key"),
    ({"target": dict(BASE["target"], pos=[0.65, "a", 0.78])}, r"t\.toml: target\.pos\[1\]: must be a number, got 'a'"),
    ({"target": dict(BASE["target"], pos=[0.65, float("nan"), 0.78])}, r"target\.pos\[1\]: must be finite, got nan"),
    ({"target": dict(BASE["target"], shape="cylinder")}, r"target\.shape: unknown shape 'cylinder'"),
    ({"target": dict(BASE["target"], size=[0.03])}, r"target\.size: a capsule takes 2 numbers"),
    (dict(BASE, sensor={"drop": 0.1}), r"sensor\.drop: unknown key"),
    (dict(BASE, sensor={"delay_ticks": 1.5}), r"sensor\.delay_ticks: must be an integer, got 1\.5"),
    (dict(BASE, episode={"horizon_s": float("inf")}), r"episode\.horizon_s: must be finite"),
    (dict(BASE, extra={}), r"t\.toml: extra: unknown table"),
    ({"robot": {"base": [0, 0, 0]}}, r"target: missing"),
    (dict(BASE, obstacles=[{"shape": "box", "size": [0.1, 0.1, 0.1], "pos": [1, 0, 0],
                            "path": {"kind": "spiral"}}]), r"obstacles\[0\]\.path\.kind: unknown path kind 'spiral'"),
    (dict(BASE, planner={"gamma": -1.0}), r"PlannerParams\.gamma"),
])
def test_errors_name_file_key_and_value(data, match):
    with pytest.raises(ValueError, match=match):
        parse_scenario(data, ROBOT, "t.toml")


def test_file_errors(tmp_path):
    with pytest.raises(ValueError, match="scenario file not found"):
        load_scenario(tmp_path / "missing.toml", ROBOT)
    bad = tmp_path / "bad.toml"
    bad.write_text("[target\nshape = 1")
    with pytest.raises(ValueError, match=r"bad\.toml: not valid TOML"):
        load_scenario(bad, ROBOT)
