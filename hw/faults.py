"""Fault injection: a RobotDriver wrapper that breaks a healthy driver on chosen planner ticks.

Ticks are counted by ``read_frame`` calls (one per planner tick), from 0. Each fault reproduces a
real failure the watchdog must turn into a safe stop:

- ``drop_from``: from that tick on, no new frame arrives (``read_frame`` returns None): the camera
  stopped delivering (cable, USB reset);
- ``stale_at``: the frame's timestamps are ``stale_s`` old (a buffered/late frame);
- ``raise_at``: ``read_frame`` raises RuntimeError (a driver crash);
- ``nan_depth_at``: ``nan_fraction`` of the depth pixels are NaN (a broken depth pipeline);
- ``freeze_from``: the same Frame object is returned again and again (a hung camera thread:
  same seq, same timestamps, same pixels);
- ``freeze_pixels_from``: the pixels stop changing but the timestamps and seq keep counting
  (a frozen sensor re-stamped by the host);
- ``delay_at``: the driver blocks for ``delay_s`` inside ``read_frame`` (``wait_until`` on the inner
  clock: a simulator advances its time, hardware sleeps): a missed deadline;
- ``sigint_at``: the process receives SIGINT (Ctrl-C) inside ``read_frame`` (``signal.raise_signal``:
  the KeyboardInterrupt comes out of ``read_frame`` itself);
- ``sigint_swallowed_at``: the same, but the driver catches and drops the KeyboardInterrupt (as a
  broad ``except`` in a library, or a finaliser where CPython drops exceptions, can);
- ``nan_joints_at``: ``read_joints`` returns a NaN joint position (a failed encoder read);
- ``mm_depth_at``: the depth comes in millimetres (a unit bug at the boundary);
- ``hang_at``: ``read_frame`` blocks until :meth:`FaultyDriver.release` (for ever, unless a test
  releases it; :attr:`FaultyDriver.hanging` is set while it blocks), then raises RuntimeError: a
  driver call that never returns.

:class:`FailingLog` is a session writer whose disk fails (``OSError`` ENOSPC) at chosen messages, for
the loop's stop path; :class:`SyntheticCamera` is a camera without hardware (a constant scene
stamped on a clock), to run the loop on a wall clock without a simulator.

The wrapper records every call (:attr:`calls`) and the velocities last commanded
(:attr:`last_qdot`, :attr:`last_wheels`; a ``stop`` sets them to zero), so tests can check that a
fault ended in ``stop()`` with zero velocity as the last command.
"""

from __future__ import annotations

import dataclasses
import errno
import os
import signal
import threading
from typing import Callable

import numpy as np

from ariojax.params import CameraParams
from ariojax.hw import log as hwlog
from ariojax.hw.driver import Frame, color_shape


@dataclasses.dataclass(frozen=True)
class Faults:
    """Which faults to inject on which tick (None = never); see the module docstring."""

    drop_from: int | None = None
    stale_at: int | None = None
    stale_s: float = 5.0
    raise_at: int | None = None
    nan_depth_at: int | None = None
    nan_fraction: float = 0.05
    freeze_from: int | None = None
    freeze_pixels_from: int | None = None
    delay_at: int | None = None
    delay_s: float = 2.0
    sigint_at: int | None = None
    sigint_swallowed_at: int | None = None
    nan_joints_at: int | None = None
    mm_depth_at: int | None = None
    hang_at: int | None = None


class FaultyDriver:
    """Wraps a RobotDriver and injects :class:`Faults`; every other call passes through."""

    def __init__(self, inner, faults: Faults):
        self.inner, self.faults = inner, faults
        self.tick = -1
        self.calls: list[str] = []
        self.last_qdot = np.zeros(6)
        self.last_wheels = np.zeros(2)
        self._frozen: Frame | None = None
        self._rng = np.random.default_rng(0)
        self.hanging = threading.Event()
        self._released = threading.Event()

    def release(self) -> None:
        """Let a hung ``read_frame`` (``hang_at``) return (it raises)."""
        self._released.set()

    def __getattr__(self, name):  # e.g. ``grasped`` of the simulator
        return getattr(self.inner, name)

    def now(self) -> float:
        return self.inner.now()

    def wait_until(self, t: float) -> None:
        self.inner.wait_until(t)

    def read_frame(self) -> Frame | None:
        self.tick += 1
        k, f = self.tick, self.faults
        self.calls.append(f"read_frame[{k}]")
        if f.sigint_at == k:   # raise_signal: the handler runs in this thread before it returns
            signal.raise_signal(signal.SIGINT)   # (os.kill may leave it to whenever the main thread looks)
        if f.sigint_swallowed_at == k:
            try:
                signal.raise_signal(signal.SIGINT)   # the handler runs (and raises) before this returns
            except KeyboardInterrupt:
                pass
        if f.raise_at == k:
            raise RuntimeError(f"injected driver fault at tick {k}")
        if f.hang_at == k:
            self.hanging.set()
            self._released.wait()
            raise RuntimeError(f"injected hung call at tick {k} released")
        if f.delay_at == k:
            self.inner.wait_until(self.inner.now() + f.delay_s)
        frame = self.inner.read_frame()
        if f.drop_from is not None and k >= f.drop_from:
            return None
        if f.freeze_from is not None and k >= f.freeze_from:
            if self._frozen is None:
                self._frozen = frame
            return self._frozen
        if frame is None:
            return None
        if f.freeze_pixels_from is not None and k >= f.freeze_pixels_from:
            if self._frozen is None:
                self._frozen = frame
            frame = dataclasses.replace(frame, depth=self._frozen.depth, color=self._frozen.color)
        if f.stale_at == k:
            frame = dataclasses.replace(frame, t_color=frame.t_color - f.stale_s, t_depth=frame.t_depth - f.stale_s)
        if f.mm_depth_at == k:
            frame = dataclasses.replace(frame, depth=(frame.depth * 1000.0).astype(np.float32))
        if f.nan_depth_at == k:
            depth = frame.depth.copy()
            depth[self._rng.random(depth.shape) < f.nan_fraction] = np.nan
            frame = dataclasses.replace(frame, depth=depth)
        return frame

    def read_joints(self):
        js = self.inner.read_joints()
        if self.faults.nan_joints_at == self.tick:
            q = js.q.copy()
            q[2] = np.nan
            js = dataclasses.replace(js, q=q)
        return js

    def read_odometry(self):
        return self.inner.read_odometry()

    def send_joint_rates(self, qdot) -> None:
        self.calls.append("send_joint_rates")
        self.last_qdot = np.asarray(qdot, np.float64).copy()
        self.inner.send_joint_rates(qdot)

    def send_wheels(self, wheels) -> None:
        self.calls.append("send_wheels")
        self.last_wheels = np.asarray(wheels, np.float64).copy()
        self.inner.send_wheels(wheels)

    def send_gripper(self, close: bool) -> None:
        self.calls.append("send_gripper")
        self.inner.send_gripper(close)

    def stop(self) -> None:
        self.calls.append("stop")
        self.last_qdot, self.last_wheels = np.zeros(6), np.zeros(2)
        self.inner.stop()

    def set_command_timeout(self, timeout_s: float) -> None:
        self.calls.append("set_command_timeout")
        self.inner.set_command_timeout(timeout_s)

    def close(self) -> None:
        self.calls.append("close")
        self.inner.close()


class FailingLog(hwlog.SessionWriter):
    """A :class:`ariojax.hw.log.SessionWriter` whose disk fails: ``fails(index, topic, payload)`` picks the
    messages (index from 0, in write order) whose write raises ``OSError(ENOSPC)``; ``sticky``: every
    write, flush and close after the first failure raises too (a full disk), else only the picked
    messages fail. ``fail_close``: close raises. The messages written are in :attr:`written`
    (topic, payload)."""

    def __init__(self, directory, fails: Callable[[int, str, dict], bool], sticky: bool = True,
                 fail_close: bool = False, fsync: bool = False):
        self._fails, self._sticky, self._fail_close = fails, sticky, fail_close
        self._count = 0
        self.failed = False
        self.written: list[tuple[str, dict]] = []
        super().__init__(directory, fsync=fsync)

    @staticmethod
    def _full():
        return OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    def write(self, topic: str, t: float, payload) -> None:
        i = self._count
        self._count += 1
        if (self.failed and self._sticky) or self._fails(i, topic, payload):
            self.failed = True
            raise self._full()
        super().write(topic, t, payload)
        self.written.append((topic, payload))

    def flush(self) -> None:
        if self.failed and self._sticky:
            raise self._full()
        super().flush()

    def close(self) -> None:
        if self._fail_close or (self.failed and self._sticky):
            super().abort()
            raise self._full()
        super().close()


class SyntheticCamera:
    """A camera without hardware: every ``read_frame`` is a new frame of a constant scene (depth
    ``depth_m`` everywhere, black colour, no target) stamped with ``clock()``."""

    def __init__(self, camera: CameraParams, clock: Callable[[], float], depth_m: float = 0.8):
        self._camera, self._clock = camera, clock
        self._depth = np.full((camera.height, camera.width), np.float32(depth_m))
        self._color = np.zeros(color_shape(camera), np.uint8)
        self._seq = -1

    def now(self) -> float:
        return self._clock()

    def read_frame(self) -> Frame:
        self._seq += 1
        t = float(self._clock())
        # the pixels change by one depth ulp a frame: a real sensor's noise (frozen-pixel rule)
        depth = np.nextafter(self._depth, np.float32(np.inf) if self._seq % 2 else np.float32(0))
        return Frame(color=self._color.copy(), depth=depth.astype(np.float32), t_color=t, t_depth=t, seq=self._seq)

    def close(self) -> None:
        pass
