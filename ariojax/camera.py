"""Pinhole model: pixel <-> depth space <-> camera frame, and invalid-depth masks.

Depth space (Flacco et al. 2012): a pixel (u, v) with depth d. Camera optical frame (OpenCV):
x right, y down, z forward; ``x = (u - cx) d / fx, y = (v - cy) d / fy, z = d``.
Pure JAX; works on any leading batch shape.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp

from ariojax.params import CameraParams


def strided(camera: CameraParams, stride: int) -> CameraParams:
    """The camera of the image ``depth[::stride, ::stride]``: pixel u' = u / stride, so f / stride and c / stride."""
    if stride == 1:
        return camera
    s = float(stride)
    return dataclasses.replace(camera, width=-(-int(camera.width) // stride), height=-(-int(camera.height) // stride),
                               fx=camera.fx / s, fy=camera.fy / s, cx=camera.cx / s, cy=camera.cy / s)


def pixel_grid(camera: CameraParams) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Pixel-centre coordinates (u, v), each (H, W) float32."""
    v, u = jnp.meshgrid(jnp.arange(camera.height, dtype=jnp.float32),
                        jnp.arange(camera.width, dtype=jnp.float32), indexing="ij")
    return u, v


def backproject(u, v, d, camera: CameraParams) -> jnp.ndarray:
    """Depth-space (u, v, d) -> camera-frame point (..., 3)."""
    x = (u - camera.cx) * d / camera.fx
    y = (v - camera.cy) * d / camera.fy
    return jnp.stack([x, y, d], axis=-1)


def project(p, camera: CameraParams) -> tuple[jnp.ndarray, jnp.ndarray, jnp.ndarray]:
    """Camera-frame point (..., 3) -> depth space (u, v, d); points at z <= 0 map to the centre."""
    p = jnp.asarray(p)
    z = p[..., 2]
    zs = jnp.where(z > 1e-9, z, 1.0)
    u = jnp.where(z > 1e-9, camera.fx * p[..., 0] / zs + camera.cx, camera.cx)
    v = jnp.where(z > 1e-9, camera.fy * p[..., 1] / zs + camera.cy, camera.cy)
    return u, v, z


def valid_depth_mask(depth, camera: CameraParams) -> jnp.ndarray:
    """True where depth is finite and inside [d_min, d_max] (0, NaN, inf, negative are invalid)."""
    depth = jnp.asarray(depth)
    return jnp.isfinite(depth) & (depth > 0) & (depth >= camera.d_min) & (depth <= camera.d_max)


def in_depth_range(depth, camera: CameraParams) -> jnp.ndarray:
    """``valid_depth_mask`` by comparisons alone (NaN fails them all, +inf the upper bound): for depth already
    sanitized, or where a non-finite pixel may count as invalid either way; fewer vector ops per pixel."""
    return (depth > 0) & (depth >= camera.d_min) & (depth <= camera.d_max)


def sanitize_depth(depth, camera: CameraParams) -> tuple[jnp.ndarray, jnp.ndarray]:
    """(depth with invalid pixels set to 0, valid mask)."""
    valid = valid_depth_mask(depth, camera)
    return jnp.where(valid, depth, 0.0).astype(jnp.float32), valid


def point_cloud(depth, camera: CameraParams) -> jnp.ndarray:
    """Camera-frame points (H, W, 3) of a depth image (invalid pixels give garbage: mask them)."""
    u, v = pixel_grid(camera)
    return backproject(u, v, jnp.asarray(depth, jnp.float32), camera)


def e_depth_space(e_cam, camera: CameraParams) -> jnp.ndarray:
    """The control point E in depth space, E_D = [u_E, v_E, z_E] (the paper: [160 120 0])."""
    u, v, z = project(e_cam, camera)
    return jnp.stack([u, v, z])


def color_to_depth_uv(u_c, v_c, camera: CameraParams):
    """Colour-image pixel -> registered depth-image pixel (scale and offset, as on the DS325)."""
    return ((u_c - camera.color_offset_u) / camera.color_scale,
            (v_c - camera.color_offset_v) / camera.color_scale)


def depth_to_color_uv(u, v, camera: CameraParams):
    """Depth-image pixel -> colour-image pixel."""
    return u * camera.color_scale + camera.color_offset_u, v * camera.color_scale + camera.color_offset_v


def color_shape(camera: CameraParams) -> tuple[int, int]:
    """Colour image (Hc, Wc) registered to the depth camera: depth size times ``color_scale``."""
    s = float(camera.color_scale)
    return int(round(camera.height * s)), int(round(camera.width * s))
