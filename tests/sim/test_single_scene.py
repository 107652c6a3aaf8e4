"""A single scene is a family of fixed values (ariojax.sim.episode.load_scenario): the shipped one, obstacles
and paths, the run settings it implies, and errors that name the file, the key and the value."""

from pathlib import Path

import numpy as np
import pytest

from ariojax.robot import load_robot_params
from ariojax.sim.episode import load_scenario
from ariojax.sim.paths import PathKind

ROOT = Path(__file__).resolve().parents[2]
ROBOT = load_robot_params()
TARGET = """
[target]
shape = "capsule"
size = [0.03, 0.05]
pos = [0.65, 0.0, 0.78]
"""


def _file(tmp_path, text, name="t.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_static_target_fixed_file():
    sc = load_scenario("static_target_fixed", ROBOT, seed=5)
    # the shipped file: the repository's, or its installed copy (a non-editable install)
    shipped = ROOT / "scenarios" / "static_target_fixed.toml"
    assert sc.family.is_fixed and Path(sc.source).name == shipped.name
    assert Path(sc.source).read_text() == shipped.read_text()
    assert sc.spec.target_shape == "capsule" and sc.spec.obstacle_shapes == ()
    assert (sc.width, sc.height, sc.config.horizon_s, sc.seed) == (80, 60, 20.0, 5)
    np.testing.assert_allclose(sc.scene.target.path.p0, [0.65, 0.0, 0.78], atol=1e-6)
    np.testing.assert_allclose(sc.scene.target.size, [0.03, 0.05, 0.0], atol=1e-6)
    np.testing.assert_allclose(sc.scene.table.size, [0.25, 0.40, 0.35], atol=1e-6)
    assert bool(sc.scene.table.active) and float(sc.scene.lift_height) == pytest.approx(0.05)
    np.testing.assert_allclose(sc.scene.q_arm, np.asarray(ROBOT.q_home)[1:], atol=1e-6)
    other = load_scenario("static_target_fixed", ROBOT, seed=6)          # fixed values: the seed changes nothing
    np.testing.assert_array_equal(np.asarray(other.scene.target.path.p0), np.asarray(sc.scene.target.path.p0))


def test_obstacles_paths_and_orientation(tmp_path):
    path = _file(tmp_path, TARGET + """
[[obstacles]]
shape = "box"
size = [0.02, 0.1, 0.05]
pos = [0.5, 0.3, 0.8]
rpy = [0.0, 0.0, 1.5707963267948966]
motion = {kind = "line", delta = [0.0, -0.6, 0.0], speed = 0.1, t0 = 1.0}

[[obstacles]]
shape = "sphere"
size = [0.04]
pos = [0.6, 0.0, 1.0]
motion = {kind = "waypoints", waypoint_offsets = [[0.0, 0.2, 0.0], [-0.1, 0.2, 0.0]], speed = 0.2}

[sensor]
noise_k = 0.01
delay_ticks = 3

[timing]
cmd_latency = 0.3
""")
    sc = load_scenario(path, ROBOT, horizon_s=2.0, width=40, height=30)
    assert sc.spec.obstacle_shapes == ("box", "sphere") and sc.family.is_fixed
    obs = sc.scene.obstacles.path
    assert int(obs.kind[0]) == PathKind.LINE and int(obs.kind[1]) == PathKind.WAYPOINTS
    np.testing.assert_allclose(obs.p1[0], [0.5, -0.3, 0.8], atol=1e-6)
    assert int(obs.n_waypoints[1]) == 2
    np.testing.assert_allclose(obs.waypoints[1], [[0.6, 0.2, 1.0], [0.5, 0.2, 1.0]], atol=1e-6)
    np.testing.assert_allclose(obs.quat0[0], [np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)], atol=1e-6)
    assert int(sc.scene.sensor.delay_ticks) == 3 and sc.config.max_delay_ticks >= 3
    assert float(sc.scene.cmd_latency) == pytest.approx(0.3)
    assert (sc.config.horizon_s, sc.width, sc.height) == (2.0, 40, 30)


@pytest.mark.parametrize("text, match", [
    (TARGET.replace("[target]", "[target]\ncolour = [1, 0, 0]"),
     r"t\.toml: target\.colour: unknown key \(value \[1, 0, 0\]"),
    (TARGET.replace("0.65, 0.0", "0.65, 'a'"), r"t\.toml: target\.pos\[1\]: expected a number, got 'a'"),
    (TARGET.replace("0.65, 0.0", "0.65, nan"), r"t\.toml: target\.pos\[1\]: must be finite, got nan"),
    (TARGET.replace('"capsule"', '"cylinder"'), r"t\.toml: target\.shape: unknown shape 'cylinder'"),
    (TARGET.replace("[0.03, 0.05]", "[0.03]"), r"t\.toml: target\.size: expected 2 values, got 1 \(\[0\.03\]\)"),
    (TARGET + "[sensor]\ndrop = 0.1\n", r"t\.toml: sensor\.drop: unknown key \(value 0\.1"),
    (TARGET + "[sensor]\ndelay_ticks = 1.5\n", r"t\.toml: sensor\.delay_ticks: must be an integer, got 1\.5"),
    (TARGET + "[sensor]\nmiss_p = 2.0\n", r"t\.toml: sensor\.miss_p: 2\.0 is outside the allowed range \[0\.0, 1\.0\]"),
    (TARGET + "[timing]\ncmd_latency = 9.0\n", r"t\.toml: timing\.cmd_latency: 9\.0 is outside the allowed range"),
    (TARGET + "[family]\nhorizon_s = inf\n", r"t\.toml: family\.horizon_s: must be finite, got inf"),
    (TARGET + "[episode]\nwidth = 80\n", r"t\.toml: <top level>\.episode: unknown key \(value \{'width': 80\}"),
    ("[robot]\nbase = [0, 0, 0]\n", r"t\.toml: target: missing"),
    (TARGET + "[target.motion]\nkind = \"spiral\"\n", r"t\.toml: target\.motion\.kind: unknown motion 'spiral'"),
], ids=["unknown-key", "type", "nan", "shape", "size", "sensor-key", "integer", "probability", "latency",
        "horizon", "episode-table", "no-target", "motion"])
def test_errors_name_file_key_and_value(tmp_path, text, match):
    path = _file(tmp_path, text)
    with pytest.raises(ValueError, match=match):
        load_scenario(path, ROBOT)


def test_file_errors(tmp_path):
    with pytest.raises(ValueError, match="family file not found"):
        load_scenario(tmp_path / "missing.toml", ROBOT)
    with pytest.raises(ValueError, match=r"no_such_family: no such family file, and not a shipped family \(known: "
                                         r"clutter, .*static_target, static_target_fixed"):
        load_scenario("no_such_family", ROBOT)
    bad = _file(tmp_path, "[target\nshape = 1", "bad.toml")
    with pytest.raises(ValueError, match=r"bad\.toml: not valid TOML"):
        load_scenario(bad, ROBOT)
