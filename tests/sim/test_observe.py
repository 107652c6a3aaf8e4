"""The segmentation target detector (ariojax/sim/observe.py) against OpenCV and NumPy oracles."""

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ariojax.params import camera_params
from ariojax.sim.observe import detection_noise, masked_median, target_from_mask, target_from_segmentation
from ariojax.sim.scene import make_sensor

CAM = camera_params(80, 60)
detect = jax.jit(lambda m, d: target_from_mask(m, d, CAM))


def _rect_mask(cx, cy, w, h, angle_deg):
    """A filled rotated rectangle (OpenCV's convention for the angle), uint8 mask."""
    pts = cv2.boxPoints(((cx, cy), (w, h), angle_deg))
    m = np.zeros((60, 80), np.uint8)
    cv2.fillPoly(m, [np.round(pts).astype(np.int32)], 1)
    return m


def test_centre_and_moments_match_cv2_moments():
    m = _rect_mask(40.3, 25.7, 9, 24, 20.0)
    mo = cv2.moments(m, binaryImage=True)
    t = detect(jnp.asarray(m, bool), jnp.full((60, 80), 0.5, jnp.float32))
    assert bool(t.found)
    np.testing.assert_allclose(t.uv, [mo["m10"] / mo["m00"], mo["m01"] / mo["m00"]], atol=1e-3)
    # widths from the central moments: sqrt(12 lambda) of the covariance
    cov = np.array([[mo["mu20"], mo["mu11"]], [mo["mu11"], mo["mu02"]]]) / mo["m00"]
    lam = np.linalg.eigvalsh(cov)
    np.testing.assert_allclose(t.wh, np.sqrt(12 * lam[::-1]), rtol=1e-4)   # (along, across)


@pytest.mark.parametrize("tilt_deg, phi_deg", [(0.0, 90.0), (15.0, -75.0), (-30.0, 60.0), (80.0, -10.0)])
def test_phi_is_the_major_axis_angle(tilt_deg, phi_deg):
    # an upright bar (8 x 36 px) turned by tilt_deg (OpenCV: clockwise on screen = right-handed about
    # the optical z); its long axis is at tilt + 90 degrees from u, wrapped to (-90, 90]
    m = _rect_mask(40, 30, 8, 36, tilt_deg)
    t = detect(jnp.asarray(m, bool), jnp.full((60, 80), 0.5, jnp.float32))
    assert float(t.phi) == pytest.approx(np.radians(phi_deg), abs=np.radians(3))
    assert 30 < float(t.wh[0]) < 40 and 6 < float(t.wh[1]) < 10      # (length along phi, width)


def test_isotropic_blob_gives_phi_zero():
    m = np.zeros((60, 80), np.uint8)
    cv2.circle(m, (40, 30), 10, 1, -1)
    assert float(detect(jnp.asarray(m, bool), jnp.full((60, 80), 0.5, jnp.float32)).phi) == 0.0


def test_depth_is_the_median_of_valid_mask_pixels():
    rng = np.random.default_rng(0)
    m = _rect_mask(40, 30, 10, 20, 0.0).astype(bool)
    depth = rng.uniform(0.3, 0.9, (60, 80)).astype(np.float32)
    depth[rng.random((60, 80)) < 0.2] = 0.0        # dropped pixels do not count
    t = detect(jnp.asarray(m), jnp.asarray(depth))
    assert float(t.d) == pytest.approx(np.median(depth[m & (depth > 0)]), abs=1e-6)
    assert float(masked_median(jnp.arange(6.0), jnp.array([1, 1, 1, 1, 0, 0], bool))) == 1.5
    assert float(masked_median(jnp.arange(6.0), jnp.zeros(6, bool))) == 0.0


def test_plane_fit_tilt():
    # a plane z = 0.6 - tan(theta) x in the camera frame -> theta
    theta = 0.3
    u, v = np.meshgrid(np.arange(80.0), np.arange(60.0))
    xn = (u - CAM.cx) / CAM.fx
    depth = (0.6 / (1.0 + np.tan(theta) * xn)).astype(np.float32)   # z = 0.6 - tan(theta) x, x = xn z
    m = np.zeros((60, 80), bool)
    m[20:40, 30:50] = True
    t = detect(jnp.asarray(m), jnp.asarray(depth))
    assert float(t.theta) == pytest.approx(theta, abs=1e-3)


def test_not_found_cases():
    empty = detect(jnp.zeros((60, 80), bool), jnp.full((60, 80), 0.5, jnp.float32))
    assert not bool(empty.found) and float(empty.d) == 0.0
    m = _rect_mask(40, 30, 10, 20, 0.0).astype(bool)
    no_depth = detect(jnp.asarray(m), jnp.zeros((60, 80), jnp.float32))      # visible but out of range
    assert not bool(no_depth.found)
    for x in (no_depth.uv, no_depth.wh, no_depth.phi, no_depth.theta, no_depth.d):
        assert np.all(np.isfinite(np.asarray(x)))


def test_segmentation_seam_and_detection_noise():
    seg = np.full((60, 80), 3, np.int32)
    seg[10:20, 10:20] = 7
    t = target_from_segmentation(None, jnp.full((60, 80), 0.5, jnp.float32), jnp.asarray(seg), 7, CAM)
    np.testing.assert_allclose(t.uv, [14.5, 14.5])
    s = make_sensor(uv_noise_px=2.0, miss_p=0.25)
    keys = jax.random.split(jax.random.PRNGKey(0), 4000)
    noisy = jax.jit(jax.vmap(detection_noise, in_axes=(None, 0, None)))(t, keys, s)
    assert abs(np.mean(np.asarray(noisy.found)) - 0.75) < 0.03
    assert np.std(np.asarray(noisy.uv)[:, 0]) == pytest.approx(2.0, rel=0.05)
