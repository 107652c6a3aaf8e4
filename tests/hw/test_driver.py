"""ariojax.hw.driver: the Deadman timer thread and the dry-run actuators' command timeout (wall clock, no JAX)."""

import threading
import time

import numpy as np
import pytest

from ariojax.hw.driver import CameraRobotDriver, Deadman, KinematicRobot, check_timeout


def _robot():
    return KinematicRobot(np.zeros(6), -np.full(6, 3.0), np.full(6, 3.0), 0.05, 0.3, time.monotonic)


def _wait(pred, timeout=3.0):
    t_end = time.monotonic() + timeout
    while not pred() and time.monotonic() < t_end:
        time.sleep(0.005)
    return pred()


def test_deadman_fires_once_after_the_bound_and_a_fresh_feed_rearms_it():
    fired = []
    dm = Deadman(lambda: fired.append(time.monotonic()))
    try:
        dm.arm(0.15)
        t0 = time.monotonic()
        dm.feed(True)
        assert _wait(lambda: fired)
        assert 0.15 <= fired[0] - t0 < 0.15 + 0.25
        time.sleep(0.3)
        assert len(fired) == 1 and dm.trips == 1          # once per command, not every period
        for _ in range(5):                                 # fed in time: never fires
            dm.feed(True)
            time.sleep(0.05)
        assert len(fired) == 1
        dm.feed(False)                                     # a zero command has nothing to time out
        time.sleep(0.3)
        assert len(fired) == 1
    finally:
        dm.close()
    assert dm._thread is not None and not dm._thread.is_alive()


def test_deadman_outlives_a_failing_expiry_and_retries():
    calls = []

    def expire():
        calls.append(1)
        if len(calls) == 1:
            raise RuntimeError("actuator bus busy")
    dm = Deadman(expire)
    try:
        dm.arm(0.05)
        dm.feed(True)
        assert _wait(lambda: len(calls) >= 2)
    finally:
        dm.close()


@pytest.mark.parametrize("bad", [0, -1.0, float("nan"), float("inf"), True, "0.5", None])
def test_command_timeout_must_be_finite_and_positive(bad):
    with pytest.raises(ValueError, match="command timeout"):
        check_timeout(bad)


def test_kinematic_robot_stops_by_itself_while_its_caller_is_blocked():
    """The dry-run actuators integrate a command until the deadman's bound, then hold still, while the
    thread that commanded them is blocked (never calls again)."""
    rob = _robot()
    drv = CameraRobotDriver(camera=type("Cam", (), {"now": staticmethod(time.monotonic),
                                                    "close": lambda self: None})(), actuators=rob)
    try:
        drv.set_command_timeout(0.2)
        blocked = threading.Event()

        def caller():   # sends once, then hangs
            drv.send_joint_rates(np.array([0, 0.5, 0, 0, 0, 0.0]))
            drv.send_wheels(np.array([1.0, 1.0]))
            blocked.wait(5.0)
        th = threading.Thread(target=caller, daemon=True)
        th.start()
        assert _wait(lambda: rob.last_command_t is not None)
        assert _wait(lambda: not rob.commanded[0].any() and not rob.commanded[1].any(), timeout=1.0)
        assert th.is_alive()                              # stopped while the caller is still blocked
        assert time.monotonic() - rob.last_command_t < 0.2 + 0.5
        assert rob.deadman_trips == 1 and drv.deadman_trips == 1
        q = rob.read_joints().q[1]
        assert 0.5 * 0.2 * 0.9 <= q <= 0.5 * (0.2 + 0.5)   # it moved for about the bound only
        time.sleep(0.1)
        assert rob.read_joints().q[1] == q                 # and holds still
        blocked.set()
        th.join(2.0)
    finally:
        drv.close()
