"""The loop's watchdog: pure checks that turn a bad cycle into a stop reason.

Every check returns ``(new_state, reason)`` with ``reason`` None when the cycle may go on, or a
short string (``"stale frame: ..."``) that the loop logs before it calls ``driver.stop()``. Reason
prefixes (stable, tests and log readers rely on them): ``stale frame``, ``frozen camera``,
``non-finite``, ``deadline``, ``driver exception``, ``invalid input``, ``interrupt``.

Rules (all bounds in :class:`WatchdogConfig`):
- stale frame: the newest frame is older than ``stale_periods`` planner periods (a dropped frame
  within that age only holds the previous command);
- frozen camera: the same frame (same ``seq`` or same timestamp) returned ``frozen_repeats`` times
  in a row, or bit-identical pixels with new timestamps ``frozen_pixel_repeats`` times in a row
  while the robot is commanded to move;
- deadline: a planner cycle reads its inputs more than ``deadline_periods`` periods after its tick
  (a slow previous cycle or a blocking driver) ``max_missed`` times in a row, or once more than
  ``max_overrun_periods`` periods after it;
- non-finite: a NaN/inf in the frame, joints, odometry, target observation or command;
- late command (not a stop: the command is dropped): a command ready more than
  ``command_deadline_periods`` planner periods after its tick (:func:`check_command_deadline`).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ariojax.hw.driver import Frame


TIME_EPS = 1e-6  # s: clock comparisons tolerate float round-off of accumulated simulation time


@dataclasses.dataclass(frozen=True)
class WatchdogConfig:
    """Bounds of the watchdog's rules (see the module docstring); a bad bound raises ValueError naming it."""

    stale_periods: float = 2.0
    frozen_repeats: int = 2
    frozen_pixel_repeats: int = 8
    deadline_periods: float = 0.5
    max_missed: int = 3
    max_overrun_periods: float = 2.0
    command_deadline_periods: float = 1.0

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            integer = f.type in ("int", int)
            ok = not isinstance(v, bool) and isinstance(v, (int, np.integer) if integer else (int, float, np.integer,
                                                                                                np.floating))
            if not ok or not math.isfinite(float(v)) or v <= 0:
                raise ValueError(f"WatchdogConfig.{f.name}: expected a finite {'integer' if integer else 'number'} "
                                 f"> 0, got {v!r}")


@dataclasses.dataclass(frozen=True)
class WatchdogState:
    """Memory of the checks: session start, last frame time/seq, a copy of its pixels (depth, colour),
    repeat counters, missed deadlines."""

    t_start: float = 0.0
    last_t: float | None = None
    last_seq: int | None = None
    last_pixels: tuple[np.ndarray, np.ndarray] | None = None
    same_frame: int = 0
    same_pixels: int = 0
    missed: int = 0


def same_pixels(a: tuple[np.ndarray, np.ndarray] | None, frame: Frame) -> bool:
    """Bit-identical depth and colour (NaN-safe: compared as bytes)."""
    if a is None:
        return False
    return all(x.shape == y.shape and x.dtype == y.dtype and np.array_equal(x.view(np.uint8), y.view(np.uint8))
               for x, y in zip(a, (np.ascontiguousarray(frame.depth), np.ascontiguousarray(frame.color))))


def check_frame(state: WatchdogState, frame: Frame | None, now: float, dt_plan: float,
                cfg: WatchdogConfig, moving: bool = True) -> tuple[WatchdogState, str | None]:
    """Stale / frozen test of this tick's frame (None = nothing new arrived).

    ``moving``: the executing command is non-zero. Identical pixels count as frozen only then: a robot
    at rest in a static, noise-free simulation legitimately sees the same image (a real sensor's
    noise changes pixels every frame). A repeated frame is reported as frozen before it is stale."""
    stale_after = cfg.stale_periods * dt_plan
    if frame is None:
        age = now - (state.t_start if state.last_t is None else state.last_t)
        return state, (f"stale frame: no new frame for {age:.3f} s (> {stale_after:.3f} s)"
                       if age > stale_after + TIME_EPS else None)
    t = float(frame.t_depth)
    same_frame = state.same_frame + 1 if (frame.seq == state.last_seq or t == state.last_t) else 0
    if same_frame >= cfg.frozen_repeats:
        return (dataclasses.replace(state, same_frame=same_frame),
                f"frozen camera: frame seq {frame.seq} / t {t:.3f} s repeated {same_frame} times")
    age = now - t
    if age > stale_after + TIME_EPS:
        return state, f"stale frame: timestamp {t:.3f} s is {age:.3f} s old (> {stale_after:.3f} s)"
    n_same = state.same_pixels + 1 if (moving and same_pixels(state.last_pixels, frame)) else 0
    pixels = (np.array(frame.depth, copy=True), np.array(frame.color, copy=True))  # drivers may reuse buffers
    new = dataclasses.replace(state, last_t=t, last_seq=frame.seq, last_pixels=pixels,
                              same_frame=same_frame, same_pixels=n_same)
    if n_same >= cfg.frozen_pixel_repeats:
        return new, f"frozen camera: identical pixels {n_same} times in a row"
    return new, None


def check_deadline(state: WatchdogState, now: float, t_tick: float, dt_plan: float,
                   cfg: WatchdogConfig) -> tuple[WatchdogState, str | None]:
    """Missed-deadline test at a cycle's start: it reads its inputs at ``now`` for the tick due at ``t_tick``."""
    late = now - t_tick
    missed = state.missed + 1 if late > cfg.deadline_periods * dt_plan + TIME_EPS else 0
    new = dataclasses.replace(state, missed=missed)
    if late > cfg.max_overrun_periods * dt_plan + TIME_EPS:
        return new, f"deadline: cycle started {late:.3f} s after its tick (> {cfg.max_overrun_periods * dt_plan:.3f} s)"
    if missed >= cfg.max_missed:
        return new, f"deadline: {missed} consecutive cycles started > {cfg.deadline_periods * dt_plan:.3f} s late"
    return new, None


def check_command_deadline(t_ready: float, t_tick: float, dt_plan: float, cfg: WatchdogConfig) -> str | None:
    """The drop reason of a command ready at ``t_ready`` for the tick due at ``t_tick``, or None when in time."""
    late = t_ready - t_tick
    bound = cfg.command_deadline_periods * dt_plan
    if late > bound + TIME_EPS:
        return f"command late: ready {late:.3f} s after its tick (> {bound:.3f} s): not executed"
    return None


def check_finite(**arrays) -> str | None:
    """``non-finite`` reason naming every given array/scalar holding NaN or inf, else None."""
    bad = [k for k, v in arrays.items()
           if v is not None and not np.all(np.isfinite(np.asarray(v, dtype=np.float64)))]
    return f"non-finite: {', '.join(bad)}" if bad else None
