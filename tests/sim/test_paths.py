"""Scripted mocap paths against hand-derived positions (ariojax/sim/paths.py)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ariojax.sim.paths import PathKind, make_path, path_position, path_quat

pos = jax.jit(path_position)
quat = jax.jit(path_quat)


def test_static_and_start_delay():
    p = make_path(PathKind.LINE, (1.0, 2.0, 3.0), p1=(2.0, 2.0, 3.0), speed=0.5, t0=1.0)
    np.testing.assert_allclose(pos(p, 0.0), [1, 2, 3], atol=1e-6)
    np.testing.assert_allclose(pos(p, 1.0), [1, 2, 3], atol=1e-6)
    s = make_path(PathKind.STATIC, (0.3, -0.1, 0.7))
    np.testing.assert_allclose(pos(s, 5.0), [0.3, -0.1, 0.7], atol=1e-6)


def test_line_moves_at_speed_then_holds():
    p = make_path(PathKind.LINE, (0.0, 0.0, 0.0), p1=(3.0, 4.0, 0.0), speed=1.0, t0=0.5)
    np.testing.assert_allclose(pos(p, 0.5 + 2.5), [1.5, 2.0, 0.0], atol=1e-5)   # 2.5 m along (0.6, 0.8)
    np.testing.assert_allclose(pos(p, 10.0), [3.0, 4.0, 0.0], atol=1e-5)


def test_arc_keeps_radius_and_turns_right_handed():
    p = make_path(PathKind.ARC, (1.0, 0.0, 0.5), centre=(0.0, 0.0, 0.5), axis=(0, 0, 1), speed=np.pi / 2,
                  arc_angle=np.pi)
    # omega = speed / radius = pi/2 rad/s: a quarter turn per second, counter-clockwise about +z
    np.testing.assert_allclose(pos(p, 1.0), [0.0, 1.0, 0.5], atol=1e-5)
    np.testing.assert_allclose(pos(p, 2.0), [-1.0, 0.0, 0.5], atol=1e-5)
    np.testing.assert_allclose(pos(p, 7.0), [-1.0, 0.0, 0.5], atol=1e-5)   # holds after arc_angle
    for t in np.linspace(0, 2, 9):
        assert abs(np.linalg.norm(np.asarray(pos(p, t))[:2]) - 1.0) < 1e-5


def test_sinusoid():
    p = make_path(PathKind.SINUSOID, (0.5, 0.0, 0.8), amp=(0.0, 0.2, 0.0), freq=0.25, phase=0.0)
    np.testing.assert_allclose(pos(p, 1.0), [0.5, 0.2, 0.8], atol=1e-6)    # quarter period
    np.testing.assert_allclose(pos(p, 3.0), [0.5, -0.2, 0.8], atol=1e-6)


def test_waypoints_pass_through_points_at_chord_times():
    wp = [(1.0, 0.0, 0.0), (1.0, 2.0, 0.0)]
    p = make_path(PathKind.WAYPOINTS, (0.0, 0.0, 0.0), waypoints=wp, speed=0.5, n_max_waypoints=4)
    # segment 1 lasts 1/0.5 = 2 s, segment 2 lasts 2/0.5 = 4 s
    np.testing.assert_allclose(pos(p, 0.0), [0, 0, 0], atol=1e-6)
    np.testing.assert_allclose(pos(p, 2.0), [1, 0, 0], atol=1e-5)
    np.testing.assert_allclose(pos(p, 6.0), [1, 2, 0], atol=1e-5)
    np.testing.assert_allclose(pos(p, 60.0), [1, 2, 0], atol=1e-5)
    # the curve is continuous across the knot and smooth (Catmull-Rom is C1)
    a, b = np.asarray(pos(p, 2.0 - 1e-3)), np.asarray(pos(p, 2.0 + 1e-3))
    assert np.linalg.norm(a - b) < 2e-3


def test_single_segment_spline_is_the_straight_line():
    p = make_path(PathKind.WAYPOINTS, (0.0, 0.0, 0.0), waypoints=[(2.0, 0.0, 0.0)], speed=1.0)
    for t in (0.25, 1.0, 1.5):
        np.testing.assert_allclose(pos(p, t), [t, 0, 0], atol=1e-5)


def test_degenerate_inputs_are_finite():
    p = make_path(PathKind.ARC, (0.0, 0.0, 0.0), centre=(0.0, 0.0, 0.0), speed=1.0)   # radius 0
    q = make_path(PathKind.WAYPOINTS, (0.0, 0.0, 0.0), waypoints=[(0.0, 0.0, 0.0)] * 3, speed=0.0)
    for path in (p, q):
        assert np.all(np.isfinite(np.asarray(pos(path, 3.0))))


def test_yaw_rate_turns_about_world_z():
    p = make_path(PathKind.STATIC, (0, 0, 0), yaw_rate=np.pi / 2)
    w, x, y, z = np.asarray(quat(p, 1.0))
    np.testing.assert_allclose([w, x, y, z], [np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)], atol=1e-6)


def test_paths_batch_under_vmap():
    paths = jax.tree.map(lambda *x: jnp.stack(x), make_path(PathKind.STATIC, (1, 0, 0)),
                         make_path(PathKind.LINE, (0, 0, 0), p1=(0, 1, 0), speed=1.0))
    out = jax.vmap(path_position, in_axes=(0, None))(paths, 0.5)
    np.testing.assert_allclose(out, [[1, 0, 0], [0, 0.5, 0]], atol=1e-6)


def test_too_many_waypoints_is_an_error():
    with pytest.raises(ValueError, match="waypoints"):
        make_path(PathKind.WAYPOINTS, (0, 0, 0), waypoints=[(0, 0, 0)] * 5, n_max_waypoints=4)
