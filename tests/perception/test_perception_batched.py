"""Unit tests of ariojax.perception_jax against OpenCV, NumPy, MuJoCo and hand-derived values."""

from __future__ import annotations

import math

import cv2
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from ariojax import perception_jax as pj
from ariojax.params import camera_params, replace
from ariojax.robot import load_model, load_robot_params


@pytest.fixture(scope="module")
def cam():
    """Tiny camera: depth 40x30, colour 80x60 registered by scale 2, offset 0.5."""
    return camera_params(40, 30, color_scale=2.0, color_offset_u=0.5, color_offset_v=0.5)


def rect_image(shape, centre, size, angle_deg, color_bgr, bg=(90, 90, 90)):
    img = np.full(shape + (3,), bg, np.uint8)
    pts = cv2.boxPoints((centre, size, angle_deg))
    cv2.fillPoly(img, [np.round(pts).astype(np.int32)], color_bgr)
    return img


def test_rgb_to_hsv_matches_opencv():
    rng = np.random.default_rng(1)
    rgb = rng.integers(0, 256, (128, 128, 3), dtype=np.uint8)
    rgb[0, :8] = [[0, 0, 0], [255, 255, 255], [255, 0, 0], [0, 255, 0], [0, 0, 255], [7, 7, 7],
                  [255, 0, 1], [1, 0, 255]]
    ref = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV).astype(np.float32)
    got = np.asarray(jax.jit(pj.rgb_to_hsv)(rgb))
    assert np.array_equal(got, ref)                       # bit-exact on uint8
    # float input in [0, 1]: OpenCV's float conversion (H in degrees, S and V in [0, 1])
    rgbf = rgb.astype(np.float32) / 255.0
    reff = cv2.cvtColor(rgbf, cv2.COLOR_RGB2HSV)
    gotf = np.asarray(pj.rgb_to_hsv(rgbf))
    dh = np.abs(2.0 * gotf[..., 0] - reff[..., 0])
    assert np.minimum(dh, 360.0 - dh).max() < 1e-2
    np.testing.assert_allclose(gotf[..., 1:] / 255.0, reff[..., 1:], atol=1e-5)


@pytest.mark.parametrize("rng_hsv", [(170, 10, 100, 255, 50, 255), (35, 85, 60, 255, 40, 230)])
def test_in_color_range_matches_cv2_inrange(rng_hsv):
    rng = np.random.default_rng(2)
    hsv = np.stack([rng.integers(0, 180, (50, 50)), rng.integers(0, 256, (50, 50)),
                    rng.integers(0, 256, (50, 50))], -1).astype(np.uint8)
    h_lo, h_hi, s_lo, s_hi, v_lo, v_hi = rng_hsv
    color = pj.ColorRange(*map(float, rng_hsv))
    if h_lo <= h_hi:
        ref = cv2.inRange(hsv, (h_lo, s_lo, v_lo), (h_hi, s_hi, v_hi)) > 0
    else:
        ref = (cv2.inRange(hsv, (h_lo, s_lo, v_lo), (179, s_hi, v_hi)) |
               cv2.inRange(hsv, (0, s_lo, v_lo), (h_hi, s_hi, v_hi))) > 0
    assert np.array_equal(np.asarray(pj.in_color_range(hsv.astype(np.float32), color)), ref)
    assert 0 < ref.sum() < ref.size


def test_moments_and_ellipse_match_opencv_and_hand_values():
    mask = np.zeros((60, 80), np.uint8)
    cv2.fillPoly(mask, [np.round(cv2.boxPoints(((41.3, 28.6), (40, 14), 27.0))).astype(np.int32)], 1)
    m = cv2.moments(mask, binaryImage=True)
    got = [float(x) for x in pj.mask_moments(jnp.asarray(mask > 0))]
    ref = [m[k] for k in ("m00", "m10", "m01", "mu20", "mu11", "mu02")]
    np.testing.assert_allclose(got, ref, rtol=2e-5)
    centre, wh, phi = pj.ellipse_from_moments(*pj.mask_moments(jnp.asarray(mask > 0)))
    assert abs(math.degrees(float(phi)) - 27.0) < 1.5
    np.testing.assert_allclose(np.asarray(centre), [m["m10"] / m["m00"], m["m01"] / m["m00"]], rtol=1e-5)
    # an axis-aligned L x W pixel block: variance (L^2 - 1) / 12 -> wh = sqrt(L^2 - 1)
    block = np.zeros((30, 40), bool)
    block[5:11, 8:28] = True                            # 20 wide, 6 tall
    c, wh, phi = pj.ellipse_from_moments(*pj.mask_moments(jnp.asarray(block)))
    np.testing.assert_allclose(np.asarray(wh), [math.sqrt(399), math.sqrt(35)], rtol=1e-5)
    np.testing.assert_allclose(np.asarray(c), [17.5, 7.5], rtol=1e-6)
    assert float(phi) == 0.0
    # the same block standing: phi = pi/2 (wrapped into (-pi/2, pi/2])
    _, _, phi_t = pj.ellipse_from_moments(*pj.mask_moments(jnp.asarray(block.T)))
    assert abs(float(phi_t) - math.pi / 2) < 1e-6
    # empty mask: zeros, no NaN
    out = pj.ellipse_from_moments(*pj.mask_moments(jnp.zeros((5, 5), bool)))
    assert all(np.all(np.isfinite(np.asarray(x))) for x in out)


def test_wrap_half_pi():
    a = jnp.array([0.0, math.pi / 2, -math.pi / 2, math.pi, 3.0, -3.0, 7.0])
    w = np.asarray(pj.wrap_half_pi(a))
    assert np.all((w > -math.pi / 2 - 1e-6) & (w <= math.pi / 2 + 1e-6))
    np.testing.assert_allclose(np.cos(2 * w), np.cos(2 * np.asarray(a)), atol=1e-5)
    np.testing.assert_allclose(w[:3], [0.0, math.pi / 2, math.pi / 2], atol=1e-6)


@pytest.mark.parametrize("n", [0, 1, 2, 7, 40])
def test_masked_median_matches_numpy(n):
    rng = np.random.default_rng(n)
    depth = rng.uniform(0.2, 0.9, (12, 16)).astype(np.float32)
    mask = np.zeros(depth.shape, bool)
    mask.ravel()[rng.choice(depth.size, n, replace=False)] = True
    d, cnt = pj.masked_median(jnp.asarray(depth), jnp.asarray(mask))
    assert int(cnt) == n
    assert float(d) == pytest.approx(float(np.median(depth[mask])) if n else 0.0, abs=1e-6)


def test_masked_kth_exact_with_ties_and_negatives():
    rng = np.random.default_rng(5)
    x = np.round(rng.normal(0.0, 2.0, (20, 25)), 1).astype(np.float32)   # many ties, both signs
    x[0, :3] = [0.0, -0.0, 1e-38]
    mask = rng.random(x.shape) > 0.4
    srt = np.sort(x[mask])
    k = np.array([0, 1, 7, srt.size // 2, srt.size - 1], np.int32)
    got = np.asarray(jax.jit(pj.masked_kth)(jnp.asarray(x), jnp.asarray(mask), jnp.asarray(k)))
    np.testing.assert_array_equal(got, srt[k])


def test_erode_matches_opencv():
    rng = np.random.default_rng(3)
    mask = rng.random((30, 40)) > 0.3
    ref = cv2.erode(mask.astype(np.uint8), np.ones((3, 3), np.uint8), borderType=cv2.BORDER_CONSTANT,
                    borderValue=0) > 0
    assert np.array_equal(np.asarray(pj.erode_mask(jnp.asarray(mask))), ref)


def plane_depth(cam, theta, d0=0.5, b=0.0):
    """Depth of the plane through (0, 0, d0) turned by theta about the optical y axis (hand-derived).

    The plane's points satisfy n . p = n . p0 with n = (sin theta, 0, cos theta) (+ a tilt b about x).
    """
    n = np.array([math.sin(theta), b, math.cos(theta)])
    u, v = np.meshgrid(np.arange(cam.width), np.arange(cam.height))
    ray = np.stack([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, np.ones(u.shape)], -1)
    return (n[2] * d0 / (ray @ n)).astype(np.float32)


@pytest.mark.parametrize("deg", [-35.0, -10.0, 0.0, 20.0, 40.0])
def test_plane_tilt_hand_derived(cam, deg):
    depth = plane_depth(cam, math.radians(deg), b=0.2)
    mask = np.zeros(depth.shape, bool)
    mask[8:22, 10:30] = True
    theta = float(pj.plane_tilt(jnp.asarray(depth), jnp.asarray(mask), cam))
    assert math.degrees(theta) == pytest.approx(deg, abs=0.05)


def test_plane_tilt_ill_conditioned_is_zero(cam):
    depth = plane_depth(cam, math.radians(30.0))
    row = np.zeros(depth.shape, bool)
    row[15, 5:35] = True                                  # collinear points
    few = np.zeros(depth.shape, bool)
    few[10:12, 10:12] = True                              # 4 points < PLANE_MIN_PX
    for m in (row, few, np.zeros(depth.shape, bool)):
        assert float(pj.plane_tilt(jnp.asarray(depth), jnp.asarray(m), cam)) == 0.0


def test_color_mask_to_depth_registration(cam):
    """Depth pixel (u, v) samples colour pixel floor(2u + 0.5 + 0.5) = (2u + 1, 2v + 1)."""
    mask_c = np.zeros((60, 80), bool)
    mask_c[2 * 7 + 1, 2 * 11 + 1] = True
    mask_c[2 * 3, 2 * 5] = True                          # not a sampled colour pixel
    got = np.asarray(pj.color_mask_to_depth(jnp.asarray(mask_c), cam))
    assert got.shape == (30, 40) and got.sum() == 1 and got[7, 11]
    # a shifted registration: offset -0.5 samples (2u, 2v); pixels mapped outside are False
    cam2 = replace(cam, color_offset_u=-0.5, color_offset_v=-0.5)
    got2 = np.asarray(pj.color_mask_to_depth(jnp.asarray(mask_c), cam2))
    assert got2.sum() == 1 and got2[3, 5]
    cam3 = replace(cam, color_offset_u=70.0)
    assert not np.asarray(pj.color_mask_to_depth(jnp.ones((60, 80), bool), cam3))[:, 5:].any()


def test_detect_target_synthetic_hand_values(cam):
    """A red 36x16 colour-px rectangle at 30 deg on grey, a green one beside it, a tilted plane."""
    bgr = rect_image((60, 80), (40.5, 30.5), (36, 16), 30.0, (20, 20, 220))
    cv2.fillPoly(bgr, [np.array([[2, 2], [14, 2], [14, 12], [2, 12]], np.int32)], (30, 200, 30))
    depth = plane_depth(cam, math.radians(15.0))
    out = pj.detect_target(bgr[..., ::-1].copy(), depth, pj.red_range(), cam)
    assert bool(out.found)
    np.testing.assert_allclose(np.asarray(out.uv), [(40.5 - 0.5) / 2, (30.5 - 0.5) / 2], atol=0.15)
    assert abs(math.degrees(float(out.phi)) - 30.0) < 2.0
    np.testing.assert_allclose(np.asarray(out.wh), [18.0, 8.0], atol=0.6)
    assert abs(math.degrees(float(out.theta)) - 15.0) < 0.5
    m = np.asarray(out.mask)
    assert float(out.d) == pytest.approx(float(np.median(depth[m])), abs=1e-6)
    assert not m[:7, :8].any()                            # the green rectangle is not the target
    # d_max cuts the depth: no valid target depth -> not found
    far = pj.detect_target(bgr[..., ::-1].copy(), depth, pj.red_range(), replace(cam, d_max=0.3))
    assert not bool(far.found)


def test_detect_target_bad_frames_no_nan_and_shape_errors(cam):
    rgb = rect_image((60, 80), (40.5, 30.5), (36, 16), 30.0, (220, 20, 20))  # RGB red
    depth = np.full((30, 40), 0.5, np.float32)
    f = jax.jit(lambda r, d: pj.detect_target(r, d, pj.red_range(), cam))
    for r, d in ((np.zeros_like(rgb), depth), (rgb, np.full_like(depth, np.nan)),
                 (rgb, np.full_like(depth, np.inf)), (rgb, np.zeros_like(depth))):
        out = f(r, d)
        assert not bool(out.found)
        assert all(np.all(np.isfinite(np.asarray(x))) for x in (out.uv, out.d, out.wh, out.phi, out.theta))
    assert bool(f(rgb, depth).found)
    with pytest.raises(ValueError, match="depth"):
        pj.detect_target(rgb, depth[:, :20], pj.red_range(), cam)
    with pytest.raises(ValueError, match="depth"):
        pj.detect_target(rgb, depth.astype(np.int32), pj.red_range(), cam)
    with pytest.raises(ValueError, match="rgb"):
        pj.detect_target(rgb[..., :2], depth, pj.red_range(), cam)
    with pytest.raises(ValueError, match="rgb"):
        pj.detect_target(rgb.astype(np.int16), depth, pj.red_range(), cam)


def test_detect_target_vmaps_over_frames_colors_and_cameras(cam):
    rgb = np.stack([rect_image((60, 80), (30.5 + 8 * i, 30.5), (30, 12), 10.0 * i, (220, 20, 20))
                    for i in range(3)])
    depth = np.full((3, 30, 40), 0.5, np.float32)
    colors = pj.ColorRange(h_lo=jnp.array([170.0, 35.0, 170.0]), h_hi=jnp.array([10.0, 85.0, 10.0]),
                           s_lo=jnp.full(3, 100.0), s_hi=jnp.full(3, 255.0), v_lo=jnp.full(3, 50.0),
                           v_hi=jnp.full(3, 255.0))
    cams = replace(jax.tree_util.tree_map(lambda x: jnp.full(3, x, jnp.float32), cam),
                   d_max=jnp.array([1.0, 1.0, 0.4]))
    out = jax.jit(jax.vmap(pj.detect_target))(rgb, depth, colors, cams)
    assert np.asarray(out.found).tolist() == [True, False, False]  # green range; depth beyond d_max
    single = pj.detect_target(rgb[0], depth[0], pj.red_range(), cam)
    np.testing.assert_allclose(np.asarray(out.uv[0]), np.asarray(single.uv), atol=1e-5)


def test_arm_reach_and_shoulder_against_mujoco():
    robot = load_robot_params()
    reach = float(pj.arm_reach(robot))
    assert reach == pytest.approx(0.30 + 0.25 + 0.02 + 0.10, abs=1e-6)   # ario.xml's link lengths
    model = load_model()
    data = mujoco.MjData(model)
    names = ("base_yaw", "shoulder_yaw", "shoulder_pitch", "elbow_pitch", "wrist_pitch", "wrist_roll")
    adr = [model.jnt_qposadr[model.joint(n).id] for n in names]
    site = model.site("grip_center").id
    shoulder_body = model.body("upper_arm").id
    rng = np.random.default_rng(4)
    lo, hi = np.asarray(robot.q_min), np.asarray(robot.q_max)
    dists = []
    for k in range(200):
        q = rng.uniform(np.maximum(lo, -3.0), np.minimum(hi, 3.0)) if k else np.zeros(6)
        data.qpos[:] = 0
        data.qpos[adr] = q
        mujoco.mj_kinematics(model, data)
        sh = data.xpos[shoulder_body]
        np.testing.assert_allclose(np.asarray(pj.shoulder_position(q[0], robot)), sh, atol=1e-5)
        dists.append(np.linalg.norm(data.site_xpos[site] - sh))
    assert max(dists) <= reach + 1e-6
    assert dists[0] == pytest.approx(reach, abs=1e-5)   # straight arm at q = 0
    # vmappable over a batch of robots
    batch = jax.tree_util.tree_map(lambda x: jnp.stack([jnp.asarray(x)] * 2), robot)
    assert np.allclose(np.asarray(jax.vmap(pj.arm_reach)(batch)), reach)


def test_reach_check_at_uses_the_camera_pose_mujoco_reports():
    robot = load_robot_params()
    model = load_model()
    data = mujoco.MjData(model)
    names = ("base_yaw", "shoulder_yaw", "shoulder_pitch", "elbow_pitch", "wrist_pitch", "wrist_roll")
    q = np.array([0.4, -0.3, 0.5, 0.6, 0.2, 0.3])
    for n, x in zip(names, q):
        data.qpos[model.jnt_qposadr[model.joint(n).id]] = x
    mujoco.mj_forward(model, data)
    cam_id = model.camera("wrist_cam").id
    r_opt = data.cam_xmat[cam_id].reshape(3, 3) @ np.diag([1.0, -1.0, -1.0])
    check = jax.jit(pj.reach_check_at)(q, robot)
    np.testing.assert_allclose(np.asarray(check.p_cam), data.cam_xpos[cam_id], atol=1e-5)
    np.testing.assert_allclose(np.asarray(check.r_cam), r_opt, atol=1e-5)
    # target points straight ahead of the camera: in reach iff |p - shoulder| <= 0.67 (hand geometry)
    cam = camera_params(40, 30)
    sh = data.xpos[model.body("upper_arm").id]
    for d in (0.15, 0.3, 0.5, 0.9):
        p = data.cam_xpos[cam_id] + d * r_opt[:, 2]
        expect = np.linalg.norm(p - sh) <= 0.67
        got = pj.in_reach(jnp.array([cam.cx, cam.cy]), d, cam, check)
        assert bool(got) == bool(expect)


def test_noisy_target_statistics():
    cam = camera_params(40, 30)
    base = jax.jit(pj.detect_target)(rect_image((60, 80), (40.5, 30.5), (30, 12), 0.0, (220, 20, 20)),
                            np.full((30, 40), 0.5, np.float32), pj.red_range(),
                            replace(cam, color_offset_u=0.5, color_offset_v=0.5))
    assert bool(base.found)
    keys = jax.random.split(jax.random.PRNGKey(0), 4000)
    f = jax.jit(jax.vmap(pj.noisy_target, in_axes=(None, 0, None, None, None)))
    out = f(base, keys, 1.5, 0.2, 0.05)
    kept = np.asarray(out.found)
    assert abs(kept.mean() - 0.8) < 4 * math.sqrt(0.8 * 0.2 / 4000)
    du = np.asarray(out.uv)[kept] - np.asarray(base.uv)
    assert np.abs(du.mean(0)).max() < 0.1 and np.all(np.abs(du.std(0) - 1.5) < 0.08)
    dphi = np.asarray(out.phi)[kept] - float(base.phi)
    assert abs(dphi.std() - 0.05) < 0.005
    assert not np.asarray(out.mask)[~kept].any() and np.array_equal(np.asarray(out.mask)[kept][0], base.mask)
    # no noise, no dropout: unchanged; vmap over (sigma, p_drop) as a sweep does
    same = jax.jit(pj.noisy_target)(base, keys[0], 0.0, 0.0)
    assert bool(same.found) and np.allclose(np.asarray(same.uv), np.asarray(base.uv))
    g = jax.jit(jax.vmap(pj.noisy_target, in_axes=(None, 0, 0, 0)))
    sweep = g(base, keys[:3], jnp.array([0.0, 1.0, 2.0]), jnp.array([0.0, 0.0, 1.0]))
    assert np.asarray(sweep.found).tolist() == [True, True, False]
    # a lost target stays lost
    lost = replace(base, found=jnp.asarray(False))
    assert not bool(pj.noisy_target(lost, keys[1], 1.0, 0.0).found)
