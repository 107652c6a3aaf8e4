"""ariojax.perception.color against OpenCV, NumPy and hand-derived values."""

from __future__ import annotations

import math

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ariojax.params import camera_params, replace
from ariojax.perception import color as pc


@pytest.fixture(scope="module")
def cam():
    """Tiny camera: depth 40x30, colour 80x60 registered by scale 2, offset 0.5."""
    return camera_params(40, 30, color_scale=2.0, color_offset_u=0.5, color_offset_v=0.5)


def rect_image(shape, centre, size, angle_deg, color_bgr, bg=(90, 90, 90)):
    img = np.full(shape + (3,), bg, np.uint8)
    pts = cv2.boxPoints((centre, size, angle_deg))
    cv2.fillPoly(img, [np.round(pts).astype(np.int32)], color_bgr)
    return img


def plane_depth(cam, theta, d0=0.5):
    """Depth of the plane through (0, 0, d0) turned by theta about the optical y axis (hand-derived)."""
    n = np.array([math.sin(theta), 0.0, math.cos(theta)])
    u, v = np.meshgrid(np.arange(cam.width), np.arange(cam.height))
    ray = np.stack([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, np.ones(u.shape)], -1)
    return (n[2] * d0 / (ray @ n)).astype(np.float32)


def test_rgb_to_hsv_matches_opencv():
    rng = np.random.default_rng(1)
    rgb = rng.integers(0, 256, (128, 128, 3), dtype=np.uint8)
    rgb[0, :8] = [[0, 0, 0], [255, 255, 255], [255, 0, 0], [0, 255, 0], [0, 0, 255], [7, 7, 7],
                  [255, 0, 1], [1, 0, 255]]
    ref = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV).astype(np.float32)
    got = np.asarray(jax.jit(pc.rgb_to_hsv)(rgb))
    assert np.array_equal(got, ref)                       # bit-exact on uint8
    # float input in [0, 1]: OpenCV's float conversion (H in degrees, S and V in [0, 1])
    rgbf = rgb.astype(np.float32) / 255.0
    reff = cv2.cvtColor(rgbf, cv2.COLOR_RGB2HSV)
    gotf = np.asarray(pc.rgb_to_hsv(rgbf))
    dh = np.abs(2.0 * gotf[..., 0] - reff[..., 0])
    assert np.minimum(dh, 360.0 - dh).max() < 1e-2
    np.testing.assert_allclose(gotf[..., 1:] / 255.0, reff[..., 1:], atol=1e-5)


@pytest.mark.parametrize("rng_hsv", [(170, 10, 100, 255, 50, 255), (35, 85, 60, 255, 40, 230)])
def test_in_color_range_matches_cv2_inrange(rng_hsv):
    rng = np.random.default_rng(2)
    hsv = np.stack([rng.integers(0, 180, (50, 50)), rng.integers(0, 256, (50, 50)),
                    rng.integers(0, 256, (50, 50))], -1).astype(np.uint8)
    h_lo, h_hi, s_lo, s_hi, v_lo, v_hi = rng_hsv
    color = pc.ColorRange(*map(float, rng_hsv))
    if h_lo <= h_hi:
        ref = cv2.inRange(hsv, (h_lo, s_lo, v_lo), (h_hi, s_hi, v_hi)) > 0
    else:
        ref = (cv2.inRange(hsv, (h_lo, s_lo, v_lo), (179, s_hi, v_hi)) |
               cv2.inRange(hsv, (0, s_lo, v_lo), (h_hi, s_hi, v_hi))) > 0
    assert np.array_equal(np.asarray(pc.in_color_range(hsv.astype(np.float32), color)), ref)
    assert np.array_equal(np.asarray(pc.in_color_range(hsv, color)), ref)     # uint8 HSV as OpenCV gives it
    assert 0 < ref.sum() < ref.size


def test_detect_target_synthetic_hand_values(cam):
    """A red 36x16 colour-px rectangle at 30 deg on grey, a green one beside it, a tilted plane."""
    bgr = rect_image((60, 80), (40.5, 30.5), (36, 16), 30.0, (20, 20, 220))
    cv2.fillPoly(bgr, [np.array([[2, 2], [14, 2], [14, 12], [2, 12]], np.int32)], (30, 200, 30))
    depth = plane_depth(cam, math.radians(15.0))
    out = pc.detect_target(bgr[..., ::-1].copy(), depth, pc.red_range(), cam)
    assert bool(out.found)
    np.testing.assert_allclose(np.asarray(out.uv), [(40.5 - 0.5) / 2, (30.5 - 0.5) / 2], atol=0.15)
    assert abs(math.degrees(float(out.phi)) - 30.0) < 2.0
    np.testing.assert_allclose(np.asarray(out.wh), [18.0, 8.0], atol=0.6)
    assert abs(math.degrees(float(out.theta)) - 15.0) < 0.5
    m = np.asarray(out.mask)
    assert float(out.d) == pytest.approx(float(np.median(depth[m])), abs=1e-6)
    assert not m[:7, :8].any()                            # the green rectangle is not the target
    # d_max cuts the depth: no valid target depth -> not found
    far = pc.detect_target(bgr[..., ::-1].copy(), depth, pc.red_range(), replace(cam, d_max=0.3))
    assert not bool(far.found)


def test_detect_target_bad_frames_no_nan_and_shape_errors(cam):
    rgb = rect_image((60, 80), (40.5, 30.5), (36, 16), 30.0, (220, 20, 20))  # RGB red
    depth = np.full((30, 40), 0.5, np.float32)
    f = jax.jit(lambda r, d: pc.detect_target(r, d, pc.red_range(), cam))
    for r, d in ((np.zeros_like(rgb), depth), (rgb, np.full_like(depth, np.nan)),
                 (rgb, np.full_like(depth, np.inf)), (rgb, np.zeros_like(depth))):
        out = f(r, d)
        assert not bool(out.found)
        assert all(np.all(np.isfinite(np.asarray(x))) for x in (out.uv, out.d, out.wh, out.phi, out.theta))
    assert bool(f(rgb, depth).found)
    with pytest.raises(ValueError, match="depth"):
        pc.detect_target(rgb, depth[:, :20], pc.red_range(), cam)
    with pytest.raises(ValueError, match="depth"):
        pc.detect_target(rgb, depth.astype(np.int32), pc.red_range(), cam)
    with pytest.raises(ValueError, match="rgb"):
        pc.detect_target(rgb[..., :2], depth, pc.red_range(), cam)
    with pytest.raises(ValueError, match="rgb"):
        pc.detect_target(rgb.astype(np.int16), depth, pc.red_range(), cam)


def test_detect_target_vmaps_over_frames_colors_and_cameras(cam):
    rgb = np.stack([rect_image((60, 80), (30.5 + 8 * i, 30.5), (30, 12), 10.0 * i, (220, 20, 20))
                    for i in range(3)])
    depth = np.full((3, 30, 40), 0.5, np.float32)
    colors = pc.ColorRange(h_lo=jnp.array([170.0, 35.0, 170.0]), h_hi=jnp.array([10.0, 85.0, 10.0]),
                           s_lo=jnp.full(3, 100.0), s_hi=jnp.full(3, 255.0), v_lo=jnp.full(3, 50.0),
                           v_hi=jnp.full(3, 255.0))
    cams = replace(jax.tree_util.tree_map(lambda x: jnp.full(3, x, jnp.float32), cam),
                   d_max=jnp.array([1.0, 1.0, 0.4]))
    out = jax.jit(jax.vmap(pc.detect_target))(rgb, depth, colors, cams)
    assert np.asarray(out.found).tolist() == [True, False, False]  # green range; depth beyond d_max
    single = pc.detect_target(rgb[0], depth[0], pc.red_range(), cam)
    np.testing.assert_allclose(np.asarray(out.uv[0]), np.asarray(single.uv), atol=1e-5)
