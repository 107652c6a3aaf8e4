"""ariojax.perception.depth against NumPy, OpenCV and hand-derived planes."""

from __future__ import annotations

import math

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ariojax.params import camera_params
from ariojax.perception import depth as dp
from ariojax.reference import perception as ref


@pytest.fixture(scope="module")
def cam():
    return camera_params(40, 30)


@pytest.mark.parametrize("n", [0, 1, 2, 7, 40])
def test_masked_median_matches_numpy(n):
    rng = np.random.default_rng(n)
    depth = rng.uniform(0.2, 0.9, (12, 16)).astype(np.float32)
    mask = np.zeros(depth.shape, bool)
    mask.ravel()[rng.choice(depth.size, n, replace=False)] = True
    d, cnt = dp.masked_median(jnp.asarray(depth), jnp.asarray(mask))
    assert int(cnt) == n
    assert float(d) == pytest.approx(float(np.median(depth[mask])) if n else 0.0, abs=1e-6)


def test_masked_median_hand_values():
    """Even count: the mean of the two middle values; empty: 0."""
    assert float(dp.masked_median(jnp.arange(6.0), jnp.array([1, 1, 1, 1, 0, 0], bool))[0]) == 1.5
    assert float(dp.masked_median(jnp.arange(6.0), jnp.array([1, 1, 1, 0, 0, 0], bool))[0]) == 1.0
    assert float(dp.masked_median(jnp.arange(6.0), jnp.zeros(6, bool))[0]) == 0.0


def test_masked_kth_exact_with_ties_and_negatives():
    rng = np.random.default_rng(5)
    x = np.round(rng.normal(0.0, 2.0, (20, 25)), 1).astype(np.float32)   # many ties, both signs
    x[0, :3] = [0.0, -0.0, 1e-38]
    mask = rng.random(x.shape) > 0.4
    srt = np.sort(x[mask])
    k = np.array([0, 1, 7, srt.size // 2, srt.size - 1], np.int32)
    got = np.asarray(jax.jit(dp.masked_kth)(jnp.asarray(x), jnp.asarray(mask), jnp.asarray(k)))
    np.testing.assert_array_equal(got, srt[k])


def test_erode_matches_opencv():
    rng = np.random.default_rng(3)
    mask = rng.random((30, 40)) > 0.3
    ref_e = cv2.erode(mask.astype(np.uint8), np.ones((3, 3), np.uint8), borderType=cv2.BORDER_CONSTANT,
                      borderValue=0) > 0
    assert np.array_equal(np.asarray(dp.erode_mask(jnp.asarray(mask))), ref_e)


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
    theta = float(dp.plane_tilt(jnp.asarray(depth), jnp.asarray(mask), cam))
    assert math.degrees(theta) == pytest.approx(deg, abs=0.05)
    assert theta == pytest.approx(ref.plane_theta(depth, mask, cam), abs=1e-4)


def test_plane_tilt_of_z_linear_in_x():
    """z = 0.6 - tan(theta) x in the camera frame -> theta (a surface turned by theta about y)."""
    cam = camera_params(80, 60)
    theta = 0.3
    u, v = np.meshgrid(np.arange(80.0), np.arange(60.0))
    depth = (0.6 / (1.0 + np.tan(theta) * (u - cam.cx) / cam.fx)).astype(np.float32)
    m = np.zeros((60, 80), bool)
    m[20:40, 30:50] = True
    assert float(dp.plane_tilt(jnp.asarray(depth), jnp.asarray(m), cam)) == pytest.approx(theta, abs=1e-3)


def test_plane_tilt_is_clipped(cam):
    """A plane turned by 75 degrees reads THETA_MAX (about 60 degrees), with either sign."""
    mask = np.zeros((30, 40), bool)
    mask[10:20, 17:23] = True
    for sign in (1.0, -1.0):
        depth = plane_depth(cam, sign * math.radians(75.0), d0=0.5)
        assert float(dp.plane_tilt(jnp.asarray(depth), jnp.asarray(mask), cam)) == pytest.approx(
            sign * dp.THETA_MAX, abs=1e-6)
        assert ref.plane_theta(depth, mask, cam) == pytest.approx(sign * ref.THETA_MAX)
    assert (ref.THETA_MAX, ref.PLANE_MIN_PX, ref.PLANE_COND_EPS) == (dp.THETA_MAX, dp.PLANE_MIN_PX,
                                                                      dp.PLANE_COND_EPS)


def test_plane_tilt_ill_conditioned_is_zero(cam):
    depth = plane_depth(cam, math.radians(30.0))
    row = np.zeros(depth.shape, bool)
    row[15, 5:35] = True                                  # collinear points
    few = np.zeros(depth.shape, bool)
    few[10:12, 10:12] = True                              # 4 points < PLANE_MIN_PX
    for m in (row, few, np.zeros(depth.shape, bool)):
        assert float(dp.plane_tilt(jnp.asarray(depth), jnp.asarray(m), cam)) == 0.0
        assert ref.plane_theta(depth, m, cam) == 0.0
