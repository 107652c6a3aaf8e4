"""The robot driver protocol, its data records and the host-side boundary checks.

A driver is everything the on-robot loop talks to: the wrist RGB-D camera, the joint encoders, the
base odometry, and the actuators (arm joint rates, wheel speeds, gripper). Times are seconds on the
driver's own clock (:meth:`RobotDriver.now`): wall-clock for hardware, simulated time for
:class:`hw.mujoco_driver.MujocoDriver`, recorded time for :class:`hw.replay.ReplayDriver`.

Units at the boundary: depth in metres (float32, invalid = 0), colour BGR uint8 at the colour
resolution (``camera.color_scale`` times the depth resolution), joint positions in rad, joint rates
and wheel speeds in rad/s, odometry in m and rad. :func:`check_frame`, :func:`check_joints`,
:func:`check_odometry` and :func:`check_command` raise ``ValueError`` naming the offending field.
"""

from __future__ import annotations

import dataclasses
from typing import Protocol, runtime_checkable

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

    def close(self) -> None:
        """Release the hardware / simulator."""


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


# ----------------------------------------------------------------------------- composition

def wheels_to_twist(wheels, wheel_radius: float, track: float) -> tuple[float, float]:
    """Differential drive: wheel speeds (left, right) rad/s -> (forward speed m/s, yaw rate rad/s)."""
    left, right = float(wheels[0]), float(wheels[1])
    return 0.5 * wheel_radius * (left + right), wheel_radius * (right - left) / track


class KinematicRobot:
    """Actuators without hardware (dry run): commanded rates integrated open-loop, clipped to the joint ranges.

    For running a real camera in the loop on a desk (``--driver realsense`` without the ARIO arm):
    q (6,) follows the commanded arm rates, base yaw and odometry follow the wheel speeds.
    """

    def __init__(self, q0, q_min, q_max, wheel_radius: float, track: float, clock):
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
        self._advance()
        return JointState(q=self._q.copy(), t=self._t)

    def read_odometry(self) -> Odometry:
        self._advance()
        return Odometry(x=float(self._xy[0]), y=float(self._xy[1]), yaw=float(self._q[0]), t=self._t)

    def send_joint_rates(self, qdot) -> None:
        self._advance()
        self._qdot = np.asarray(qdot, np.float64).copy()

    def send_wheels(self, wheels) -> None:
        self._advance()
        self._wheels = np.asarray(wheels, np.float64).copy()

    def send_gripper(self, close: bool) -> None:
        self.gripper_closed = bool(close)

    def stop(self) -> None:
        self._advance()
        self._qdot, self._wheels = np.zeros(N_JOINTS), np.zeros(2)

    @property
    def commanded(self) -> tuple[np.ndarray, np.ndarray]:
        """The velocities being executed: (qdot (6,), wheels (2,))."""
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

    def close(self) -> None:
        self.stop()
        self.camera.close()
