"""The robot driver protocol, its data records and the host-side boundary checks.

A driver is everything the on-robot loop talks to: the wrist RGB-D camera, the joint encoders, the
base odometry, and the actuators (arm joint rates, wheel speeds, gripper). Times are seconds on the
driver's own clock (:meth:`RobotDriver.now`): wall-clock for hardware, simulated time for
:class:`ariojax.hw.mujoco_driver.MujocoDriver`, recorded time for :class:`ariojax.hw.replay.ReplayDriver`.

Every driver also keeps a deadman (:meth:`RobotDriver.set_command_timeout`): the actuators zero base
and arm velocity by themselves when no fresh command arrives within a bound, whatever the caller's
thread is doing (blocked in a call, killed). :class:`Deadman` is a timer thread for drivers whose
hardware has no command timeout of its own.

Units at the boundary: depth in metres (float32, invalid = 0), colour BGR uint8 at the colour
resolution (``camera.color_scale`` times the depth resolution), joint positions in rad, joint rates
and wheel speeds in rad/s, odometry in m and rad. :func:`check_frame`, :func:`check_joints`,
:func:`check_odometry` and :func:`check_command` raise ``ValueError`` naming the offending field.
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from typing import Callable, Protocol, runtime_checkable

import numpy as np

from ariojax.params import CameraParams

N_JOINTS = 6          # q = [base yaw, shoulder yaw, shoulder pitch, elbow pitch, wrist pitch, wrist roll]
DEPTH_UNIT_LIMIT = 20.0  # a valid depth beyond this many metres means the unit is wrong (mm?)


@dataclasses.dataclass(frozen=True)
class Frame:
    """One RGB-D frame.

    color (Hc, Wc, 3) uint8 BGR; depth (H, W) float32 m (invalid = 0); t_color, t_depth capture
    times (s, driver clock); seq () int frame counter of the camera; segmentation (H, W) bool
    ground-truth target mask or None (simulators only).
    """

    color: np.ndarray
    depth: np.ndarray
    t_color: float
    t_depth: float
    seq: int
    segmentation: np.ndarray | None = None


@dataclasses.dataclass(frozen=True)
class JointState:
    """Joint positions q (6,) float64 rad = [base yaw, 5 arm joints] at time t (s)."""

    q: np.ndarray
    t: float


@dataclasses.dataclass(frozen=True)
class Odometry:
    """Base pose in the odometry frame: x, y (m), yaw (rad) at time t (s)."""

    x: float
    y: float
    yaw: float
    t: float


@runtime_checkable
class RobotDriver(Protocol):
    """What the loop needs from a robot (hardware, simulator or recording)."""

    def now(self) -> float:
        """Current time on the driver's clock, s."""

    def wait_until(self, t: float) -> None:
        """Block (hardware: sleep; simulator: step physics) until ``now() >= t``."""

    def read_frame(self) -> Frame | None:
        """The newest camera frame, or None when no frame has arrived since the last call."""

    def read_joints(self) -> JointState:
        """Joint positions q (6,) = [base yaw, 5 arm joints]."""

    def read_odometry(self) -> Odometry:
        """Base odometry (x, y, yaw)."""

    def send_joint_rates(self, qdot: np.ndarray) -> None:
        """Joint rates (6,) rad/s; qdot[0] (base yaw rate) is realised by the wheels."""

    def send_wheels(self, wheels: np.ndarray) -> None:
        """Wheel speeds (2,) rad/s (left, right)."""

    def send_gripper(self, close: bool) -> None:
        """Gripper command (True = close)."""

    def stop(self) -> None:
        """Zero every velocity (base and arm) now; must not raise if the robot is already stopped."""

    def set_command_timeout(self, timeout_s: float) -> None:
        """Arm the deadman: from now on, when no ``send_joint_rates`` / ``send_wheels`` has arrived for
        ``timeout_s`` seconds (driver clock) while a velocity is commanded, zero base and arm velocity
        as :meth:`stop` does, on the driver's own timer (motor controller, timer thread, simulated
        time), never waiting for the caller. The loop calls it once before its first command, with a
        bound from its execution period (``LoopConfig.deadman_periods``)."""

    def close(self) -> None:
        """Release the hardware / simulator (the robot stopped, the deadman's timer ended)."""


# ----------------------------------------------------------------------------- boundary checks

def _check_array(name: str, x, shape: tuple, dtype) -> np.ndarray:
    """``x`` as an array of exactly ``shape`` and ``dtype`` or ValueError naming ``name``."""
    if not isinstance(x, np.ndarray):
        raise ValueError(f"{name}: expected a numpy array, got {type(x).__name__}")
    if x.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {x.shape}")
    if x.dtype != np.dtype(dtype):
        raise ValueError(f"{name}: expected dtype {np.dtype(dtype)}, got {x.dtype}")
    return x


def color_shape(camera: CameraParams) -> tuple[int, int, int]:
    """Colour image shape (Hc, Wc, 3) registered to the camera's depth image."""
    s = float(camera.color_scale)
    return int(round(camera.height * s)), int(round(camera.width * s)), 3


def check_frame(frame: Frame, camera: CameraParams) -> Frame:
    """Shapes, dtypes, units and timestamps of a frame; ValueError naming the field (NaN is the watchdog's)."""
    _check_array("frame.depth", frame.depth, (camera.height, camera.width), np.float32)
    _check_array("frame.color", frame.color, color_shape(camera), np.uint8)
    if frame.segmentation is not None:
        _check_array("frame.segmentation", frame.segmentation, (camera.height, camera.width), bool)
    for name in ("t_color", "t_depth"):
        t = getattr(frame, name)
        if isinstance(t, bool) or not isinstance(t, (int, float, np.floating)):
            raise ValueError(f"frame.{name}: expected a float time in s, got {t!r}")
    d = frame.depth[np.isfinite(frame.depth)]
    if d.size and float(d.max()) > DEPTH_UNIT_LIMIT:
        raise ValueError(f"frame.depth: max {float(d.max())!r} > {DEPTH_UNIT_LIMIT} m: depth must be in metres")
    if d.size and float(d.min()) < 0.0:
        raise ValueError(f"frame.depth: negative depth {float(d.min())!r} m")
    return frame


def check_joints(js: JointState) -> JointState:
    """Joint state shape (6,) float64; ValueError naming the field."""
    _check_array("joints.q", js.q, (N_JOINTS,), np.float64)
    return js


def check_odometry(od: Odometry) -> Odometry:
    """Odometry fields are floats; ValueError naming the field."""
    for name in ("x", "y", "yaw", "t"):
        v = getattr(od, name)
        if isinstance(v, bool) or not isinstance(v, (int, float, np.floating)):
            raise ValueError(f"odometry.{name}: expected a float, got {v!r}")
    return od


def check_command(qdot: np.ndarray, wheels: np.ndarray) -> None:
    """Command shapes qdot (6,), wheels (2,); ValueError naming the field."""
    if np.shape(qdot) != (N_JOINTS,):
        raise ValueError(f"command.qdot: expected shape ({N_JOINTS},), got {np.shape(qdot)}")
    if np.shape(wheels) != (2,):
        raise ValueError(f"command.wheels: expected shape (2,), got {np.shape(wheels)}")



class EndOfStream(Exception):
    """Raised by a driver that has no more data (a replay that reached the end of its recording)."""


def check_timeout(timeout_s) -> float:
    """A deadman bound: a finite number of seconds > 0, else ValueError."""
    if isinstance(timeout_s, bool) or not isinstance(timeout_s, (int, float, np.integer, np.floating)) \
            or not math.isfinite(float(timeout_s)) or float(timeout_s) <= 0:
        raise ValueError(f"command timeout: expected a finite number of seconds > 0, got {timeout_s!r}")
    return float(timeout_s)


class Deadman:
    """A command timeout on its own thread, for actuators without one in hardware.

    ``feed(moving)`` after every command (``moving``: a non-zero velocity is now commanded);
    ``arm(timeout_s)`` starts the timer thread. When ``timeout_s`` has passed (``clock`` seconds)
    since the last feed of a moving command, the thread calls ``on_expire()`` (zero the velocities)
    once and counts it in :attr:`trips`. ``lock``: the actuators' own re-entrant lock, held around
    the feed and the expiry, so a command and the expiry never interleave. :meth:`close` ends the thread.
    """

    def __init__(self, on_expire: Callable[[], None], lock: threading.RLock | None = None,
                 clock: Callable[[], float] = time.monotonic):
        self._on_expire = on_expire
        self._clock = clock
        self._cond = threading.Condition(lock if lock is not None else threading.RLock())
        self._timeout: float | None = None
        self._last = clock()
        self._pending = False
        self._closed = False
        self._thread: threading.Thread | None = None
        self.trips = 0

    def arm(self, timeout_s: float) -> None:
        timeout = check_timeout(timeout_s)
        with self._cond:
            self._timeout = timeout
            if self._thread is None and not self._closed:
                self._thread = threading.Thread(target=self._run, name="deadman", daemon=True)
                self._thread.start()
            self._cond.notify_all()

    def feed(self, moving: bool) -> None:
        with self._cond:
            self._last = self._clock()
            self._pending = bool(moving)
            self._cond.notify_all()

    def _run(self) -> None:
        with self._cond:
            while not self._closed:
                if self._timeout is None or not self._pending:
                    self._cond.wait()
                    continue
                left = self._last + self._timeout - self._clock()
                if left > 0:
                    self._cond.wait(left)
                    continue
                self._pending = False
                self.trips += 1
                try:
                    self._on_expire()
                except Exception:  # noqa: BLE001 - the timer must outlive a failing actuator call
                    self._pending = True   # try again after another period
                    self._last = self._clock()

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)


# ----------------------------------------------------------------------------- composition

def wheels_to_twist(wheels, wheel_radius: float, track: float) -> tuple[float, float]:
    """Differential drive: wheel speeds (left, right) rad/s -> (forward speed m/s, yaw rate rad/s)."""
    left, right = float(wheels[0]), float(wheels[1])
    return 0.5 * wheel_radius * (left + right), wheel_radius * (right - left) / track


class KinematicRobot:
    """Actuators without hardware (dry run): commanded rates integrated open-loop, clipped to the joint ranges.

    For running a real camera in the loop on a desk (``--driver realsense`` without the ARIO arm):
    q (6,) follows the commanded arm rates, base yaw and odometry follow the wheel speeds. Its deadman
    is a :class:`Deadman` thread on ``clock`` (which must then be a wall clock); :attr:`last_command_t`
    is the clock time of the last command.
    """

    def __init__(self, q0, q_min, q_max, wheel_radius: float, track: float, clock):
        self._lock = threading.RLock()
        self._deadman = Deadman(self.stop, self._lock, clock)
        self.last_command_t: float | None = None
        self._q = np.asarray(q0, np.float64).copy()
        self._q_min, self._q_max = np.asarray(q_min, np.float64), np.asarray(q_max, np.float64)
        self._r, self._b = float(wheel_radius), float(track)
        self._clock = clock
        self._t = clock()
        self._qdot = np.zeros(N_JOINTS)
        self._wheels = np.zeros(2)
        self._xy = np.zeros(2)
        self.gripper_closed = False

    def _advance(self) -> None:
        t = self._clock()
        dt, self._t = max(t - self._t, 0.0), t
        v, w = wheels_to_twist(self._wheels, self._r, self._b)
        yaw = self._q[0]
        self._xy += dt * v * np.array([np.cos(yaw), np.sin(yaw)])
        self._q[0] = yaw + dt * w
        self._q[1:] = np.clip(self._q[1:] + dt * self._qdot[1:], self._q_min[1:], self._q_max[1:])

    def read_joints(self) -> JointState:
        with self._lock:
            self._advance()
            return JointState(q=self._q.copy(), t=self._t)

    def read_odometry(self) -> Odometry:
        with self._lock:
            self._advance()
            return Odometry(x=float(self._xy[0]), y=float(self._xy[1]), yaw=float(self._q[0]), t=self._t)

    def _commanded_moving(self) -> bool:
        return bool(np.any(self._qdot != 0) or np.any(self._wheels != 0))

    def send_joint_rates(self, qdot) -> None:
        with self._lock:
            self._advance()
            self._qdot = np.asarray(qdot, np.float64).copy()
            self.last_command_t = self._t
            self._deadman.feed(self._commanded_moving())

    def send_wheels(self, wheels) -> None:
        with self._lock:
            self._advance()
            self._wheels = np.asarray(wheels, np.float64).copy()
            self.last_command_t = self._t
            self._deadman.feed(self._commanded_moving())

    def send_gripper(self, close: bool) -> None:
        with self._lock:
            self.gripper_closed = bool(close)

    def stop(self) -> None:
        with self._lock:
            self._advance()
            self._qdot, self._wheels = np.zeros(N_JOINTS), np.zeros(2)
            self._deadman.feed(False)

    def set_command_timeout(self, timeout_s: float) -> None:
        self._deadman.arm(timeout_s)

    @property
    def deadman_trips(self) -> int:
        """How often the deadman zeroed the velocities."""
        return self._deadman.trips

    def close(self) -> None:
        self.stop()
        self._deadman.close()

    @property
    def commanded(self) -> tuple[np.ndarray, np.ndarray]:
        """The velocities being executed: (qdot (6,), wheels (2,))."""
        with self._lock:
            return self._qdot.copy(), self._wheels.copy()


class CameraRobotDriver:
    """A RobotDriver from a camera (``read_frame``, ``now``, ``close``) and actuators (the rest), wall clock."""

    def __init__(self, camera, actuators, sleep=None):
        import time as _time
        self.camera, self.actuators = camera, actuators
        self._sleep = sleep or _time.sleep

    def now(self) -> float:
        return self.camera.now()

    def wait_until(self, t: float) -> None:
        dt = t - self.now()
        if dt > 0:
            self._sleep(dt)

    def read_frame(self) -> Frame | None:
        return self.camera.read_frame()

    def read_joints(self) -> JointState:
        return self.actuators.read_joints()

    def read_odometry(self) -> Odometry:
        return self.actuators.read_odometry()

    def send_joint_rates(self, qdot) -> None:
        self.actuators.send_joint_rates(qdot)

    def send_wheels(self, wheels) -> None:
        self.actuators.send_wheels(wheels)

    def send_gripper(self, close: bool) -> None:
        self.actuators.send_gripper(close)

    def stop(self) -> None:
        self.actuators.stop()

    def set_command_timeout(self, timeout_s: float) -> None:
        self.actuators.set_command_timeout(timeout_s)

    @property
    def deadman_trips(self) -> int | None:
        return getattr(self.actuators, "deadman_trips", None)

    def close(self) -> None:
        """Stop and close the actuators (when they can be closed), then the camera; the camera is
        closed even when the actuators fail."""
        try:
            self.stop()
            closer = getattr(self.actuators, "close", None)
            if callable(closer):
                closer()
        finally:
            self.camera.close()
