"""ariojax.hw.realsense against the SDK's software device: aligned colour, metres, intrinsics, timestamps."""

import time

import numpy as np
import pytest

from ariojax.hw.driver import check_frame

try:
    import pyrealsense2 as rs
    rs.software_device()
    SKIP = None
except Exception as e:  # ImportError, or the wheel's shared libraries (libusb-1.0) missing
    SKIP = f"pyrealsense2 not usable here ({type(e).__name__}: {e}); install the [hw] extra and libusb-1.0"

pytestmark = pytest.mark.skipif(SKIP is not None, reason=SKIP or "")

if SKIP is None:
    from ariojax.hw.realsense import RealSenseCamera, camera_params, depth_metres

W, H = 40, 30
FX, FY, PPX, PPY = 50.0, 52.0, 19.5, 14.5
UNITS = 0.001


def _intr(w=W, h=H):
    i = rs.intrinsics()
    i.width, i.height, i.fx, i.fy, i.ppx, i.ppy = w, h, FX, FY, (w - 1) / 2.0, (h - 1) / 2.0
    i.model, i.coeffs = rs.distortion.none, [0.0] * 5
    return i


class SoftwareCamera:
    """A software RealSense: depth z16 + colour streams, an extrinsic depth -> colour translation.

    ``poll_for_frames`` pairs the two sensors' frames into a frameset (as a device's pipeline does)
    through an SDK processing block; the SDK's own ``rs.syncer`` pairs software frames by arrival
    timing and proved unreliable in a test.
    """

    def __init__(self, color_fmt=None, translation=(0.0, 0.0, 0.0), size=(W, H)):
        self.w, self.h = size
        color_fmt = rs.format.bgr8 if color_fmt is None else color_fmt
        self.dev = rs.software_device()
        self.ds, self.cs = self.dev.add_sensor("Depth"), self.dev.add_sensor("Color")
        self.ds.add_read_only_option(rs.option.depth_units, UNITS)
        self.dp = self._stream(self.ds, rs.stream.depth, 0, rs.format.z16, 2)
        self.cp = self._stream(self.cs, rs.stream.color, 1, color_fmt, 3)
        ext = rs.extrinsics()
        ext.rotation, ext.translation = [1, 0, 0, 0, 1, 0, 0, 0, 1], list(translation)
        self.dp.register_extrinsics_to(self.cp, ext)
        self.qd, self.qc, self.out = rs.frame_queue(8, True), rs.frame_queue(8, True), rs.frame_queue(8, True)
        self.ds.open(self.dp)
        self.cs.open(self.cp)
        self.ds.start(self.qd)
        self.cs.start(self.qc)
        self._pair = {}
        self._block = rs.processing_block(self._compose)
        self._block.start(self.out)
        self.n = 0
        self.pushed = {}

    def _compose(self, frame, source):
        source.frame_ready(source.allocate_composite_frame([self._pair["d"], self._pair["c"]]))

    def _stream(self, sensor, kind, uid, fmt, bpp):
        vs = rs.video_stream()
        vs.type, vs.index, vs.uid, vs.width, vs.height, vs.fps, vs.bpp, vs.fmt = kind, 0, uid, self.w, self.h, 30, bpp, fmt
        vs.intrinsics = _intr(self.w, self.h)
        return sensor.add_video_stream(vs)

    def push(self, z16, color, t_ms):
        for sensor, prof, pix, bpp in ((self.ds, self.dp, z16, 2), (self.cs, self.cp, color, 3)):
            f = rs.software_video_frame()
            f.pixels, f.bpp, f.stride, f.timestamp = np.ascontiguousarray(pix), bpp, self.w * bpp, float(t_ms)
            f.domain, f.frame_number, f.profile = rs.timestamp_domain.hardware_clock, self.n, prof.as_video_stream_profile()
            if bpp == 2:
                f.depth_units = UNITS
            sensor.on_video_frame(f)
        self.pushed[self.n] = float(t_ms)
        self.n += 1

    def poll_for_frames(self):
        """A depth + colour frameset when both have arrived, else None (the adapter's frame source API)."""
        for key, q in (("d", self.qd), ("c", self.qc)):
            if key not in self._pair:
                f = q.poll_for_frame()
                if f:
                    self._pair[key] = f
        if len(self._pair) < 2:
            return None
        self._block.invoke(self._pair["d"])
        fs = self.out.wait_for_frame(1000)
        self._pair = {}
        return fs

    def close(self):
        for s in (self.ds, self.cs):
            s.stop()
            s.close()


def _read(cam, sw, z16, color, t_ms=0.0, tries=8):
    """Push the same images until the source releases an aligned frame."""
    for i in range(tries):
        sw.push(z16, color, t_ms + 33.0 * i)
        for _ in range(40):  # the sensors deliver on their own threads: poll for a while
            f = cam.read_frame()
            if f is not None:
                return f
            time.sleep(0.005)
    raise AssertionError("no frameset from the software device")


def _scene(w=W, h=H):
    z16 = np.full((h, w), 500, np.uint16)          # a wall at 0.5 m
    z16[10:20, 12:24] = 300                        # a box at 0.3 m
    z16[0, :5] = 0                                 # no data
    color = np.zeros((h, w, 3), np.uint8)
    color[..., 1] = (np.arange(w)[None, :] // 8) * 40   # vertical bands, 8 px wide
    color[10:20, 12:24] = (10, 20, 250)            # a red box (BGR)
    return z16, color


def test_depth_in_metres_and_intrinsics():
    sw = SoftwareCamera()
    try:
        cam = RealSenseCamera(sw, depth_scale=sw.ds.as_depth_sensor().get_depth_scale(), clock=lambda: 100.0)
        z16, color = _scene()
        f = _read(cam, sw, z16, color)
        np.testing.assert_allclose(f.depth[H // 2, 2], 0.5, rtol=1e-6)
        np.testing.assert_allclose(f.depth[15, 15], 0.3, rtol=1e-6)
        assert f.depth.dtype == np.float32 and np.all(f.depth[0, :5] == 0.0)
        np.testing.assert_allclose(f.depth, z16 * UNITS, rtol=1e-6)
        cp = cam.camera_params(d_min=0.2, d_max=4.0)
        assert (cp.width, cp.height) == (W, H)
        assert (cp.fx, cp.fy, cp.cx, cp.cy) == pytest.approx((FX, FY, PPX, PPY))
        assert (cp.color_scale, cp.d_min, cp.d_max) == (1.0, 0.2, 4.0)
        check_frame(f, cp)  # shapes, dtypes, units pass the loop's boundary checks
    finally:
        sw.close()


def test_colour_aligned_to_depth_identity_and_rgb_converted():
    for fmt, flip in ((rs.format.bgr8, False), (rs.format.rgb8, True)):
        sw = SoftwareCamera(color_fmt=fmt)
        try:
            cam = RealSenseCamera(sw, depth_scale=UNITS)
            z16, color = _scene()
            f = _read(cam, sw, z16, color[..., ::-1] if flip else color)
            valid = z16 > 0
            assert f.color.shape == (H, W, 3) and f.color.dtype == np.uint8
            assert np.array_equal(f.color[valid], color[valid])
        finally:
            sw.close()


def test_colour_alignment_follows_the_extrinsics():
    # colour camera 4 cm to the right of the depth camera (depth -> colour translation +x): a wall point
    # at z = 0.5 m lands fx * 0.04 / 0.5 = 4 px further right in the colour image
    sw = SoftwareCamera(translation=(0.04, 0.0, 0.0))
    try:
        cam = RealSenseCamera(sw, depth_scale=UNITS)
        z16 = np.full((H, W), 500, np.uint16)
        color = np.zeros((H, W, 3), np.uint8)
        color[..., 0] = (np.arange(W)[None, :] // 8) * 50
        f = _read(cam, sw, z16, color)
        shift = int(round(FX * 0.04 / 0.5))
        inner = slice(8, W - 8 - shift)
        u = np.arange(W)[inner]
        assert np.array_equal(f.color[:, inner, 0], color[:, u + shift, 0])
    finally:
        sw.close()


def test_timestamps_on_the_host_clock_and_seq():
    clock = [1000.0]
    sw = SoftwareCamera()
    try:
        cam = RealSenseCamera(sw, depth_scale=UNITS, clock=lambda: clock[0])
        z16, color = _scene()
        f1 = _read(cam, sw, z16, color, t_ms=5000.0)
        clock[0] = 1000.5
        f2 = _read(cam, sw, z16, color, t_ms=max(sw.pushed.values()) + 33.0)
        assert f1.t_depth == 1000.0                         # device clock put on the host clock at frame 1
        t1_dev = sw.pushed[f1.seq] / 1e3                    # seq = the SDK frame number of that frame
        assert f2.seq > f1.seq
        assert f2.t_depth == pytest.approx(1000.0 + sw.pushed[f2.seq] / 1e3 - t1_dev, abs=1e-9)
        assert f2.t_depth - f1.t_depth > 0.03               # device time, not the host clock (moved 0.5 s)
        assert f2.t_color == pytest.approx(f2.t_depth)
    finally:
        sw.close()


def test_rejects_bad_inputs():
    with pytest.raises(ValueError, match="z16"):
        depth_metres(np.zeros((2, 2), np.float32), 0.001)
    i = _intr()
    i.coeffs = [0.2, 0.0, 0.0, 0.0, 0.0]
    with pytest.raises(ValueError, match="distortion"):
        camera_params(i)
