"""Replaying a recorded session reproduces the recorded commands bit for bit."""

import numpy as np

from ariojax.params import PlannerParams, replace
from ariojax.hw.faults import Faults, FaultyDriver
from ariojax.hw.loop import LoopConfig, run_loop
from ariojax.hw.mujoco_driver import MujocoDriver
from ariojax.hw.perceive import camshift_perception, ground_truth_perception
from ariojax.hw.replay import compare_commands, load_session, replay
from ariojax.hw.session import color_model_for_rgba


def _record(tmp_path, world, scenario, robot, camera, perception, faults=None, **cfg):
    drv = MujocoDriver(world, scenario.scene, camera, seed=1)
    if faults is not None:
        drv = FaultyDriver(drv, faults)
    p_ext = np.array([0.45, 0.0, 0.95, 0.0, 0.0, 0.0])   # a P_ext as the scenario / --p-ext would give
    params = replace(PlannerParams(), v_max=0.2)        # non-default params must be replayed too
    return run_loop(drv, params, robot, camera, perception, LoopConfig(**cfg), log_dir=tmp_path / "rec",
                    p_ext=p_ext, driver_name="sim")


def _exec_bits(msgs):
    """Exact command bits of exec messages, times rounded to the us (the simulator's clock drifts ~1e-14 s)."""
    return [(np.asarray(m["qdot"], np.float32).tobytes(), np.asarray(m["wheels"], np.float32).tobytes(),
             m["gripper"], m["stop"], round(m["t"], 6)) for m in msgs]


def test_replay_logged_targets_bit_exact(tmp_path, static_world, static_scenario, robot, camera):
    rec = _record(tmp_path, static_world, static_scenario, robot, camera, ground_truth_perception(), duration=3.0)
    assert rec.status == "done" and rec.planned >= 12
    res, drv, session, records = replay(tmp_path / "rec", "logged", log_dir=tmp_path / "rep")
    same = compare_commands(session, records)
    assert same == {"compared": len(session.cycles), "equal": len(session.cycles), "first_mismatch": None}
    assert res.status == rec.status and res.reason == rec.reason and res.planned == rec.planned
    # the commands sent to the (replayed) actuators are the recorded ones, at the recorded times
    replayed = load_session(tmp_path / "rep")
    assert _exec_bits(replayed.execs) == _exec_bits(session.execs)
    # and the StepInfo too
    for a, b in zip(session.cycles, replayed.cycles):
        assert a.record["info"] == b.record["info"]
    # a different PlannerParams would not reproduce them (the comparison can fail)
    changed = [dict(r, command=dict(r["command"], qdot=list(np.asarray(r["command"]["qdot"]) + 1e-7)))
               for r in records]
    assert compare_commands(session, changed)["equal"] < len(session.cycles) // 2


def test_replay_camshift_from_logged_colour_bit_exact(tmp_path, static_world, static_scenario, robot, camera):
    stage = camshift_perception(color_model_for_rgba(np.asarray(static_scenario.scene.target.rgba)))
    rec = _record(tmp_path, static_world, static_scenario, robot, camera, stage, duration=2.5, color_every=1)
    assert rec.status == "done"
    session = load_session(tmp_path / "rec")
    assert all(c.color is not None for c in session.cycles)
    assert any(c.record["target"]["found"] for c in session.cycles)
    res, drv, session, records = replay(tmp_path / "rec", "camshift")
    assert compare_commands(session, records)["equal"] == len(session.cycles)
    for a, b in zip(session.cycles, records):
        assert _same_target(a.record["target"], b["target"])  # CamShift re-ran on the logged colour images


def _same_target(logged: dict, replayed: dict) -> bool:
    return (logged["found"] == bool(replayed["found"])
            and all(np.float32(x) == np.float32(y) for k in ("uv", "wh") for x, y in zip(logged[k], replayed[k]))
            and all(np.float32(logged[k]) == np.float32(replayed[k]) for k in ("d", "phi", "theta")))


def test_replay_reproduces_a_fault(tmp_path, static_world, static_scenario, robot, camera):
    rec = _record(tmp_path, static_world, static_scenario, robot, camera, ground_truth_perception(),
                  faults=Faults(drop_from=5), duration=4.0)
    assert rec.status == "fault" and rec.reason.startswith("stale frame")
    res, drv, session, records = replay(tmp_path / "rec", "logged")
    assert (res.status, res.reason) == (rec.status, rec.reason)
    assert compare_commands(session, records)["equal"] == len(session.cycles)
    assert drv.sent[-1] == {"t": drv.sent[-1]["t"], "stop": True}
