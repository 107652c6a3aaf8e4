"""Fault injection: every fault ends in driver.stop() with zero velocity last, its reason in the log,
and every cycle recorded before it still in the (readable) log."""

import signal

import numpy as np

from ariojax.params import PlannerParams
from hw import log as hwlog
from hw.faults import Faults, FaultyDriver
from hw.loop import LoopConfig, run_loop
from hw.mujoco_driver import MujocoDriver
from hw.perceive import ground_truth_perception

ACTUATOR_CALLS = ("send_joint_rates", "send_wheels", "send_gripper", "stop")


def _run(faults, static_world, static_scenario, robot, camera, tmp_path, duration=4.0):
    inner = MujocoDriver(static_world, static_scenario.scene, camera)
    drv = FaultyDriver(inner, faults)
    res = run_loop(drv, PlannerParams(), robot, camera, ground_truth_perception(), LoopConfig(duration=duration),
                   log_dir=tmp_path, driver_name="sim+faults")
    return res, drv, inner, hwlog.read_log(tmp_path)


def _check_safe_stop(res, drv, inner, log, reason_prefix, fault_tick, status="fault"):
    assert res.status == status, res.reason
    assert res.reason.startswith(reason_prefix), res.reason
    # the robot was stopped and nothing moved it afterwards
    acts = [c for c in drv.calls if c in ACTUATOR_CALLS]
    assert acts[-1] == "stop"
    assert not drv.last_qdot.any() and not drv.last_wheels.any()
    qdot, v, w = inner.commanded
    assert not qdot.any() and v == 0.0 and w == 0.0
    # the log is complete up to the fault, with the reason
    assert log.complete
    cycles = [m.payload for m in log.topic(hwlog.TOPIC_CYCLE)]
    if fault_tick is None:  # the rule's own count decides the tick: every earlier cycle must be there
        fault_tick = cycles[-1]["cycle"]
    assert [c["cycle"] for c in cycles] == list(range(fault_tick + 1))
    assert cycles[-1]["reason"] == res.reason
    assert all(c["planned"] and c["command"] is not None for c in cycles[:min(fault_tick, 3)])
    depth_seqs = {m.sequence for m in log.topic(hwlog.TOPIC_DEPTH)}
    assert {c["cycle"] for c in cycles if c["planned"]} <= depth_seqs
    stops = [m.payload for m in log.topic(hwlog.TOPIC_EVENT) if m.payload["kind"] == "stop"]
    assert len(stops) == 1 and stops[0]["detail"] == res.reason
    last_exec = log.topic(hwlog.TOPIC_EXEC)[-1].payload
    assert last_exec["stop"] and not any(last_exec["qdot"]) and not any(last_exec["wheels"])


def test_dropped_frames_become_stale(static_world, static_scenario, robot, camera, tmp_path):
    res, drv, inner, log = _run(Faults(drop_from=4), static_world, static_scenario, robot, camera, tmp_path)
    # ticks 4 and 5 hold the command (0.25, 0.5 s without a frame), tick 6 is past two periods
    _check_safe_stop(res, drv, inner, log, "stale frame: no new frame", 6)
    cycles = [m.payload for m in log.topic(hwlog.TOPIC_CYCLE)]
    assert [c["planned"] for c in cycles[4:]] == [False, False, False]
    assert sum(m.payload["kind"] == "frame_dropped" for m in log.topic(hwlog.TOPIC_EVENT)) == 2


def test_stale_timestamp(static_world, static_scenario, robot, camera, tmp_path):
    res, drv, inner, log = _run(Faults(stale_at=5), static_world, static_scenario, robot, camera, tmp_path)
    _check_safe_stop(res, drv, inner, log, "stale frame: timestamp", 5)


def test_driver_exception(static_world, static_scenario, robot, camera, tmp_path):
    res, drv, inner, log = _run(Faults(raise_at=3), static_world, static_scenario, robot, camera, tmp_path)
    _check_safe_stop(res, drv, inner, log, "driver exception: RuntimeError: injected driver fault at tick 3", 3)


def test_nan_depth(static_world, static_scenario, robot, camera, tmp_path):
    res, drv, inner, log = _run(Faults(nan_depth_at=4), static_world, static_scenario, robot, camera, tmp_path)
    _check_safe_stop(res, drv, inner, log, "non-finite: frame.depth", 4)
    bad = hwlog.decode_image(log.topic(hwlog.TOPIC_DEPTH)[-1].payload)   # the bad frame itself is kept
    assert np.isnan(bad).any()


def test_nan_joints(static_world, static_scenario, robot, camera, tmp_path):
    res, drv, inner, log = _run(Faults(nan_joints_at=2), static_world, static_scenario, robot, camera, tmp_path)
    _check_safe_stop(res, drv, inner, log, "non-finite: joints.q", 2)


def test_depth_in_millimetres_is_a_boundary_error(static_world, static_scenario, robot, camera, tmp_path):
    res, drv, inner, log = _run(Faults(mm_depth_at=3), static_world, static_scenario, robot, camera, tmp_path)
    _check_safe_stop(res, drv, inner, log, "invalid input: frame.depth", 3)
    assert "metres" in res.reason


def test_frozen_camera_same_frame(static_world, static_scenario, robot, camera, tmp_path):
    res, drv, inner, log = _run(Faults(freeze_from=3), static_world, static_scenario, robot, camera, tmp_path)
    # tick 3 is the frame to be repeated; ticks 4, 5 repeat it: frozen at the 2nd repeat
    _check_safe_stop(res, drv, inner, log, "frozen camera: frame seq", 5)


def test_frozen_camera_same_pixels(static_world, static_scenario, robot, camera, tmp_path):
    res, drv, inner, log = _run(Faults(freeze_pixels_from=2), static_world, static_scenario, robot, camera,
                                tmp_path, duration=8.0)
    # 8 identical frames in a row while commanded to move (ticks with a zero command do not count)
    _check_safe_stop(res, drv, inner, log, "frozen camera: identical pixels", None)
    assert len(log.topic(hwlog.TOPIC_CYCLE)) >= 2 + 8 + 1


def test_missed_deadline(static_world, static_scenario, robot, camera, tmp_path):
    res, drv, inner, log = _run(Faults(delay_at=4, delay_s=0.9), static_world, static_scenario, robot, camera,
                                tmp_path)
    _check_safe_stop(res, drv, inner, log, "deadline: cycle started 0.900 s after its tick", 4)


def test_ctrl_c(static_world, static_scenario, robot, camera, tmp_path):
    res, drv, inner, log = _run(Faults(sigint_at=3), static_world, static_scenario, robot, camera, tmp_path)
    assert res.status == "interrupted" and res.reason.startswith("interrupt")
    acts = [c for c in drv.calls if c in ACTUATOR_CALLS]
    assert acts[-1] == "stop" and not drv.last_qdot.any()
    assert log.complete
    assert [m.payload["cycle"] for m in log.topic(hwlog.TOPIC_CYCLE)] == [0, 1, 2]
    stops = [m.payload for m in log.topic(hwlog.TOPIC_EVENT) if m.payload["kind"] == "stop"]
    assert stops[0]["detail"] == res.reason and stops[0]["data"]["status"] == "interrupted"


def test_ctrl_c_that_is_swallowed_still_stops_the_robot(static_world, static_scenario, robot, camera, tmp_path):
    """Code that catches and drops the KeyboardInterrupt (here the driver) must not lose the Ctrl-C: the
    loop remembers the signal and stops at the next iteration."""
    res, drv, inner, log = _run(Faults(sigint_swallowed_at=3), static_world, static_scenario, robot, camera,
                                tmp_path)
    assert res.status == "interrupted" and res.reason == "interrupt: SIGINT (Ctrl-C)"
    acts = [c for c in drv.calls if c in ACTUATOR_CALLS]
    assert acts[-1] == "stop" and not drv.last_qdot.any()
    assert "read_frame[4]" not in drv.calls                # no further tick
    assert log.complete


def test_signal_handlers_are_restored(static_world, static_scenario, robot, camera, tmp_path):
    before = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    _run(Faults(), static_world, static_scenario, robot, camera, tmp_path, duration=0.5)
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before


def test_log_survives_a_crash_mid_session(static_world, static_scenario, robot, camera, tmp_path):
    """A copy of the log file taken mid-run (as a killed process leaves it) holds every earlier cycle."""
    snapshots = {}

    def on_cycle(k, rec):
        if k in (3, 6):
            snapshots[k] = (tmp_path / hwlog.SESSION_FILE).read_bytes()

    inner = MujocoDriver(static_world, static_scenario.scene, camera)
    run_loop(inner, PlannerParams(), robot, camera, ground_truth_perception(), LoopConfig(duration=2.0),
             log_dir=tmp_path, on_cycle=on_cycle)
    for k, data in snapshots.items():
        p = tmp_path / f"crash{k}.mcap"
        p.write_bytes(data)
        c = hwlog.read_log(p)
        assert not c.complete
        assert [m.payload["cycle"] for m in c.topic(hwlog.TOPIC_CYCLE)] == list(range(k))
        assert len(c.topic(hwlog.TOPIC_SESSION)) == 1
        assert {m.sequence for m in c.topic(hwlog.TOPIC_DEPTH)} == set(range(k))
