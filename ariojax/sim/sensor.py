"""The simulated depth sensor: noise growing with distance, dropped pixels, the valid range.

Applied to the true rendered depth d (0 = no hit), in this order:
1. noise: d_meas = d + sigma(d) n with sigma(d) = noise_k d^2 (time-of-flight noise grows with the
   square of the distance), n ~ N(0, 1) per pixel;
2. dropped pixels: each pixel reads 0 with probability drop_p;
3. range: a measurement outside [d_min, d_max] reads 0 (the DS325 sees 0.15-1.0 m).
Pixels without a hit stay 0. The latency (Sensor.delay_ticks) is applied by the rollout's ring
buffer; detection noise (:func:`detection_noise`) is ``ariojax.perception.noise`` with the scene's
``uv_noise_px`` and ``miss_p``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ariojax.perception.noise import noisy_target
from ariojax.planner.types import TargetObs
from ariojax.sim.scene import Sensor


def depth_sigma(depth, sensor: Sensor) -> jnp.ndarray:
    """Noise standard deviation sigma = noise_k d^2, same shape as depth."""
    return sensor.noise_k * depth * depth


def sense_depth(depth, key, sensor: Sensor) -> jnp.ndarray:
    """Measured depth (H, W) float32 from the true depth (H, W) (module docstring, steps 1-3)."""
    k_noise, k_drop = jax.random.split(key)
    hit = depth > 0
    meas = depth + depth_sigma(depth, sensor) * jax.random.normal(k_noise, depth.shape, jnp.float32)
    dropped = jax.random.uniform(k_drop, depth.shape) < sensor.drop_p
    valid = hit & ~dropped & (meas >= sensor.d_min) & (meas <= sensor.d_max)
    return jnp.where(valid, meas, 0.0).astype(jnp.float32)


def detection_noise(target: TargetObs, key, sensor: Sensor) -> TargetObs:
    """The detected target with the scene's uv jitter (``uv_noise_px``) and misses (``miss_p``)."""
    return noisy_target(target, key, sensor.uv_noise_px, sensor.miss_p)
