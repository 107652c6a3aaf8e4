"""``ariojax robot``: sim run with a log, its replay bit for bit, scenario loading, input errors."""

from pathlib import Path

import numpy as np
import pytest

from ariojax.cli import build_parser
from hw.session import color_model_for_rgba, load_robot_scenario

REPO = Path(__file__).resolve().parents[2]
STATIC = str(REPO / "scenarios" / "static_target_family.toml")


def _robot_cmd(argv):
    """Parse and run ``ariojax robot ...`` in-process (main() would reconfigure JAX's cache for the session)."""
    args = build_parser().parse_args(["robot", *argv])
    return args.func(args)


def test_cli_sim_session_then_replay_bit_exact(tmp_path, capsys):
    rc = _robot_cmd(["--driver", "sim", "--scenario", STATIC, "--perception", "ground_truth", "--duration", "1.5",
                     "--width", "80", "--height", "60", "--log", str(tmp_path / "run"),
                     "--p-ext", "0.45,0,0.95,0,0,0"])
    out = capsys.readouterr().out
    assert rc == 0, out
    assert "status: done (duration)" in out and "per-cycle latency over 7 planned cycles" in out
    for stage in ("perception", "plan", "total"):
        line = next(x for x in out.splitlines() if x.startswith(stage))
        median, p99 = (float(v) for v in line.split()[1:3])
        assert 0 < median <= p99
    assert (tmp_path / "run" / "session.mcap").is_file()
    rc = _robot_cmd(["--driver", "replay", "--replay", str(tmp_path / "run")])
    out = capsys.readouterr().out
    assert rc == 0 and "replay: 7 of 7 recorded commands reproduced bit for bit" in out


def test_scenario_files_and_names(robot):
    fam = load_robot_scenario(STATIC, robot, seed=0)
    assert fam.kind == "family" and fam.horizon_s == 20.0 and fam.p_ext is None
    again = load_robot_scenario("static_target_family", robot, seed=0)       # a shipped family by name
    assert np.array_equal(np.asarray(again.scene.target.path.p0), np.asarray(fam.scene.target.path.p0))
    other = load_robot_scenario(STATIC, robot, seed=1)
    assert not np.array_equal(np.asarray(other.scene.target.path.p0), np.asarray(fam.scene.target.path.p0))
    fixed = load_robot_scenario(REPO / "tests" / "hw" / "data" / "moving_target_exp1.toml", robot)
    assert fixed.kind == "fixed" and (fixed.width, fixed.height) == (80, 60)
    with pytest.raises(ValueError, match="no such family"):
        load_robot_scenario("no_such_family", robot)


def test_colour_model_tracks_the_target_colour():
    import cv2
    from ariojax.perception import back_project
    model = color_model_for_rgba([0.9, 0.1, 0.1, 1.0])
    img = np.zeros((4, 8, 3), np.uint8)
    img[:, :4] = (26, 26, 230)    # the target's flat colour (BGR)
    img[:, 4:] = (76, 107, 140)   # the table
    bp = back_project(model, img)
    assert bp[:, :4].min() == 255 and bp[:, 4:].max() == 0
    with pytest.raises(ValueError, match="too grey"):
        color_model_for_rgba([0.5, 0.5, 0.5, 1.0])
    del cv2


@pytest.mark.parametrize("argv, message", [
    (["--driver", "sim"], "--scenario"),
    (["--driver", "sim", "--scenario", STATIC, "--p-ext", "9,0,0,0,0,0"], "--p-ext"),
    (["--driver", "replay"], "--replay"),
])
def test_cli_input_errors_name_the_option(argv, message):
    with pytest.raises(ValueError, match=message):
        _robot_cmd(argv)
