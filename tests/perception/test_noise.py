"""ariojax.perception.noise: detection noise and misses, by their statistics."""

import math

import jax
import jax.numpy as jnp
import numpy as np

from ariojax.params import camera_params, replace
from ariojax.perception import noise
from ariojax.perception.target import target_from_mask


def base_target():
    cam = camera_params(40, 30)
    mask = np.zeros((30, 40), bool)
    mask[10:16, 5:20] = True
    return target_from_mask(mask, np.full((30, 40), 0.5, np.float32), cam)


def test_noisy_target_statistics():
    base = base_target()
    assert bool(base.found)
    keys = jax.random.split(jax.random.PRNGKey(0), 4000)
    f = jax.jit(jax.vmap(noise.noisy_target, in_axes=(None, 0, None, None, None)))
    out = f(base, keys, 1.5, 0.2, 0.05)
    kept = np.asarray(out.found)
    assert abs(kept.mean() - 0.8) < 4 * math.sqrt(0.8 * 0.2 / 4000)
    du = np.asarray(out.uv)[kept] - np.asarray(base.uv)
    assert np.abs(du.mean(0)).max() < 0.1 and np.all(np.abs(du.std(0) - 1.5) < 0.08)
    dphi = np.asarray(out.phi)[kept] - float(base.phi)
    assert abs(dphi.std() - 0.05) < 0.005
    # a miss flips found only: the mask stays (a missed detection is not an obstacle)
    assert all(np.array_equal(m, np.asarray(base.mask)) for m in np.asarray(out.mask)[~kept][:20])
    # no noise, no misses: unchanged; vmap over (sigma, p_miss) as a sweep does
    same = jax.jit(noise.noisy_target)(base, keys[0], 0.0, 0.0)
    assert bool(same.found) and np.allclose(np.asarray(same.uv), np.asarray(base.uv))
    g = jax.jit(jax.vmap(noise.noisy_target, in_axes=(None, 0, 0, 0)))
    sweep = g(base, keys[:3], jnp.array([0.0, 1.0, 2.0]), jnp.array([0.0, 0.0, 1.0]))
    assert np.asarray(sweep.found).tolist() == [True, True, False]
    # a target not found but in view (no depth) stays not found, its measured uv noised
    lost = replace(base, found=jnp.asarray(False))
    out = noise.noisy_target(lost, keys[1], 1.0, 0.0)
    assert not bool(out.found) and not np.array_equal(np.asarray(out.uv), np.asarray(base.uv))
    # a target out of view (no mask) keeps its fields
    gone = replace(lost, mask=jnp.zeros_like(base.mask))
    out = noise.noisy_target(gone, keys[1], 1.0, 0.0, 0.1)
    assert np.array_equal(np.asarray(out.uv), np.asarray(base.uv)) and float(out.phi) == float(base.phi)


def test_uv_stays_in_the_image():
    base = replace(base_target(), uv=jnp.array([0.2, 29.0], jnp.float32))
    keys = jax.random.split(jax.random.PRNGKey(1), 500)
    uv = np.asarray(jax.vmap(noise.noisy_target, in_axes=(None, 0, None, None))(base, keys, 3.0, 0.0).uv)
    assert uv.min() >= 0.0 and uv[:, 0].max() <= 39.0 and uv[:, 1].max() <= 29.0
