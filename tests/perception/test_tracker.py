"""ariojax.perception.tracker: boundary checks, colour models, CamShift tracking on synthetic and
MuJoCo-rendered sequences (ground truth: MuJoCo's poses and segmentation), against the colour detector."""

from __future__ import annotations

import math

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from perception_scene import HALF, tilted_frame

from ariojax.kinematics import ReachCheck
from ariojax.params import camera_params
from ariojax.perception import color as pc
from ariojax.perception import tracker as host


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
            host.track(host.make_tracker(host.make_color_model(hsv_range=pc.red_range())), b, d, cam)
    b, d = host.check_frame(bgr, depth.astype(np.float64), cam)
    assert d.dtype == np.float32 and b.shape == (60, 80, 3)


def test_make_color_model_errors():
    with pytest.raises(ValueError, match="exactly one"):
        host.make_color_model()
    with pytest.raises(ValueError, match="exactly one"):
        host.make_color_model(np.zeros((4, 4, 3), np.uint8), hsv_range=pc.red_range())
    with pytest.raises(ValueError, match="template_bgr: expected uint8"):
        host.make_color_model(np.zeros((4, 4), np.uint8))
    with pytest.raises(ValueError, match="no pixel with saturation"):
        host.make_color_model(np.full((4, 4, 3), 128, np.uint8))     # grey: no colour


def test_template_model_back_projection_separates_colours():
    img = red_rect((40, 30), (30, 12), 0.0)
    img[5:15, 5:20] = (30, 200, 30)                      # green
    img[40:55, 50:70] = (220, 40, 20)                    # blue
    model = host.make_color_model(img[24:37, 25:56])     # template crop of the red bar (+ grey)
    bp = host.back_project(model, img)
    assert bp[30, 40] == 255 and bp[10, 10] == 0 and bp[47, 60] == 0 and bp[2, 2] == 0


def test_track_follows_and_rotates_then_loses_and_redetects(cam):
    """Synthetic bars (hand-known centre and angle): tracked, lost when removed, found again."""
    state = host.make_tracker(host.make_color_model(hsv_range=pc.red_range()))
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


def test_warm_up_then_track(cam):
    state = host.make_tracker(host.make_color_model(hsv_range=pc.red_range()))
    host.warm_up(state, cam)
    _, obs = host.track(state, red_rect((40.5, 30.5), (30, 12), 20.0), np.full((30, 40), 0.5, np.float32), cam)
    assert bool(obs.found) and isinstance(obs.uv, np.ndarray) and obs.mask.shape == (30, 40)


def test_track_picks_the_target_blob_not_a_small_one(cam):
    img = red_rect((50.5, 30.5), (34, 14), 10.0)
    img[5:8, 5:8] = (20, 20, 220)                        # a 3x3 red speck
    state, obs = host.track(host.make_tracker(host.make_color_model(hsv_range=pc.red_range())), img,
                            np.full((30, 40), 0.5, np.float32), cam)
    assert bool(obs.found) and not obs.mask[:5, :5].any()
    np.testing.assert_allclose(obs.uv, [25.0, 15.0], atol=0.3)


def test_min_area_threshold(cam):
    """min_area_px = 8 depth px = 32 colour px: a 5x6 block (30 px) is not found, 6x6 (36 px) is."""
    depth = np.full((30, 40), 0.5, np.float32)
    for rows, found in ((5, False), (6, True)):
        img = np.full((60, 80, 3), 90, np.uint8)
        img[20:20 + rows, 30:36] = (20, 20, 220)
        _, obs = host.track(host.make_tracker(host.make_color_model(hsv_range=pc.red_range())), img,
                            depth, cam)
        assert bool(obs.found) == found


# ----------------------------------------------------------------------------- rendered sequences

def angle_err_deg(a, b) -> float:
    """Difference of two axis angles (modulo pi), degrees."""
    d = (float(a) - float(b)) % math.pi
    return math.degrees(min(d, math.pi - d))


def run_host(frames, camera, model=None, reach=None):
    state = host.make_tracker(model or host.make_color_model(hsv_range=pc.red_range()))
    outs, windows = [], []
    for f in frames:
        state, obs = host.track(state, f.bgr, f.depth, camera, reach)
        outs.append(obs)
        windows.append(state.window)
    return outs, windows


@pytest.fixture(scope="module")
def detect_batch(scene):
    """jit(vmap) of the batched detector at the test's colour resolution (compiled once)."""
    cam = scene.camera
    f = jax.jit(jax.vmap(lambda rgb, d, color: pc.detect_target(rgb, d, color, cam),
                         in_axes=(0, 0, None)))
    return lambda frames, key="rgb": f(jnp.stack([getattr(fr, key) for fr in frames]),
                                       jnp.stack([fr.depth for fr in frames]), pc.red_range())


def iou(a, b) -> float:
    return float(np.sum(a & b) / max(np.sum(a | b), 1))


def test_moving_turning_target_with_distractors_and_occlusion(scene, moving_frames, detect_batch):
    frames = moving_frames
    assert sum(f.occluded for f in frames) >= 6          # the pole crosses the target in these frames
    outs, _ = run_host(frames, scene.camera)
    jo = jax.device_get(detect_batch(frames))
    gt_uv = np.stack([f.uv for f in frames])
    h_uv = np.stack([o.uv for o in outs])
    e_host = np.linalg.norm(h_uv - gt_uv, axis=1)
    e_jax = np.linalg.norm(jo.uv - gt_uv, axis=1)
    p_host = np.array([angle_err_deg(o.phi, f.phi) for o, f in zip(outs, frames)])
    p_jax = np.array([angle_err_deg(p, f.phi) for p, f in zip(jo.phi, frames)])
    occ = np.array([f.occluded for f in frames])
    print(f"\nmoving: host centre err mean {e_host.mean():.2f} max {e_host.max():.2f} px "
          f"(occluded max {e_host[occ].max():.2f}), phi err mean {p_host.mean():.2f} max {p_host.max():.2f} deg; "
          f"jax centre err mean {e_jax.mean():.2f} max {e_jax.max():.2f} px, phi mean {p_jax.mean():.2f} "
          f"max {p_jax.max():.2f} deg")
    assert all(bool(o.found) for o in outs) and bool(np.all(jo.found))
    for e, p in ((e_host, p_host), (e_jax, p_jax)):
        assert e.max() < 2.0 and e[~occ].max() < 0.6 and e.mean() < 0.8
        assert p.max() < 10.0 and p.mean() < 3.0
    # host and batched agree: CamShift's region holds the whole colour mask, and both measure it alike
    for f in ("uv", "d", "wh", "phi", "theta", "mask"):
        np.testing.assert_array_equal(np.stack([getattr(o, f) for o in outs]), getattr(jo, f), err_msg=f)
    # depth: the top face's true depth; size: the plate's projected size (21 x 10.5 px at 0.61 m)
    gt_z = np.array([f.z_target for f in frames])
    assert np.abs(jo.d - gt_z).max() < 0.004
    fx = float(scene.camera.fx)
    gt_wh = np.stack([2 * np.array(HALF[:2]) * fx / z for z in gt_z])
    assert np.abs(jo.wh[~occ] - gt_wh[~occ]).max() < 1.0
    # a flat plate on the table, camera pitched about its x axis: no tilt about y
    assert np.abs(jo.theta).max() < math.radians(1.0)
    # masks against MuJoCo's segmentation of the depth rays
    for o, m, f in zip(outs, jo.mask, frames):
        assert iou(o.mask, f.seg) > 0.8 and iou(m, f.seg) > 0.8
        assert np.array_equal(o.mask, m)


def test_simulator_rgb_at_depth_resolution(scene, moving_frames, detect_batch):
    """The simulator's RGB comes through the depth rays: (H, W, 3) taken as registered."""
    jo = jax.device_get(detect_batch(moving_frames, key="rgb_depth_res"))
    e = np.linalg.norm(jo.uv - np.stack([f.uv for f in moving_frames]), axis=1)
    p = np.array([angle_err_deg(a, f.phi) for a, f in zip(jo.phi, moving_frames)])
    print(f"\ndepth-res rgb: centre err mean {e.mean():.2f} max {e.max():.2f} px, "
          f"phi err mean {p.mean():.2f} max {p.max():.2f} deg")
    assert bool(np.all(jo.found)) and e.max() < 2.0 and p.max() < 10.0
    for m, f in zip(jo.mask, moving_frames):
        assert iou(m, f.seg) > 0.9


def test_track_lost_when_target_leaves_view_and_recovered(scene, leave_frames, detect_batch):
    cam = scene.camera
    outs, windows = run_host(leave_frames, cam)
    jo = jax.device_get(detect_batch(leave_frames))
    inside = [bool(np.all((f.corners >= 1) & (f.corners <= [cam.width - 2, cam.height - 2])))
              for f in leave_frames]
    outside = [bool(np.all(f.corners[:, 0] > cam.width + 1)) for f in leave_frames]
    assert sum(outside) >= 3 and sum(inside) >= 6
    first_out = outside.index(True)
    returned = [i for i in range(first_out, len(leave_frames)) if inside[i]]
    assert returned                                       # the target comes back into view
    for i, f in enumerate(leave_frames):
        if outside[i]:
            assert not bool(outs[i].found) and windows[i] is None and not bool(jo.found[i])
            assert not np.any(outs[i].mask) and not np.any(jo.mask[i])
        if inside[i]:
            assert bool(outs[i].found) and bool(jo.found[i])
            assert np.linalg.norm(outs[i].uv - f.uv) < 1.0
            assert np.linalg.norm(jo.uv[i] - f.uv) < 1.0
            assert angle_err_deg(outs[i].phi, f.phi) < 10.0
    for o in outs:
        assert np.all(np.isfinite(o.uv)) and np.isfinite(o.d)


def test_found_false_out_of_reach(scene, moving_frames):
    """B0 = the scene's world frame; the reach test uses the camera pose MuJoCo reports."""
    cam = scene.camera
    frames = moving_frames[::6]
    pos, r_opt = scene.optical()
    for shoulder, expect in (((-0.10, 0.0, 0.45), True), ((-0.75, 0.0, 0.45), False)):
        check = ReachCheck(p_cam=pos, r_cam=r_opt, shoulder=np.array(shoulder), reach=np.float32(0.6))
        dist = [np.linalg.norm(f.p_target - shoulder) for f in frames]
        assert all((dd < 0.55) == expect and (dd > 0.65) != expect for dd in dist)
        outs, windows = run_host(frames, cam, reach=check)
        assert all(bool(o.found) == expect for o in outs)
        assert all(w is not None for w in windows)      # still tracked, only unreachable
        batch = jax.jit(jax.vmap(lambda r, d, c: pc.detect_target(r, d, pc.red_range(), cam, reach=c),
                                 in_axes=(0, 0, None)))
        jo = batch(np.stack([f.rgb for f in frames]), np.stack([f.depth for f in frames]), check)
        assert np.asarray(jo.found).tolist() == [expect] * len(frames)


def test_tilt_theta_of_a_turned_plate(scene):
    cam = scene.camera
    state = host.make_tracker(host.make_color_model(hsv_range=pc.red_range()))
    for deg in (-30.0, -15.0, 15.0, 30.0):
        f = tilted_frame(scene, math.radians(deg))
        state, o = host.track(state, f.bgr, f.depth, cam)
        jo = pc.detect_target(f.rgb, f.depth, pc.red_range(), cam)
        assert bool(o.found) and bool(jo.found)
        assert abs(math.degrees(o.theta) - deg) < 1.0
        assert abs(math.degrees(float(jo.theta)) - deg) < 1.0
        assert abs(float(o.d) - float(jo.d)) < 1e-4


def test_template_histogram_model(scene, moving_frames):
    """A hue-saturation histogram from a template crop tracks like the HSV range."""
    f0 = moving_frames[0]
    u0, v0 = (f0.corners.min(0) * 2).astype(int) - 6
    u1, v1 = (f0.corners.max(0) * 2).astype(int) + 6
    model = host.make_color_model(f0.bgr[v0:v1, u0:u1])
    outs, _ = run_host(moving_frames, scene.camera, model)
    e = np.array([np.linalg.norm(o.uv - f.uv) for o, f in zip(outs, moving_frames)])
    p = np.array([angle_err_deg(o.phi, f.phi) for o, f in zip(outs, moving_frames)])
    print(f"\ntemplate model: centre err mean {e.mean():.2f} max {e.max():.2f} px, "
          f"phi err mean {p.mean():.2f} max {p.max():.2f} deg")
    assert all(bool(o.found) for o in outs) and e.max() < 2.0 and p.max() < 10.0


def test_bad_frames_inside_the_loop(scene, moving_frames):
    """All-black colour, all-NaN depth: found False; NaN holes in the target: still found."""
    cam = scene.camera
    f = moving_frames[3]
    black = np.zeros_like(f.bgr)
    nan_depth = np.full_like(f.depth, np.nan)
    holes = f.depth.copy()
    holes[::2] = np.nan
    state = host.make_tracker(host.make_color_model(hsv_range=pc.red_range()))
    state, o1 = host.track(state, f.bgr, f.depth, cam)
    state, o2 = host.track(state, black, f.depth, cam)
    state, o3 = host.track(state, f.bgr, nan_depth, cam)
    state, o4 = host.track(state, f.bgr, holes, cam)
    assert bool(o1.found) and not bool(o2.found) and not bool(o3.found) and bool(o4.found)
    assert abs(float(o4.d) - f.z_target) < 0.004
    for bgr, depth, expect in ((black, f.depth, False), (f.bgr, nan_depth, False), (f.bgr, holes, True)):
        jo = pc.detect_target(np.ascontiguousarray(bgr[..., ::-1]), depth, pc.red_range(), cam)
        assert bool(jo.found) == expect
        assert all(np.all(np.isfinite(np.asarray(x))) for x in (jo.uv, jo.d, jo.wh, jo.phi, jo.theta))
