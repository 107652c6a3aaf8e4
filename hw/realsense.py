"""Intel RealSense RGB-D camera adapter (``pyrealsense2``, the ``[hw]`` extra).

The DS325 of the paper is discontinued; a RealSense (D4xx/D5xx, L5xx) is what users have.
:class:`RealSenseCamera` turns the SDK's framesets into :class:`ariojax.hw.driver.Frame`:

- colour aligned to depth (``rs.align(rs.stream.depth)``): the colour image is resampled onto the
  depth pixels, so it has the depth resolution and ``CameraParams.color_scale = 1``, offsets 0;
- depth ``z16`` times the sensor's depth scale (``depth_units``, e.g. 0.001) -> float32 metres; the
  SDK's 0 (no data) stays 0 (invalid for the planner);
- colour as BGR uint8 (``rgb8`` streams are converted);
- timestamps: the frame's SDK timestamp (ms) moved onto the host's monotonic clock by the offset
  measured at the first frame (so a camera that repeats timestamps or stops stamping is caught by
  the watchdog as frozen / stale); ``seq`` = the SDK frame number;
- :func:`camera_params` = the depth stream's intrinsics (fx, fy, ppx, ppy; distortion must be
  none or inverse Brown-Conrady close to zero: the planner is a pinhole model).

The frame source is anything with ``poll_for_frames()`` returning a frameset or a falsy value: a
started ``rs.pipeline`` (:func:`open_pipeline`) on the robot, an ``rs.syncer`` fed by an
``rs.software_device`` in the tests. The camera alone is not a robot: :func:`realsense_driver`
pairs it with actuators (the real arm/base driver, or ``ariojax.hw.driver.KinematicRobot`` for a dry run).
"""

from __future__ import annotations

import time
from typing import Any, Callable

import numpy as np

from ariojax.params import CameraParams
from ariojax.hw.driver import Frame


def import_rs():
    """``pyrealsense2``, or ImportError explaining how to get it."""
    try:
        import pyrealsense2 as rs
    except ImportError as e:
        raise ImportError(f"pyrealsense2 is not usable ({e}); install the [hw] extra: pip install 'ariojax[hw]' "
                          "(x86_64 wheels; needs libusb-1.0)") from e
    return rs


def camera_params(intrinsics, d_min: float = 0.15, d_max: float = 1.0) -> CameraParams:
    """rs.intrinsics of the depth stream -> CameraParams (colour aligned to depth: scale 1, offset 0)."""
    coeffs = np.asarray(list(intrinsics.coeffs), np.float64)
    if np.any(np.abs(coeffs) > 1e-3):
        raise ValueError(f"intrinsics.coeffs: the planner is a pinhole model; distortion {coeffs.tolist()} "
                         "is too large (use a rectified depth stream)")
    return CameraParams(width=int(intrinsics.width), height=int(intrinsics.height), fx=float(intrinsics.fx),
                        fy=float(intrinsics.fy), cx=float(intrinsics.ppx), cy=float(intrinsics.ppy),
                        d_min=float(d_min), d_max=float(d_max), color_scale=1.0, color_offset_u=0.0,
                        color_offset_v=0.0)


def depth_metres(z16: np.ndarray, depth_scale: float) -> np.ndarray:
    """Raw z16 depth (H, W) uint16 and metres per unit -> float32 metres (0 stays 0 = invalid)."""
    if z16.dtype != np.uint16:
        raise ValueError(f"depth: expected z16 (uint16) data, got {z16.dtype}")
    return (z16.astype(np.float32) * np.float32(depth_scale)).astype(np.float32)


class RealSenseCamera:
    """Aligned RGB-D frames from a RealSense frame source (see the module docstring)."""

    def __init__(self, source: Any, depth_scale: float, clock: Callable[[], float] = time.monotonic,
                 on_close: Callable[[], None] | None = None):
        rs = import_rs()
        if not depth_scale > 0:
            raise ValueError(f"depth_scale: expected metres per unit > 0, got {depth_scale!r}")
        self._rs = rs
        self._source = source
        self._align = rs.align(rs.stream.depth)
        self.depth_scale = float(depth_scale)
        self._clock = clock
        self._offset: float | None = None
        self._on_close = on_close
        self.intrinsics = None

    def now(self) -> float:
        """The host clock frames are stamped on, s."""
        return self._clock()

    def read_frame(self) -> Frame | None:
        """The newest aligned frame (older queued ones are dropped), or None when the source has none ready."""
        frames = None
        while True:
            f = self._source.poll_for_frames()
            if not f:
                break
            frames = f
        if frames is None:
            return None
        frames = frames.as_frameset()
        if frames.size() < 2:
            return None
        aligned = self._align.process(frames)
        d, c = aligned.get_depth_frame(), aligned.get_color_frame()
        if not d or not c:
            return None
        self.intrinsics = d.profile.as_video_stream_profile().intrinsics
        depth = depth_metres(np.asanyarray(d.get_data()).copy(), self.depth_scale)
        color = np.asanyarray(c.get_data()).copy()
        fmt = c.profile.format()
        if fmt == self._rs.format.rgb8:
            color = np.ascontiguousarray(color[..., ::-1])
        elif fmt != self._rs.format.bgr8:
            raise ValueError(f"color: expected a bgr8 or rgb8 stream, got {fmt}")
        t_d, t_c = d.get_timestamp() / 1e3, c.get_timestamp() / 1e3
        if self._offset is None:
            self._offset = self._clock() - t_d
        return Frame(color=color, depth=depth, t_color=t_c + self._offset, t_depth=t_d + self._offset,
                     seq=int(d.get_frame_number()))

    def camera_params(self, d_min: float = 0.15, d_max: float = 1.0) -> CameraParams:
        """CameraParams of the depth stream (after the first frame, or from the pipeline profile)."""
        if self.intrinsics is None:
            raise ValueError("intrinsics: no frame read yet; call read_frame() first or use open_pipeline()")
        return camera_params(self.intrinsics, d_min, d_max)

    def close(self) -> None:
        """Stop the source (pipeline) if this camera owns it."""
        if self._on_close is not None:
            self._on_close()
            self._on_close = None


def open_pipeline(width: int = 320, height: int = 240, fps: int = 30, serial: str | None = None
                  ) -> tuple[RealSenseCamera, CameraParams]:
    """Start a RealSense pipeline (depth z16 + colour bgr8 at width x height) -> (camera, its CameraParams)."""
    rs = import_rs()
    pipe, cfg = rs.pipeline(), rs.config()
    if serial:
        cfg.enable_device(serial)
    cfg.enable_stream(rs.stream.depth, width, height, rs.format.z16, fps)
    cfg.enable_stream(rs.stream.color, width, height, rs.format.bgr8, fps)
    profile = pipe.start(cfg)
    scale = profile.get_device().first_depth_sensor().get_depth_scale()
    intr = profile.get_stream(rs.stream.depth).as_video_stream_profile().intrinsics
    cam = RealSenseCamera(pipe, scale, on_close=pipe.stop)
    cam.intrinsics = intr
    return cam, camera_params(intr)


def realsense_driver(camera: RealSenseCamera, robot_params, actuators=None):
    """A RobotDriver: the RealSense camera plus ``actuators`` (default: a dry-run KinematicRobot at q_home)."""
    from ariojax.hw.driver import CameraRobotDriver, KinematicRobot
    if actuators is None:
        actuators = KinematicRobot(np.asarray(robot_params.q_home), np.asarray(robot_params.q_min),
                                   np.asarray(robot_params.q_max), float(robot_params.wheel_radius),
                                   float(robot_params.track), camera.now)
    return CameraRobotDriver(camera, actuators)
