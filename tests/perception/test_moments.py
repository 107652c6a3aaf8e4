"""ariojax.perception.moments against cv2.moments, the NumPy reference and hand-derived values."""

from __future__ import annotations

import math

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ariojax.perception import moments as mo
from ariojax.reference import perception as ref


def rect_mask(shape, centre, size, angle_deg):
    """A filled rotated rectangle (OpenCV's angle convention), uint8 0 / 1."""
    m = np.zeros(shape, np.uint8)
    cv2.fillPoly(m, [np.round(cv2.boxPoints((centre, size, angle_deg))).astype(np.int32)], 1)
    return m


ellipse = jax.jit(lambda m: mo.ellipse_from_moments(*mo.mask_moments(m)))


def test_moments_and_ellipse_match_opencv_and_hand_values():
    mask = rect_mask((60, 80), (41.3, 28.6), (40, 14), 27.0)
    m = cv2.moments(mask, binaryImage=True)
    got = [float(x) for x in mo.mask_moments(jnp.asarray(mask > 0))]
    ref_m = [m[k] for k in ("m00", "m10", "m01", "mu20", "mu11", "mu02")]
    np.testing.assert_allclose(got, ref_m, rtol=2e-5)
    centre, wh, phi = ellipse(jnp.asarray(mask > 0))
    assert abs(math.degrees(float(phi)) - 27.0) < 1.5
    np.testing.assert_allclose(np.asarray(centre), [m["m10"] / m["m00"], m["m01"] / m["m00"]], rtol=1e-5)
    # widths from the central moments: sqrt(12 lambda) of the covariance, (along, across)
    lam = np.linalg.eigvalsh(np.array([[m["mu20"], m["mu11"]], [m["mu11"], m["mu02"]]]) / m["m00"])
    np.testing.assert_allclose(np.asarray(wh), np.sqrt(12 * lam[::-1]), rtol=1e-4)
    # an axis-aligned L x W pixel block: variance (L^2 - 1) / 12 -> wh = sqrt(L^2 - 1)
    block = np.zeros((30, 40), bool)
    block[5:11, 8:28] = True                            # 20 wide, 6 tall
    c, wh, phi = ellipse(jnp.asarray(block))
    np.testing.assert_allclose(np.asarray(wh), [math.sqrt(399), math.sqrt(35)], rtol=1e-5)
    np.testing.assert_allclose(np.asarray(c), [17.5, 7.5], rtol=1e-6)
    assert float(phi) == 0.0
    # the same block standing: phi = pi/2 (wrapped into (-pi/2, pi/2])
    _, _, phi_t = ellipse(jnp.asarray(block.T))
    assert abs(float(phi_t) - math.pi / 2) < 1e-6
    # empty mask: zeros, no NaN
    out = ellipse(jnp.zeros((5, 5), bool))
    assert all(np.all(np.asarray(x) == 0) for x in out)


@pytest.mark.parametrize("tilt_deg, phi_deg", [(0.0, 90.0), (15.0, -75.0), (-30.0, 60.0), (80.0, -10.0)])
def test_phi_is_the_major_axis_angle(tilt_deg, phi_deg):
    # an upright bar (8 x 36 px) turned by tilt_deg (OpenCV: clockwise on screen = right-handed about
    # the optical z); its long axis is at tilt + 90 degrees from u, wrapped to (-90, 90]
    _, wh, phi = ellipse(jnp.asarray(rect_mask((60, 80), (40, 30), (8, 36), tilt_deg), bool))
    assert float(phi) == pytest.approx(np.radians(phi_deg), abs=np.radians(3))
    assert 30 < float(wh[0]) < 40 and 6 < float(wh[1]) < 10      # (length along phi, width)


def test_isotropy_rule():
    """phi = 0 when lambda_max - lambda_min <= ISOTROPY (lambda_max + lambda_min): a disc, a square."""
    disc = np.zeros((60, 80), np.uint8)
    cv2.circle(disc, (40, 30), 10, 1, -1)
    square = rect_mask((60, 80), (40, 30), (20, 20), 30.0)
    for m in (disc, square):
        assert float(ellipse(jnp.asarray(m, bool))[2]) == 0.0
    # hand values at the threshold: a w x h pixel block has variances (w^2 - 1) / 12, (h^2 - 1) / 12
    for w, h, isotropic in ((21, 20, True), (21, 17, False)):
        lw, lh = (w * w - 1) / 12, (h * h - 1) / 12
        assert ((lw - lh) <= mo.ISOTROPY * (lw + lh)) == isotropic
        block = np.zeros((40, 40), bool)
        block[5:5 + h, 5:5 + w] = True
        phi = float(ellipse(jnp.asarray(block.T))[2])    # standing: the major axis along v
        assert phi == (0.0 if isotropic else pytest.approx(math.pi / 2))


def test_wrap_half_pi():
    a = jnp.array([0.0, math.pi / 2, -math.pi / 2, math.pi, 3.0, -3.0, 7.0])
    w = np.asarray(mo.wrap_half_pi(a))
    assert np.all((w > -math.pi / 2 - 1e-6) & (w <= math.pi / 2 + 1e-6))
    np.testing.assert_allclose(np.cos(2 * w), np.cos(2 * np.asarray(a)), atol=1e-5)
    np.testing.assert_allclose(w[:3], [0.0, math.pi / 2, math.pi / 2], atol=1e-6)


def test_random_blobs_match_the_reference():
    """Random rotated rectangles and ellipses: centre, wh and phi as the NumPy reference's eigenvectors."""
    rng = np.random.default_rng(7)
    assert ref.ISOTROPY == mo.ISOTROPY
    for k in range(40):
        m = np.zeros((48, 64), np.uint8)
        c = tuple(rng.uniform(15, 45, 2))
        size = tuple(rng.uniform(3, 30, 2))
        ang = float(rng.uniform(-180, 180))
        if k % 2:
            cv2.ellipse(m, (c, size, ang), 1, -1)
        else:
            m = rect_mask(m.shape, c, size, ang)
        area, centre_r, wh_r, phi_r = ref.blob(m)
        centre, wh, phi = ellipse(jnp.asarray(m, bool))
        np.testing.assert_allclose(np.asarray(centre), centre_r, atol=1e-4)
        np.testing.assert_allclose(np.asarray(wh), wh_r, atol=1e-3)
        d = (float(phi) - phi_r) % math.pi
        assert min(d, math.pi - d) < 1e-4 and -math.pi / 2 < float(phi) <= math.pi / 2 + 1e-6
