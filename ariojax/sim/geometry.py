"""Exact signed distances to the scene's primitives (box, capsule, sphere) and support widths.

Signed distance (SDF): > 0 outside (the Euclidean distance to the surface), < 0 inside (minus the
distance to the surface), for points given in the world frame and a geom at (pos (3,), rot (3, 3)
local -> world) with MuJoCo's geom size. Used for the clearance metric and the grasp-region test.
Pure JAX, NaN-free (safe norms).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from ariojax.jmath import safe_norm


def sdf_box_local(p, half) -> jnp.ndarray:
    """SDF of the box |x_i| <= half_i at local points p (..., 3) -> (...)."""
    q = jnp.abs(p) - half
    outside = safe_norm(jnp.maximum(q, 0.0))
    inside = jnp.minimum(jnp.max(q, axis=-1), 0.0)
    return outside + inside


def sdf_capsule_local(p, radius, half_length) -> jnp.ndarray:
    """SDF of the capsule along local z (segment z in [-half_length, half_length]) at p (..., 3)."""
    z = jnp.clip(p[..., 2], -half_length, half_length)
    d = p - jnp.stack([jnp.zeros_like(z), jnp.zeros_like(z), z], axis=-1)
    return safe_norm(d) - radius


def sdf_sphere_local(p, radius) -> jnp.ndarray:
    """SDF of the sphere at the origin at p (..., 3)."""
    return safe_norm(p) - radius


def sdf_local(shape: str, size, p) -> jnp.ndarray:
    """SDF of a geom of ``shape`` (static) and MuJoCo size (3,) at local points p (..., 3)."""
    if shape == "box":
        return sdf_box_local(p, size)
    if shape == "capsule":
        return sdf_capsule_local(p, size[0], size[1])
    if shape == "sphere":
        return sdf_sphere_local(p, size[0])
    raise ValueError(f"no SDF for shape {shape!r}")


def sdf_world(shape: str, size, pos, rot, points) -> jnp.ndarray:
    """SDF of a geom at (pos, rot) at world points (..., 3) -> (...)."""
    local = (points - pos) @ rot
    return sdf_local(shape, size, local)


def support_halfwidth(shape: str, size, rot, direction) -> jnp.ndarray:
    """Half of the geom's extent along the world unit ``direction`` (3,) (support function); ()."""
    a = rot.T @ direction
    if shape == "box":
        return jnp.sum(jnp.abs(a) * size)
    if shape == "capsule":
        return size[0] + size[1] * jnp.abs(a[2])
    return size[0]


def surface_samples(shape: str, size, n: int = 5) -> tuple[np.ndarray, np.ndarray]:
    """Host: sample points (P, 3) in a geom's local frame and radii (P,) so that
    min_k (SDF_obstacle(point_k) - radius_k) over-estimates the geom-obstacle distance by at most
    about half the sample spacing (boxes: an n^3 grid's surface points; capsules: n points on the
    axis with the radius; spheres: the centre with the radius)."""
    size = np.asarray(size, float)
    t = np.linspace(-1.0, 1.0, n)
    if shape == "box":
        g = np.stack(np.meshgrid(t, t, t, indexing="ij"), axis=-1).reshape(-1, 3)
        g = g[np.any(np.abs(g) == 1.0, axis=1)]
        return g * size, np.zeros(len(g))
    if shape == "capsule":
        pts = np.stack([np.zeros(n), np.zeros(n), t * size[1]], axis=1)
        return pts, np.full(n, size[0])
    if shape == "sphere":
        return np.zeros((1, 3)), np.array([size[0]])
    raise ValueError(f"no samples for shape {shape!r}")
