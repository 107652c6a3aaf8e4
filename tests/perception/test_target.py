"""ariojax.perception.target: registration, the found rules, the NumPy reference, and the three
detectors (colour, CamShift tracker, segmentation) measuring one mask alike."""

from __future__ import annotations

import math

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ariojax.kinematics import ReachCheck
from ariojax.params import camera_params, replace
from ariojax.perception import color, segmentation, tracker
from ariojax.perception import target as pt
from ariojax.reference import perception as ref

FIELDS = ("uv", "d", "wh", "phi", "theta")


@pytest.fixture(scope="module")
def cam():
    """Tiny camera: depth 40x30, colour 80x60 registered by scale 2, offset 0.5."""
    return camera_params(40, 30, color_scale=2.0, color_offset_u=0.5, color_offset_v=0.5)


def assert_same(a, b, atol=1e-4, exact_mask=True):
    """Two TargetObs agree: found, the float fields (phi modulo pi), the mask."""
    assert bool(np.asarray(a.found)) == bool(np.asarray(b.found))
    for f in FIELDS:
        x, y = np.asarray(getattr(a, f), np.float64), np.asarray(getattr(b, f), np.float64)
        if f == "phi":
            d = (x - y) % math.pi
            assert min(d, math.pi - d) <= atol, (f, x, y)
        else:
            np.testing.assert_allclose(x, y, atol=atol, err_msg=f)
    if exact_mask:
        assert np.array_equal(np.asarray(a.mask, bool), np.asarray(b.mask, bool))


def test_color_mask_to_depth_registration(cam):
    """Depth pixel (u, v) samples colour pixel floor(2u + 0.5 + 0.5) = (2u + 1, 2v + 1)."""
    mask_c = np.zeros((60, 80), bool)
    mask_c[2 * 7 + 1, 2 * 11 + 1] = True
    mask_c[2 * 3, 2 * 5] = True                          # not a sampled colour pixel
    got = np.asarray(pt.color_mask_to_depth(jnp.asarray(mask_c), cam))
    assert got.shape == (30, 40) and got.sum() == 1 and got[7, 11]
    # a shifted registration: offset -0.5 samples (2u, 2v); pixels mapped outside are False
    cam2 = replace(cam, color_offset_u=-0.5, color_offset_v=-0.5)
    got2 = np.asarray(pt.color_mask_to_depth(jnp.asarray(mask_c), cam2))
    assert got2.sum() == 1 and got2[3, 5]
    cam3 = replace(cam, color_offset_u=70.0)
    assert not np.asarray(pt.color_mask_to_depth(jnp.ones((60, 80), bool), cam3))[:, 5:].any()
    assert np.array_equal(got, ref.depth_mask(mask_c, cam)) and np.array_equal(got2, ref.depth_mask(mask_c, cam2))


def test_not_found_cases():
    cam = camera_params(80, 60)
    detect = jax.jit(lambda m, d: pt.target_from_mask(m, d, cam, 3))
    empty = detect(jnp.zeros((60, 80), bool), jnp.full((60, 80), 0.5, jnp.float32))
    assert not bool(empty.found) and float(empty.d) == 0.0 and not np.asarray(empty.mask).any()
    m = np.zeros((60, 80), bool)
    m[20:40, 35:45] = True
    no_depth = detect(jnp.asarray(m), jnp.zeros((60, 80), jnp.float32))      # visible but out of range
    assert not bool(no_depth.found) and np.array_equal(np.asarray(no_depth.mask), m)   # the mask is kept
    np.testing.assert_allclose(np.asarray(no_depth.uv), [39.5, 29.5])          # and where it is
    np.testing.assert_allclose(np.asarray(no_depth.wh), [math.sqrt(399), math.sqrt(99)], rtol=1e-5)
    assert float(no_depth.phi) == pytest.approx(math.pi / 2) and float(no_depth.d) == 0.0
    assert float(no_depth.theta) == 0.0
    tiny = detect(jnp.asarray(m & (np.arange(80) < 36)[None, :] & (np.arange(60) < 21)[:, None]),
                  jnp.full((60, 80), 0.5, jnp.float32))                        # 1 pixel < min_area 3
    assert not bool(tiny.found) and not np.asarray(tiny.mask).any()           # not in view: no mask,
    np.testing.assert_allclose(np.asarray(tiny.uv), [cam.cx, cam.cy])         # neutral fields
    for f in ("d", "wh", "phi", "theta"):
        assert np.all(np.asarray(getattr(tiny, f)) == 0.0)
    assert bool(detect(jnp.asarray(m), jnp.full((60, 80), 0.5, jnp.float32)).found)


def test_depth_is_the_median_of_valid_mask_pixels():
    cam = camera_params(80, 60)
    rng = np.random.default_rng(0)
    m = np.zeros((60, 80), bool)
    m[20:40, 35:45] = True
    depth = rng.uniform(0.3, 0.9, (60, 80)).astype(np.float32)
    depth[rng.random((60, 80)) < 0.2] = 0.0        # dropped pixels do not count
    depth[rng.random((60, 80)) < 0.05] = np.nan
    t = pt.target_from_mask(jnp.asarray(m), jnp.asarray(depth), cam)
    ok = m & (depth > 0) & np.isfinite(depth)
    assert float(t.d) == pytest.approx(np.median(depth[ok]), abs=1e-6)


def random_scene(rng, shape, cam):
    """A random rotated rectangle or ellipse mask, a tilted noisy plane with holes behind it."""
    m = np.zeros(shape, np.uint8)
    c = (rng.uniform(0.3, 0.7) * shape[1], rng.uniform(0.3, 0.7) * shape[0])
    size = tuple(rng.uniform(0.1, 0.5, 2) * shape[1])
    if rng.random() < 0.5:
        cv2.ellipse(m, (c, size, float(rng.uniform(-90, 90))), 1, -1)
    else:
        cv2.fillPoly(m, [np.round(cv2.boxPoints((c, size, float(rng.uniform(-90, 90))))).astype(np.int32)], 1)
    th = rng.uniform(-0.7, 0.7)
    u, v = np.meshgrid(np.arange(cam.width), np.arange(cam.height))
    ray = np.stack([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, np.ones(u.shape)], -1)
    n = np.array([math.sin(th), rng.uniform(-0.2, 0.2), math.cos(th)])
    depth = rng.uniform(0.3, 0.8) * n[2] / (ray @ n) + rng.normal(0, 0.002, u.shape)
    depth[rng.random(u.shape) < 0.1] = 0.0
    return m.astype(bool), depth.astype(np.float32)


@pytest.mark.parametrize("registered", [True, False])
def test_random_masks_match_the_reference(cam, registered):
    """uv, wh, phi, d, theta, found and the mask as the NumPy / OpenCV reference, with a reach check."""
    rng = np.random.default_rng(11 + registered)
    shape = (30, 40) if registered else (60, 80)
    check = ReachCheck(p_cam=np.zeros(3, np.float32), r_cam=np.eye(3, dtype=np.float32),
                       shoulder=np.array([0.0, 0.0, 0.0], np.float32), reach=np.float32(0.6))
    f = jax.jit(lambda m, d, c: pt.target_from_mask(m, d, cam, 8.0, c))
    found = 0
    for _ in range(30):
        m, depth = random_scene(rng, shape, cam)
        got = jax.device_get(f(m, depth, check))
        want = ref.target_from_mask(m, depth, cam, 8.0, check)
        assert_same(got, want, atol=2e-4)
        found += bool(want.found)
    assert 5 < found < 30                                  # some beyond the reach


def test_rendered_frames_match_the_reference(scene, moving_frames):
    """MuJoCo-rendered colour and depth: the colour path's TargetObs is the reference's of cv2.inRange's mask."""
    cam = scene.camera
    f = jax.jit(lambda rgb, d: color.detect_target(rgb, d, color.red_range(), cam))
    for fr in moving_frames[::3]:
        hsv = cv2.cvtColor(fr.bgr, cv2.COLOR_BGR2HSV)
        mask_c = (cv2.inRange(hsv, (170, 100, 50), (180, 255, 255)) | cv2.inRange(hsv, (0, 100, 50), (10, 255, 255))) > 0
        assert_same(jax.device_get(f(fr.rgb, fr.depth)), ref.target_from_mask(mask_c, fr.depth, cam), atol=2e-4)


def test_the_three_detectors_agree_on_one_mask():
    """Colour range, CamShift and segmentation on one registered frame whose colour mask is the
    segmentation mask: the same TargetObs, equal to the reference's and to hand values."""
    cam = camera_params(80, 60, color_scale=1.0)
    bgr = np.full((60, 80, 3), 90, np.uint8)
    box = ((41.3, 27.6), (36.0, 13.0), 62.0)
    cv2.fillPoly(bgr, [np.round(cv2.boxPoints(box)).astype(np.int32)], (20, 20, 220))
    seg = np.where((bgr == (20, 20, 220)).all(-1), 7, 2).astype(np.int32)
    u, v = np.meshgrid(np.arange(80), np.arange(60))
    depth = (0.45 + 0.002 * (u - cam.cx)).astype(np.float32)        # a surface turned about y
    rgb = np.ascontiguousarray(bgr[..., ::-1])
    by_color = jax.device_get(color.detect_target(rgb, depth, color.red_range(), cam))
    by_seg = jax.device_get(segmentation.target_from_segmentation(rgb, depth, seg, 7, cam, min_px=8))
    _, by_track = tracker.track(tracker.make_tracker(tracker.make_color_model(hsv_range=color.red_range())),
                                bgr, depth, cam)
    want = ref.target_from_mask(seg == 7, depth, cam, 8.0)
    for got in (by_color, by_seg, by_track):
        assert_same(got, want)
        assert_same(got, by_color, atol=0.0)
    assert bool(want.found) and np.array_equal(want.mask, seg == 7)
    assert math.degrees(float(by_color.phi)) == pytest.approx(62.0, abs=2.0)   # the long side (width 36)
    assert float(by_color.theta) == pytest.approx(-math.atan(0.002 * cam.fx / 0.45), abs=0.02)
