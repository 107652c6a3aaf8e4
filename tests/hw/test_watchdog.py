"""ariojax.hw.watchdog: each rule fires exactly at its hand-derived bound."""

import dataclasses

import numpy as np
import pytest

from ariojax.hw import watchdog as wd
from ariojax.hw.driver import Frame

DT = 0.25
CFG = wd.WatchdogConfig()


def frame(t, seq, value=0.5):
    return Frame(color=np.full((4, 6, 3), int(value * 100) % 256, np.uint8), depth=np.full((2, 3), value, np.float32),
                 t_color=t, t_depth=t, seq=seq)


def test_fresh_frames_pass_and_stale_fails_past_two_periods():
    s = wd.WatchdogState(t_start=10.0)
    s, r = wd.check_frame(s, frame(10.0, 0, 0.1), 10.0, DT, CFG)
    assert r is None
    s, r = wd.check_frame(s, frame(10.2, 1, 0.2), 10.25 + 2 * DT - 0.05, DT, CFG)  # age 0.5 - 0.05 + 0.05
    assert r is None
    _, r = wd.check_frame(s, frame(10.3, 2, 0.3), 10.3 + 2 * DT + 0.01, DT, CFG)
    assert r.startswith("stale frame") and "0.510" in r


def test_dropped_frame_tolerated_until_stale():
    s = wd.WatchdogState(t_start=0.0)
    s, _ = wd.check_frame(s, frame(1.0, 0), 1.0, DT, CFG)
    _, r = wd.check_frame(s, None, 1.0 + 2 * DT, DT, CFG)
    assert r is None
    _, r = wd.check_frame(s, None, 1.0 + 2 * DT + 1e-3, DT, CFG)
    assert r.startswith("stale frame: no new frame")
    # no frame at all since the start
    _, r = wd.check_frame(wd.WatchdogState(t_start=5.0), None, 5.0 + 2 * DT + 1e-3, DT, CFG)
    assert r.startswith("stale frame")


def test_same_frame_repeated_is_frozen_at_the_second_repeat():
    s = wd.WatchdogState(t_start=0.0)
    f = frame(0.0, 7)
    s, r = wd.check_frame(s, f, 0.0, DT, CFG)
    cfg = dataclasses.replace(CFG, stale_periods=100.0)  # isolate the frozen rule
    for i in range(1, CFG.frozen_repeats):
        s, r = wd.check_frame(s, f, 0.1 * i, DT, cfg)
        assert r is None
    s, r = wd.check_frame(s, f, 0.5, DT, cfg)
    assert r.startswith("frozen camera") and "repeated 2 times" in r


def test_identical_pixels_with_new_stamps_is_frozen():
    s = wd.WatchdogState(t_start=0.0)
    reasons = []
    for i in range(CFG.frozen_pixel_repeats + 1):
        s, r = wd.check_frame(s, frame(0.25 * i, i, 0.4), 0.25 * i, DT, CFG)
        reasons.append(r)
    assert reasons[:-1] == [None] * CFG.frozen_pixel_repeats
    assert reasons[-1].startswith("frozen camera: identical pixels")
    # a robot at rest may see the same image (static noise-free simulation): not frozen
    s3 = wd.WatchdogState(t_start=0.0)
    for i in range(3 * CFG.frozen_pixel_repeats):
        s3, r = wd.check_frame(s3, frame(0.25 * i, i, 0.4), 0.25 * i, DT, CFG, moving=False)
        assert r is None
    # one changed pixel resets the count
    s2 = wd.WatchdogState(t_start=0.0)
    for i in range(3 * CFG.frozen_pixel_repeats):
        f = frame(0.25 * i, i, 0.4)
        if i % 5 == 0:
            f.depth[0, 0] = 0.9 - 0.01 * i  # never 0.4
        s2, r = wd.check_frame(s2, f, 0.25 * i, DT, CFG)
        assert r is None


def test_deadline_consecutive_and_overrun():
    s = wd.WatchdogState()
    late = CFG.deadline_periods * DT + 0.01
    for i in range(CFG.max_missed - 1):
        s, r = wd.check_deadline(s, i * DT + late, i * DT, DT, CFG)
        assert r is None and s.missed == i + 1
    s_ok, r = wd.check_deadline(s, 5 * DT, 5 * DT, DT, CFG)
    assert r is None and s_ok.missed == 0
    s, r = wd.check_deadline(s, 9 * DT + late, 9 * DT, DT, CFG)
    assert r.startswith("deadline") and "3 consecutive" in r
    _, r = wd.check_deadline(wd.WatchdogState(), 1.0 + CFG.max_overrun_periods * DT + 0.01, 1.0, DT, CFG)
    assert r.startswith("deadline: cycle started")


def test_check_finite_names_fields():
    assert wd.check_finite(a=np.ones(3), b=None, c=2.0) is None
    r = wd.check_finite(**{"frame.depth": np.array([[0.5, np.nan]]), "joints.q": np.ones(6),
                           "command.qdot": [0.0, np.inf]})
    assert r == "non-finite: frame.depth, command.qdot"


@pytest.mark.parametrize("cls, kw, field", [
    ("LoopConfig", {"duration": float("nan")}, "duration"), ("LoopConfig", {"duration": 0.0}, "duration"),
    ("LoopConfig", {"dt_plan": -0.25}, "dt_plan"), ("LoopConfig", {"dt_exec": float("inf")}, "dt_exec"),
    ("LoopConfig", {"stop_after_grasp_s": -1.0}, "stop_after_grasp_s"), ("LoopConfig", {"color_every": -1}, "color_every"),
    ("LoopConfig", {"deadman_periods": 0.0}, "deadman_periods"),
    ("WatchdogConfig", {"stale_periods": float("nan")}, "stale_periods"), ("WatchdogConfig", {"max_missed": 0}, "max_missed"),
    ("WatchdogConfig", {"frozen_repeats": 1.5}, "frozen_repeats"),
    ("WatchdogConfig", {"command_deadline_periods": -1.0}, "command_deadline_periods"),
])
def test_bad_loop_and_watchdog_bounds_are_refused(cls, kw, field):
    from ariojax.hw.loop import LoopConfig
    with pytest.raises(ValueError, match=rf"{cls}\.{field}: expected"):
        {"LoopConfig": LoopConfig, "WatchdogConfig": wd.WatchdogConfig}[cls](**kw)


def test_command_deadline():
    cfg = wd.WatchdogConfig()
    assert wd.check_command_deadline(10.25, 10.0, 0.25, cfg) is None                 # one period: in time
    r = wd.check_command_deadline(10.3, 10.0, 0.25, cfg)
    assert r.startswith("command late: ready 0.300 s after its tick (> 0.250 s)")
