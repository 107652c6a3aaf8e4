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
- ``mm_depth_at``: the depth comes in millimetres (a unit bug at the boundary).

The wrapper records every call (:attr:`calls`) and the velocities last commanded
(:attr:`last_qdot`, :attr:`last_wheels`; a ``stop`` sets them to zero), so tests can check that a
fault ended in ``stop()`` with zero velocity as the last command.
"""

from __future__ import annotations

import dataclasses
import signal

import numpy as np

from hw.driver import Frame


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

    def close(self) -> None:
        self.inner.close()
