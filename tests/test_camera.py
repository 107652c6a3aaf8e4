"""ariojax.camera: pinhole model both ways, the valid-depth mask, E in depth space (hand values)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ariojax import camera as cam_mod
from ariojax.params import camera_params, replace

CAM = camera_params(320, 240)


def test_backproject_by_hand():
    p = np.asarray(cam_mod.backproject(CAM.cx + 30.0, CAM.cy - 12.0, 0.8, CAM))
    np.testing.assert_allclose(p, [30.0 * 0.8 / CAM.fx, -12.0 * 0.8 / CAM.fy, 0.8], rtol=1e-6)


def test_project_backproject_round_trip():
    rng = np.random.default_rng(0)
    u = rng.uniform(0, CAM.width, 100)
    v = rng.uniform(0, CAM.height, 100)
    d = rng.uniform(0.15, 1.0, 100)
    p = cam_mod.backproject(jnp.asarray(u), jnp.asarray(v), jnp.asarray(d), CAM)
    assert p.shape == (100, 3)
    u2, v2, d2 = cam_mod.project(p, CAM)
    np.testing.assert_allclose(np.asarray(u2), u, atol=2e-4)
    np.testing.assert_allclose(np.asarray(v2), v, atol=2e-4)
    np.testing.assert_allclose(np.asarray(d2), d, rtol=1e-6)
    pts = rng.uniform([-0.3, -0.3, 0.2], [0.3, 0.3, 1.0], (50, 3))
    back = cam_mod.backproject(*cam_mod.project(jnp.asarray(pts), CAM), CAM)
    np.testing.assert_allclose(np.asarray(back), pts, rtol=1e-5, atol=1e-6)


def test_project_behind_the_camera_maps_to_the_centre():
    u, v, z = cam_mod.project(jnp.array([[0.3, -0.2, 0.0], [0.1, 0.1, -1.0]]), CAM)
    np.testing.assert_allclose(np.asarray(u), [CAM.cx, CAM.cx])
    np.testing.assert_allclose(np.asarray(v), [CAM.cy, CAM.cy])
    assert np.all(np.isfinite(np.asarray(u)))


def test_valid_depth_mask():
    values = np.array([0.0, np.nan, np.inf, -np.inf, -0.5, 0.1, 0.15, 0.5, 1.0, 1.01, 7.0], np.float32)
    expected = np.array([False, False, False, False, False, False, True, True, True, False, False])
    got = np.asarray(cam_mod.valid_depth_mask(jnp.asarray(values), CAM))
    np.testing.assert_array_equal(got, expected)
    wide = replace(CAM, d_min=0.0, d_max=10.0)        # 0 stays invalid even with d_min = 0
    np.testing.assert_array_equal(np.asarray(cam_mod.valid_depth_mask(jnp.asarray(values), wide)),
                                  [False, False, False, False, False, True, True, True, True, True, True])
    clean, valid = cam_mod.sanitize_depth(jnp.asarray(values), CAM)
    np.testing.assert_array_equal(np.asarray(valid), expected)
    np.testing.assert_array_equal(np.asarray(clean), np.where(expected, values, 0.0))
    # the comparison-only test agrees with it on these (NaN and +-inf fail a comparison with a finite d_max)
    np.testing.assert_array_equal(np.asarray(cam_mod.in_depth_range(jnp.asarray(values), CAM)), expected)


def test_e_depth_space_of_the_optical_axis_is_the_principal_point():
    e_d = np.asarray(cam_mod.e_depth_space(jnp.array([0.0, 0.0, 0.12]), CAM))
    np.testing.assert_allclose(e_d, [CAM.cx, CAM.cy, 0.12], rtol=1e-6)
    e_d = np.asarray(cam_mod.e_depth_space(jnp.array([0.02, -0.01, 0.2]), CAM))
    np.testing.assert_allclose(e_d, [CAM.cx + 0.1 * CAM.fx, CAM.cy - 0.05 * CAM.fy, 0.2], rtol=1e-6)


def test_pixel_grid_and_point_cloud():
    small = camera_params(8, 6)
    u, v = cam_mod.pixel_grid(small)
    assert u.shape == (6, 8) and v.shape == (6, 8)
    assert float(u[2, 5]) == 5.0 and float(v[2, 5]) == 2.0
    depth = jnp.full((6, 8), 0.5)
    pc = np.asarray(cam_mod.point_cloud(depth, small))
    np.testing.assert_allclose(pc[2, 5], [(5 - small.cx) * 0.5 / small.fx, (2 - small.cy) * 0.5 / small.fy, 0.5],
                               rtol=1e-6)


def test_field_of_view_of_the_default_camera():
    # the image edge (pixel boundary at u = -0.5) is at half the horizontal field of view
    assert math.degrees(2 * math.atan((CAM.width / 2) / CAM.fx)) == pytest.approx(74.0, abs=1e-6)
    assert math.degrees(2 * math.atan((CAM.height / 2) / CAM.fy)) == pytest.approx(58.0, abs=1e-6)


def test_colour_depth_registration_round_trip():
    c = replace(CAM, color_scale=2.0, color_offset_u=4.0, color_offset_v=-3.0)
    u, v = cam_mod.depth_to_color_uv(10.0, 20.0, c)
    assert (u, v) == (24.0, 37.0)
    assert cam_mod.color_to_depth_uv(u, v, c) == (10.0, 20.0)


def test_camera_functions_jit_and_vmap_over_camera_params():
    fxs = jnp.array([200.0, 250.0])
    cams = replace(CAM, fx=fxs)
    axes = replace(jax.tree.map(lambda _: None, CAM), fx=0)
    p = jax.jit(jax.vmap(cam_mod.backproject, in_axes=(None, None, None, axes)))(CAM.cx + 10.0, CAM.cy, 1.0, cams)
    np.testing.assert_allclose(np.asarray(p)[:, 0], [10.0 / 200.0, 10.0 / 250.0], rtol=1e-6)


def test_strided_camera_sees_every_stride_th_pixel():
    """camera.strided(cam, s) is the camera of depth[::s, ::s]: a point projects to pixel u / s (hand-derived:
    u' = (fx / s) x / z + cx / s), and the image sizes round up (321 px every 2nd: 161)."""
    cam = camera_params(320, 240)
    p = jnp.array([0.05, -0.03, 0.4], jnp.float32)
    u, v, _ = cam_mod.project(p, cam)
    for s in (1, 2, 3):
        c = cam_mod.strided(cam, s)
        us, vs, _ = cam_mod.project(p, c)
        assert float(us) == pytest.approx(float(u) / s, rel=1e-6) and float(vs) == pytest.approx(float(v) / s, rel=1e-6)
        assert (c.width, c.height) == (len(range(0, 320, s)), len(range(0, 240, s)))
    assert cam_mod.strided(cam, 1) is cam
    assert cam_mod.strided(camera_params(321, 241), 2).width == 161
