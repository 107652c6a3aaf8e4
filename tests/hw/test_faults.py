"""Fault injection: every fault ends in driver.stop() with zero velocity last, its reason in the log,
and every cycle recorded before it still in the (readable) log. The stop path itself: a failing log at
the start, mid-session, inside the stop path and at close, a failing stop, set-up errors; a late
command is dropped; the deadman stops the robot while a driver call hangs."""

import dataclasses
import json
import signal

import numpy as np
import pytest

from ariojax.params import PlannerParams
from ariojax.hw import log as hwlog
from ariojax.hw.driver import CameraRobotDriver, KinematicRobot
from ariojax.hw.faults import FailingLog, Faults, FaultyDriver, SyntheticCamera
from ariojax.hw.loop import LoopConfig, run_loop
from ariojax.hw.mujoco_driver import MujocoDriver
from ariojax.hw.perceive import ground_truth_perception, logged_perception, not_found
from ariojax.hw.watchdog import WatchdogConfig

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
    depth_times = {m.log_time for m in log.topic(hwlog.TOPIC_DEPTH)}   # a tick's messages share its log time
    assert {m.log_time for m in log.topic(hwlog.TOPIC_CYCLE) if m.payload["planned"]} <= depth_times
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
        assert {m.log_time for m in c.topic(hwlog.TOPIC_DEPTH)} == {m.log_time for m in c.topic(hwlog.TOPIC_CYCLE)}


# ----------------------------------------------------------------------------- the stop path

def _log_failure_run(monkeypatch, capsys, static_world, static_scenario, robot, camera, tmp_path, fails,
                     sticky=True, fail_close=False, duration=2.0):
    """A session whose log disk fails where ``fails(index, topic, payload)`` says (ariojax.hw.faults.FailingLog)."""
    logs = []

    def writer(directory, fsync=True):
        logs.append(FailingLog(directory, fails, sticky=sticky, fail_close=fail_close))
        return logs[-1]
    monkeypatch.setattr(hwlog, "SessionWriter", writer)
    inner = MujocoDriver(static_world, static_scenario.scene, camera)
    drv = FaultyDriver(inner, Faults())
    res = run_loop(drv, PlannerParams(), robot, camera, ground_truth_perception(), LoopConfig(duration=duration),
                   log_dir=tmp_path, driver_name="sim+failing log")
    return res, drv, inner, logs[0], capsys.readouterr().err


def _stopped_and_closed(drv, inner):
    acts = [c for c in drv.calls if c in ACTUATOR_CALLS]
    assert acts[-1] == "stop" and drv.calls[-1] == "close"          # stopped, then closed, nothing after
    assert drv.calls.index("stop", drv.calls.index("set_command_timeout")) < len(drv.calls)
    qdot, v, w = inner.commanded
    assert not qdot.any() and v == 0.0 and w == 0.0


def test_log_failing_at_the_start_stops_the_robot(monkeypatch, capsys, static_world, static_scenario, robot,
                                                  camera, tmp_path):
    res, drv, inner, log, err = _log_failure_run(monkeypatch, capsys, static_world, static_scenario, robot, camera,
                                                 tmp_path, lambda i, topic, p: True)
    assert res.status == "fault" and res.reason.startswith("log error: OSError: [Errno 28]"), res.reason
    _stopped_and_closed(drv, inner)
    assert "send_joint_rates" not in drv.calls and res.cycles == 0   # it never moved
    assert f"session fault: {res.reason}" in err and "the robot was stopped" in err


def test_log_failing_mid_session_stops_the_robot(monkeypatch, capsys, static_world, static_scenario, robot, camera,
                                                 tmp_path):
    """The disk fills up mid-cycle (at a cycle record, after that cycle's images, from the 11th message
    on): the loop stops the robot, closes everything, says why on stderr, and the file keeps every
    commit before the failure (not the failing cycle's images), readable by the stock reader."""
    from mcap.reader import make_reader

    from ariojax.viz import decoder_factories
    res, drv, inner, log, err = _log_failure_run(monkeypatch, capsys, static_world, static_scenario, robot, camera,
                                                 tmp_path, lambda i, topic, p: i >= 10 and topic == hwlog.TOPIC_CYCLE)
    assert res.status == "fault" and res.reason.startswith("log error:"), res.reason
    assert "send_joint_rates" in drv.calls                          # it was moving when the log failed
    _stopped_and_closed(drv, inner)
    assert "the session log failed: OSError" in err and "the stop was not logged" in err
    with open(tmp_path / hwlog.SESSION_FILE, "rb") as f:
        msgs = [(ch.topic, d) for _, ch, _, d in make_reader(f, decoder_factories=decoder_factories())
                .iter_decoded_messages()]
    assert [t for t, _ in msgs] == [t for t, _ in log.written][:len(msgs)]
    assert log.written[len(msgs)][0] == hwlog.TOPIC_DEPTH              # the failing cycle's images: not kept
    cycles = [p["cycle"] for t, p in msgs if t == hwlog.TOPIC_CYCLE]
    assert cycles and cycles == list(range(len(cycles))) and res.cycles == len(cycles) + 1


def test_log_failing_inside_the_stop_path(monkeypatch, capsys, static_world, static_scenario, robot, camera,
                                          tmp_path):
    """Only the stop's own records fail: the robot is stopped first anyway, the reason goes to stderr."""
    def stop_records(i, topic, p):
        return (topic == hwlog.TOPIC_EXEC and p.get("stop")) or (topic == hwlog.TOPIC_EVENT and p["kind"] == "stop")
    res, drv, inner, log, err = _log_failure_run(monkeypatch, capsys, static_world, static_scenario, robot, camera,
                                                 tmp_path, stop_records, sticky=False)
    assert res.status == "done" and res.reason == "duration"
    _stopped_and_closed(drv, inner)
    assert "session done: duration" in err and "the stop was not logged" in err
    assert not any(t == hwlog.TOPIC_EVENT and p["kind"] == "stop" for t, p in log.written)


def test_log_failing_at_close_still_closes_the_driver(monkeypatch, capsys, static_world, static_scenario, robot,
                                                      camera, tmp_path):
    res, drv, inner, log, err = _log_failure_run(monkeypatch, capsys, static_world, static_scenario, robot, camera,
                                                 tmp_path, lambda i, topic, p: False, fail_close=True, duration=1.0)
    assert res.status == "done"
    _stopped_and_closed(drv, inner)
    assert "closing the session log failed: OSError" in err
    assert hwlog.read_log(tmp_path).topic(hwlog.TOPIC_CYCLE)          # kept up to the last commit


class _StopFailsOnce(FaultyDriver):
    """driver.stop() raises the first time it is called after the session started."""

    def __init__(self, inner):
        super().__init__(inner, Faults())
        self.stops = 0

    def stop(self):
        self.stops += 1
        if self.stops == 2:
            self.calls.append("stop (raised)")
            raise RuntimeError("CAN bus timeout")
        super().stop()


def test_a_failing_stop_is_retried_and_the_driver_closed(static_world, static_scenario, robot, camera, tmp_path):
    inner = MujocoDriver(static_world, static_scenario.scene, camera)
    drv = _StopFailsOnce(inner)
    res = run_loop(drv, PlannerParams(), robot, camera, ground_truth_perception(), LoopConfig(duration=1.0),
                   log_dir=tmp_path)
    assert res.status == "done" and drv.stops == 3
    _stopped_and_closed(drv, inner)
    stop = [m.payload for m in hwlog.read_log(tmp_path).topic(hwlog.TOPIC_EVENT) if m.payload["kind"] == "stop"][0]
    assert stop["data"]["stop_error"] is None                         # the retry worked


def test_setup_errors_still_stop_and_close(static_world, static_scenario, robot, camera, tmp_path):
    """An error before the first tick (here the log directory is a file) is raised, after stop and close."""
    inner = MujocoDriver(static_world, static_scenario.scene, camera)
    drv = FaultyDriver(inner, Faults())
    (tmp_path / "file").write_text("x")
    with pytest.raises(OSError):
        run_loop(drv, PlannerParams(), robot, camera, ground_truth_perception(), LoopConfig(duration=1.0),
                 log_dir=tmp_path / "file")
    assert drv.calls == ["stop", "close"]

    class NoDeadman:   # a driver written before the deadman was part of the protocol
        def __init__(self):
            self.calls = []

        def now(self):
            return 0.0

        def stop(self):
            self.calls.append("stop")

        def close(self):
            self.calls.append("close")
    old = NoDeadman()
    with pytest.raises(ValueError, match="set_command_timeout"):
        run_loop(old, PlannerParams(), robot, camera, ground_truth_perception(), LoopConfig(duration=1.0))
    assert old.calls == ["stop", "close"]
    with pytest.raises(ValueError, match="beyond the arm's reach"):   # P_ext passes the same check as the socket's
        run_loop(FaultyDriver(inner, Faults()), PlannerParams(), robot, camera, ground_truth_perception(),
                 LoopConfig(duration=1.0), p_ext=np.array([3.0, 0, 0.9, 0, 0, 0]))


def test_a_late_command_is_dropped_and_logged(static_world, static_scenario, robot, camera, tmp_path):
    """Perception at tick 3 takes 0.3 s of driver time (> 1 planner period): that tick's command is
    not executed (zero velocity goes out instead, logged as a command_dropped event); the next one is."""
    inner = MujocoDriver(static_world, static_scenario.scene, camera)
    drv = FaultyDriver(inner, Faults())
    base = ground_truth_perception()

    def slow(state, frame, cam):
        if drv.tick == 3:
            inner.wait_until(inner.now() + 0.3)
        return base.fn(state, frame, cam)
    perception = dataclasses.replace(base, fn=slow)
    res = run_loop(drv, PlannerParams(), robot, camera, perception, LoopConfig(duration=2.0), log_dir=tmp_path)
    assert res.status == "done", res.reason
    log = hwlog.read_log(tmp_path)
    cycles = {m.payload["cycle"]: m.payload for m in log.topic(hwlog.TOPIC_CYCLE)}
    assert cycles[3]["dropped"].startswith("command late: ready 0.30") and cycles[3]["t_ready"] > cycles[3]["now"]
    assert all(c["dropped"] is None for k, c in cycles.items() if k != 3), {k: (c["dropped"], c["now"], c["t_tick"]) for k, c in cycles.items() if c["dropped"] and k != 3}
    (ev,) = [m.payload for m in log.topic(hwlog.TOPIC_EVENT) if m.payload["kind"] == "command_dropped"]
    assert ev["detail"] == cycles[3]["dropped"]
    assert any(cycles[3]["command"]["qdot"])                          # it would have moved the arm
    execs = [m.payload for m in log.topic(hwlog.TOPIC_EXEC) if not m.payload["stop"]]
    after = [e for e in execs if e["cycle"] == 3]
    assert after and all(not any(e["qdot"]) and not any(e["wheels"]) for e in after)   # held still instead
    later = [e for e in execs if e["cycle"] > 3]
    assert later and any(any(e["qdot"]) for e in later)               # the next command in time is executed


def test_the_deadman_stops_the_robot_while_a_driver_call_hangs(robot, camera):
    """A wall-clock session (synthetic camera, dry-run actuators with the deadman thread) whose
    read_frame blocks for ever at tick 3: the actuators stop within the bound (2 execution periods) of
    the last command while the call is still blocked; released, the loop ends in a driver fault."""
    import threading
    import time
    clock = time.monotonic
    act = KinematicRobot(np.asarray(robot.q_home), np.asarray(robot.q_min), np.asarray(robot.q_max),
                         float(robot.wheel_radius), float(robot.track), clock)
    drv = FaultyDriver(CameraRobotDriver(SyntheticCamera(camera, clock), act), Faults(hang_at=3))
    relaxed = WatchdogConfig(deadline_periods=8.0, max_missed=100, max_overrun_periods=100.0,
                             command_deadline_periods=100.0)   # a loaded machine must not stop it first
    cfg = LoopConfig(duration=30.0, watchdog=relaxed)
    bound = cfg.deadman_periods * 0.3
    out = {}
    loop = threading.Thread(target=lambda: out.setdefault("res", run_loop(
        drv, PlannerParams(), robot, camera, logged_perception(lambda: not_found(camera)), cfg,
        p_ext=np.array([0.45, 0.2, 0.7, 0.0, 0.0, 0.0]))), daemon=True)
    loop.start()
    try:
        assert drv.hanging.wait(60.0), "the loop never reached the hung call"
        t_hang = clock()
        assert act.commanded[0].any(), "the arm should be moving toward P_ext when the call hangs"
        while act.commanded[0].any() and clock() - t_hang < bound + 2.0:
            time.sleep(0.01)
        t_stop = clock()
        assert not act.commanded[0].any() and not act.commanded[1].any()
        assert t_stop - act.last_command_t <= bound + 0.4             # within the bound (+ thread wake-up)
        assert loop.is_alive() and not drv._released.is_set()         # while the call is still blocked
        assert act.deadman_trips == 1
    finally:
        drv.release()
        loop.join(30.0)
    res = out["res"]
    assert res.status == "fault" and res.reason == "driver exception: RuntimeError: injected hung call at tick 3 released"
    assert drv.calls[-1] == "close"


def test_ctrl_c_during_a_log_write_does_not_cut_the_write(monkeypatch, static_world, static_scenario, robot, camera,
                                                           tmp_path):
    """SIGINT arrives inside a log write: the write finishes, then the session is interrupted and the log
    is complete, with its stop record (a KeyboardInterrupt mid-write would leave a half-written record)."""
    import signal as _signal
    real = hwlog.SessionWriter

    class Interrupted(real):
        n = 0
        cut = None

        def write(self, topic, t, payload):
            Interrupted.n += 1
            if Interrupted.n == 12:
                Interrupted.cut = (topic, json.loads(hwlog.encode_json(payload)) if isinstance(payload, dict)
                                   else hwlog.as_dict(payload))
                _signal.raise_signal(_signal.SIGINT)      # the handler runs here, inside the write
            super().write(topic, t, payload)
    monkeypatch.setattr(hwlog, "SessionWriter", Interrupted)
    inner = MujocoDriver(static_world, static_scenario.scene, camera)
    drv = FaultyDriver(inner, Faults())
    res = run_loop(drv, PlannerParams(), robot, camera, ground_truth_perception(), LoopConfig(duration=3.0),
                   log_dir=tmp_path)
    assert res.status == "interrupted" and res.reason == "interrupt: SIGINT (Ctrl-C)"
    _stopped_and_closed(drv, inner)
    log = hwlog.read_log(tmp_path)
    assert log.complete and log.error is None and len(log.messages) >= 12
    assert (log.messages[11].topic, hwlog.as_dict(log.messages[11].payload)) == Interrupted.cut   # it finished
    assert [m.payload["kind"] for m in log.topic(hwlog.TOPIC_EVENT)][-1] == "stop"
