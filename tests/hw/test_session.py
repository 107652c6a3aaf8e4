"""``ariojax robot``: sim run with a log, its replay bit for bit, scenario loading, input errors."""

from pathlib import Path

import numpy as np
import pytest

from ariojax.cli import build_parser
from ariojax.params import PlannerParams
from ariojax.hw.session import color_model_for_rgba, load_robot_scenario

REPO = Path(__file__).resolve().parents[2]
STATIC = str(REPO / "scenarios" / "static_target.toml")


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
    n = int(round(1.5 / float(PlannerParams().dt_plan))) + 1          # ticks at 0, dt_plan, ..., 1.5 s
    assert "status: done (duration)" in out and f"per-cycle latency over {n} planned cycles" in out
    for stage in ("perception", "plan", "total"):
        line = next(x for x in out.splitlines() if x.startswith(stage))
        median, p99 = (float(v) for v in line.split()[1:3])
        assert 0 < median <= p99
    assert (tmp_path / "run" / "session.mcap").is_file()
    rc = _robot_cmd(["--driver", "replay", "--replay", str(tmp_path / "run")])
    out = capsys.readouterr().out
    assert rc == 0 and f"replay: {n} of {n} recorded commands reproduced bit for bit" in out


def test_scenario_files_and_names(robot):
    fam = load_robot_scenario(STATIC, robot, seed=0)
    assert fam.kind == "family" and fam.horizon_s == 20.0 and fam.p_ext is None
    again = load_robot_scenario("static_target", robot, seed=0)       # a shipped family by name
    assert np.array_equal(np.asarray(again.scene.target.path.p0), np.asarray(fam.scene.target.path.p0))
    other = load_robot_scenario(STATIC, robot, seed=1)
    assert not np.array_equal(np.asarray(other.scene.target.path.p0), np.asarray(fam.scene.target.path.p0))
    fixed = load_robot_scenario(REPO / "tests" / "hw" / "data" / "moving_target_exp1.toml", robot)
    assert fixed.kind == "fixed" and (fixed.width, fixed.height) == (80, 60)
    with pytest.raises(ValueError, match="no such family"):
        load_robot_scenario("no_such_family", robot)


def test_colour_model_tracks_the_target_colour():
    import cv2
    from ariojax.perception.tracker import back_project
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


def test_a_scenario_files_p_ext_passes_the_reach_check(robot, tmp_path):
    """The scenario's [p_ext] goes through the socket's own check (ariojax.hw.pext_server.validate_pose)."""
    lost = load_robot_scenario("target_lost", robot)
    assert lost.p_ext is not None and np.allclose(lost.p_ext, [0.39, 0.0, 0.82, 0.0, 0.3, 0.0])
    text = (REPO / "scenarios" / "target_lost.toml").read_text()
    bad = tmp_path / "far.toml"
    bad.write_text(text.replace("pose = [0.39, 0.0, 0.82, 0.0, 0.3, 0.0]", "pose = [3.0, 0.0, 0.82, 0.0, 0.3, 0.0]"))
    with pytest.raises(ValueError, match=r"far.toml: \[p_ext\] pose: .* beyond the arm's reach"):
        load_robot_scenario(bad, robot)


def _main(argv, monkeypatch):
    """ariojax.cli.main without its JAX set-up (that would move the test session's compilation cache)."""
    from ariojax import cli
    monkeypatch.setattr(cli, "_setup_jax", lambda: None)
    return cli.main(argv)


def _fake_loop_result(status, reason):
    from ariojax.hw.loop import LoopResult
    return LoopResult(status=status, reason=reason, cycles=1, planned=1, skipped=0, timings=np.zeros((1, 5)),
                      compile_s=0.1, log_path=None, grasped=None, last_mode=0)


@pytest.mark.parametrize("status, reason, code", [("done", "duration", 0), ("fault", "stale frame: x", 3),
                                                  ("interrupted", "interrupt: SIGINT (Ctrl-C)", 130)])
def test_exit_codes_done_fault_interrupted(status, reason, code, monkeypatch, capsys, tmp_path):
    """0 done, 3 robot fault (not 2: that is bad input), 130 interrupted; the driver is closed by the loop."""
    import ariojax.hw.loop
    closed = []
    monkeypatch.setattr(ariojax.hw.loop, "run_loop", lambda driver, *a, **k: (closed.append(driver.close()),
                                                                       _fake_loop_result(status, reason))[1])
    rc = _main(["robot", "--driver", "sim", "--scenario", STATIC, "--perception", "ground_truth", "--width", "80",
                "--height", "60"], monkeypatch)
    assert rc == code and f"status: {status} ({reason})" in capsys.readouterr().out and closed


@pytest.mark.parametrize("argv, code, message", [
    (["robot", "--driver", "replay", "--replay", "/no/such/log"], 2, "--replay /no/such/log: no session log"),
    (["robot", "--driver", "sim", "--scenario", STATIC, "--log", "FILE"], 2, "exists and is not a directory"),
    (["robot", "--driver", "sim", "--scenario", "/no/such.toml"], 2, "/no/such.toml: family file not found"),
    (["robot", "--driver", "sim", "--scenario", STATIC, "--pext-socket", "FILE"], 2, "not a socket"),
    (["sweep", "gap", "--out", "FILE", "--n", "1"], 2, "exists and is not a directory"),
])
def test_os_and_input_errors_are_one_line(argv, code, message, monkeypatch, capsys, tmp_path):
    (tmp_path / "file").write_text("x")
    argv = [str(tmp_path / "file") if a == "FILE" else a for a in argv]
    assert _main(argv, monkeypatch) == code
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    assert _main(["--debug", *argv], monkeypatch) == code              # --debug: the traceback too
    assert "Traceback (most recent call last)" in capsys.readouterr().err


def test_realsense_without_its_sdk_is_one_line(monkeypatch, capsys):
    import builtins
    real_import = builtins.__import__

    def no_sdk(name, *a, **k):
        if name == "pyrealsense2":
            raise ImportError("No module named 'pyrealsense2'")
        return real_import(name, *a, **k)
    monkeypatch.setattr(builtins, "__import__", no_sdk)
    assert _main(["robot", "--driver", "realsense", "--duration", "1"], monkeypatch) == 2
    err = capsys.readouterr().err
    assert "pyrealsense2 is not usable" in err and "Traceback" not in err


def test_disk_full_and_interrupt_exit_codes(monkeypatch, capsys):
    import errno
    import ariojax.hw.session
    for exc, code, text in ((OSError(errno.ENOSPC, "No space left on device"), 1, "No space left"),
                            (KeyboardInterrupt(), 130, "interrupted"), (OSError(errno.EADDRINUSE, "in use"), 2, "in use")):
        def boom(args, exc=exc):
            raise exc
        monkeypatch.setattr(ariojax.hw.session, "run_session", boom)
        assert _main(["robot"], monkeypatch) == code
        assert text in capsys.readouterr().err


def test_driver_choices_are_the_registry(capsys):
    """``--driver`` offers the names of ariojax.hw.session.DRIVERS, and every one is a constructor."""
    from ariojax.hw.session import DRIVERS
    robot_parser = build_parser()._subparsers._group_actions[0].choices["robot"]
    driver = next(a for a in robot_parser._actions if a.dest == "driver")
    assert tuple(driver.choices) == tuple(DRIVERS) == ("sim", "replay", "realsense")
    assert all(callable(make) for make in DRIVERS.values())
    with pytest.raises(SystemExit):
        build_parser().parse_args(["robot", "--driver", "nosuch"])
    assert "invalid choice" in capsys.readouterr().err
