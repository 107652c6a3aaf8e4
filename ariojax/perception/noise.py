"""Detection noise of a perceived target (the simulated detector's errors, eq (3)'s V_n at its source).

A target in view (a mask pixel: ``uv`` and ``phi`` are measured) gets N(0, sigma_px^2) per axis on
``uv`` (clipped to the image) and N(0, sigma_phi^2) on ``phi`` (wrapped to (-pi/2, pi/2]); with
probability ``p_miss`` the detection is missed: ``found`` False, the rest kept, the mask too (a missed
detection is not an obstacle, ``PlannerParams.mask_always``). Keys: ``split(key)`` gives uv's and the
miss's, ``fold_in(key, 2)`` phi's.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ariojax.params import replace
from ariojax.perception.moments import wrap_half_pi
from ariojax.planner.types import TargetObs


def noisy_target(target: TargetObs, key, sigma_px, p_miss, sigma_phi=0.0) -> TargetObs:
    """TargetObs with detection noise and misses (module docstring); vmappable over every argument."""
    k_uv, k_miss = jax.random.split(key)
    k_phi = jax.random.fold_in(key, 2)
    seen = jnp.any(jnp.asarray(target.mask, bool))
    h, w = target.mask.shape[-2:]
    uv = target.uv + sigma_px * jax.random.normal(k_uv, (2,), jnp.float32)
    uv = jnp.clip(uv, 0.0, jnp.array([w - 1, h - 1], jnp.float32))
    phi = wrap_half_pi(target.phi + sigma_phi * jax.random.normal(k_phi, (), jnp.float32))
    missed = jax.random.uniform(k_miss) < p_miss
    return replace(target, found=jnp.asarray(target.found, bool) & ~missed,
                   uv=jnp.where(seen, uv, target.uv).astype(jnp.float32),
                   phi=jnp.where(seen, phi, target.phi).astype(jnp.float32))
