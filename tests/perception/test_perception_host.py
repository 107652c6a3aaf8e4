"""Unit tests of the host perception path (ariojax.perception): boundary checks, geometry, tracking."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from ariojax import perception as host
from ariojax.params import camera_params


@pytest.fixture(scope="module")
def cam():
    return camera_params(40, 30, color_scale=2.0, color_offset_u=0.5, color_offset_v=0.5)


def red_rect(centre, size, angle, shape=(60, 80)):
    img = np.full(shape + (3,), 90, np.uint8)
    cv2.fillPoly(img, [np.round(cv2.boxPoints((centre, size, angle))).astype(np.int32)], (20, 20, 220))
    return img


def test_check_frame_errors_name_the_array(cam):
    bgr = np.zeros((60, 80, 3), np.uint8)
    depth = np.full((30, 40), 0.5, np.float32)
    cases = [(bgr[:, :40], depth, r"bgr: expected shape \(60, 80, 3\)"),
             (bgr[..., 0], depth, "bgr: expected shape"),
             (bgr.astype(np.float32), depth, "bgr: expected dtype uint8, got float32"),
             (bgr, depth[:20], r"depth: expected shape \(30, 40\), got \(20, 40\)"),
             (bgr, (depth * 1000).astype(np.uint16), "depth: expected float metres.*uint16"),
             (bgr.tolist(), depth, "bgr: expected a numpy array"),
             (bgr, None, "depth: expected a numpy array")]
    for b, d, msg in cases:
        with pytest.raises(ValueError, match=msg):
            host.check_frame(b, d, cam)
        with pytest.raises(ValueError, match=msg):
            host.track(host.make_tracker(host.make_color_model(hsv_range=host.red_range())), b, d, cam)
    b, d = host.check_frame(bgr, depth.astype(np.float64), cam)
    assert d.dtype == np.float32 and b.shape == (60, 80, 3)


def test_make_color_model_errors():
    with pytest.raises(ValueError, match="exactly one"):
        host.make_color_model()
    with pytest.raises(ValueError, match="exactly one"):
        host.make_color_model(np.zeros((4, 4, 3), np.uint8), hsv_range=host.red_range())
    with pytest.raises(ValueError, match="template_bgr: expected uint8"):
        host.make_color_model(np.zeros((4, 4), np.uint8))
    with pytest.raises(ValueError, match="no pixel with saturation"):
        host.make_color_model(np.full((4, 4, 3), 128, np.uint8))     # grey: no colour


@pytest.mark.parametrize("w,h,angle,expect", [(40, 10, 30.0, 30.0), (10, 40, 30.0, -60.0),
                                              (40, 10, 90.0, 90.0), (40, 10, -90.0, 90.0),
                                              (10, 40, 0.0, 90.0), (40, 10, 135.0, -45.0)])
def test_rect_phi_hand_values(w, h, angle, expect):
    phi = host.rect_phi(((0, 0), (w, h), angle))
    assert math.degrees(phi) == pytest.approx(expect, abs=1e-9)
    assert -math.pi / 2 < phi <= math.pi / 2


def test_rect_phi_matches_the_long_side_of_box_points():
    rng = np.random.default_rng(0)
    for _ in range(50):
        rect = ((10.0, 10.0), tuple(rng.uniform(2, 30, 2)), float(rng.uniform(-180, 180)))
        pts = cv2.boxPoints(rect)
        e1, e2 = pts[1] - pts[0], pts[2] - pts[1]
        e = e1 if np.linalg.norm(e1) >= np.linalg.norm(e2) else e2
        ref = math.atan2(e[1], e[0])
        d = (host.rect_phi(rect) - ref) % math.pi
        assert min(d, math.pi - d) < 1e-4


def test_template_model_back_projection_separates_colours():
    img = red_rect((40, 30), (30, 12), 0.0)
    img[5:15, 5:20] = (30, 200, 30)                      # green
    img[40:55, 50:70] = (220, 40, 20)                    # blue
    model = host.make_color_model(img[24:37, 25:56])     # template crop of the red bar (+ grey)
    bp = host.back_project(model, img)
    assert bp[30, 40] == 255 and bp[10, 10] == 0 and bp[47, 60] == 0 and bp[2, 2] == 0


def test_track_follows_and_rotates_then_loses_and_redetects(cam):
    """Synthetic bars (hand-known centre and angle): tracked, lost when removed, found again."""
    state = host.make_tracker(host.make_color_model(hsv_range=host.red_range()))
    depth = np.full((30, 40), 0.5, np.float32)
    for k in range(6):
        centre, angle = (24.5 + 5 * k, 28.5 + 2 * k), -20.0 + 15 * k
        state, obs = host.track(state, red_rect(centre, (34, 12), angle), depth, cam)
        assert bool(obs.found) and state.window is not None
        np.testing.assert_allclose(obs.uv, [(centre[0] - 0.5) / 2, (centre[1] - 0.5) / 2], atol=0.3)
        d = (float(obs.phi) - math.radians(angle)) % math.pi
        assert math.degrees(min(d, math.pi - d)) < 3.0
        assert float(obs.d) == pytest.approx(0.5) and abs(float(obs.theta)) < 1e-6
        np.testing.assert_allclose(obs.wh, [17.0, 6.0], atol=1.0)
    state, obs = host.track(state, np.full((60, 80, 3), 90, np.uint8), depth, cam)
    assert not bool(obs.found) and state.window is None and not obs.mask.any()
    # reappears far from the old window: global re-detection
    state, obs = host.track(state, red_rect((15.5, 45.5), (30, 10), 70.0), depth, cam)
    assert bool(obs.found)
    np.testing.assert_allclose(obs.uv, [7.5, 22.5], atol=0.3)


def test_track_picks_the_target_blob_not_a_small_one(cam):
    img = red_rect((50.5, 30.5), (34, 14), 10.0)
    img[5:8, 5:8] = (20, 20, 220)                        # a 3x3 red speck
    state, obs = host.track(host.make_tracker(host.make_color_model(hsv_range=host.red_range())), img,
                            np.full((30, 40), 0.5, np.float32), cam)
    assert bool(obs.found) and not obs.mask[:5, :5].any()
    np.testing.assert_allclose(obs.uv, [25.0, 15.0], atol=0.3)


def test_min_area_threshold(cam):
    """min_area_px = 8 depth px = 32 colour px: a 5x6 block (30 px) is not found, 6x6 (36 px) is."""
    depth = np.full((30, 40), 0.5, np.float32)
    for rows, found in ((5, False), (6, True)):
        img = np.full((60, 80, 3), 90, np.uint8)
        img[20:20 + rows, 30:36] = (20, 20, 220)
        _, obs = host.track(host.make_tracker(host.make_color_model(hsv_range=host.red_range())), img,
                            depth, cam)
        assert bool(obs.found) == found


def test_plane_tilt_and_median_match_numpy_on_a_hand_plane(cam):
    theta = math.radians(25.0)
    n = np.array([math.sin(theta), 0.0, math.cos(theta)])
    u, v = np.meshgrid(np.arange(40), np.arange(30))
    ray = np.stack([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, np.ones(u.shape)], -1)
    depth = (0.5 * n[2] / (ray @ n)).astype(np.float32)
    mask = np.zeros((30, 40), bool)
    mask[5:25, 8:32] = True
    assert math.degrees(host.plane_tilt(depth, mask, cam)) == pytest.approx(25.0, abs=0.05)
    d, cnt = host.median_depth(depth, mask, cam)
    assert cnt == mask.sum() and d == pytest.approx(float(np.median(depth[mask])))
    holes = depth.copy()
    holes[mask] = np.nan
    assert host.median_depth(holes, mask, cam) == (0.0, 0)
    assert host.plane_tilt(holes, mask, cam) == 0.0
