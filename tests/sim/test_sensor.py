"""The sensor model (ariojax/sim/sensor.py): depth noise sigma = k d^2, dropped pixels, range; detection noise."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ariojax.params import camera_params
from ariojax.perception.segmentation import target_from_segmentation
from ariojax.sim.scene import make_sensor
from ariojax.sim.sensor import detection_noise, sense_depth

sense = jax.jit(sense_depth)


def test_noise_std_grows_with_the_square_of_the_distance():
    s = make_sensor(noise_k=0.02, d_min=0.0, d_max=100.0)
    for d in (0.3, 0.6, 0.9):
        depth = jnp.full((200, 200), d, jnp.float32)
        meas = np.asarray(sense(depth, jax.random.PRNGKey(1), s))
        assert abs(meas.mean() - d) < 4 * 0.02 * d * d / 200 + 1e-6
        assert abs(meas.std() / (0.02 * d * d) - 1.0) < 0.03


def test_dropped_pixels_read_zero_with_probability_p():
    s = make_sensor(drop_p=0.3)
    depth = jnp.full((200, 200), 0.5, jnp.float32)
    meas = np.asarray(sense(depth, jax.random.PRNGKey(2), s))
    frac = np.mean(meas == 0)
    assert abs(frac - 0.3) < 0.01
    np.testing.assert_array_equal(meas[meas > 0], 0.5)   # no noise configured


def test_range_and_no_hit():
    s = make_sensor(d_min=0.15, d_max=1.0)
    depth = jnp.array([[0.0, 0.1, 0.15, 0.5, 1.0, 1.2, 30.0]], jnp.float32)
    np.testing.assert_allclose(sense(depth, jax.random.PRNGKey(0), s), [[0, 0, 0.15, 0.5, 1.0, 0, 0]])


def test_noise_is_deterministic_per_key_and_differs_between_keys():
    s = make_sensor(noise_k=0.05)
    depth = jnp.full((10, 10), 0.5, jnp.float32)
    a, b, c = (np.asarray(sense(depth, jax.random.PRNGKey(k), s)) for k in (3, 3, 4))
    np.testing.assert_array_equal(a, b)
    assert np.any(a != c)


def test_detection_noise_uses_the_scenes_uv_noise_and_miss_probability():
    seg = np.full((60, 80), 3, np.int32)
    seg[10:20, 10:20] = 7
    t = target_from_segmentation(None, jnp.full((60, 80), 0.5, jnp.float32), jnp.asarray(seg), 7, camera_params(80, 60))
    s = make_sensor(uv_noise_px=2.0, miss_p=0.25)
    keys = jax.random.split(jax.random.PRNGKey(0), 4000)
    noisy = jax.jit(jax.vmap(detection_noise, in_axes=(None, 0, None)))(t, keys, s)
    assert abs(np.mean(np.asarray(noisy.found)) - 0.75) < 0.03
    assert np.std(np.asarray(noisy.uv)[:, 0]) == pytest.approx(2.0, rel=0.05)
