"""Wrist-camera rendering inside jit: depth, segmentation and flat-shaded RGB by vmapped ``mjx.ray``.

One ray per pixel centre (u, v) from the camera origin along the optical-frame direction
``[(u - cx)/fx, (v - cy)/fy, 1]`` rotated into the world. ``mjx.ray`` returns the hit distance in
units of that (non-normalised) direction, which is exactly the depth along the optical axis (the
DS325's z-depth). The group filter skips the robot's geom group 2 (the camera does not see its own
gripper); transparent geoms (alpha 0: parked slots) are skipped by ``mjx.ray`` itself.

Frames: MuJoCo cameras look along -z with y up; the OpenCV optical frame (x right, y down, z
forward) is that frame turned by pi about x: R_opt = cam_xmat diag(1, -1, -1).

The RGB is registered to the depth image (same rays, same size): the colour of the hit geom (its
material's colour if it has one, else geom_rgba), no shading; background where no geom is hit.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from mujoco import mjx

from ariojax.camera import pixel_grid
from ariojax.params import CameraParams, pytree_dataclass
from ariojax.sim.scene import CAMERA_GEOMGROUP

BACKGROUND_RGB = (70, 80, 90)  # colour of pixels whose ray hits nothing


@pytree_dataclass
class Frame:
    """One rendered wrist-camera frame: depth (H, W) float32 m (0 = no hit), seg (H, W) int32 geom id
    (-1 = no hit), rgb (H, W, 3) uint8."""

    depth: Any
    seg: Any
    rgb: Any


_OPT_FLIP = jnp.array([1.0, -1.0, -1.0], jnp.float32)


def pixel_rays(camera: CameraParams) -> jnp.ndarray:
    """Optical-frame ray directions with unit z, (H, W, 3)."""
    u, v = pixel_grid(camera)
    return jnp.stack([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, jnp.ones_like(u)], axis=-1)


def camera_pose(data, cam_id: int) -> tuple[jnp.ndarray, jnp.ndarray]:
    """(origin (3,), R_opt (3, 3) optical -> world) of camera ``cam_id``."""
    return data.cam_xpos[cam_id], data.cam_xmat[cam_id] * _OPT_FLIP[None, :]


def geom_colors(model) -> jnp.ndarray:
    """Per-geom display colour (ngeom, 4): the material's rgba if the geom has one, else geom_rgba."""
    matid = jnp.asarray(model.geom_matid)
    mat = jnp.asarray(model.mat_rgba)[jnp.maximum(matid, 0)]
    return jnp.where((matid >= 0)[:, None], mat, model.geom_rgba)


def cast_rays(model, data, origin, dirs_world, geomgroup=CAMERA_GEOMGROUP) -> tuple[jnp.ndarray, jnp.ndarray]:
    """vmapped mjx.ray: (N, 3) directions -> (dist (N,) in direction units, -1 none; geom id (N,) int32)."""
    ray = lambda v: mjx.ray(model, data, origin, v, geomgroup)  # noqa: E731
    dist, gid = jax.vmap(ray)(dirs_world)
    return dist, gid.astype(jnp.int32)


def render(model, data, cam_id: int, camera: CameraParams, geomgroup=CAMERA_GEOMGROUP) -> Frame:
    """Depth, segmentation and flat RGB of camera ``cam_id`` at the data's current kinematics."""
    origin, r_opt = camera_pose(data, cam_id)
    dirs = pixel_rays(camera).reshape(-1, 3) @ r_opt.T
    dist, gid = cast_rays(model, data, origin, dirs, geomgroup)
    hit = gid >= 0
    shape = (camera.height, camera.width)
    depth = jnp.where(hit, dist, 0.0).astype(jnp.float32).reshape(shape)
    seg = jnp.where(hit, gid, -1).reshape(shape)
    col = geom_colors(model)[jnp.maximum(gid, 0), :3]
    rgb = jnp.where(hit[:, None], jnp.round(jnp.clip(col, 0.0, 1.0) * 255.0),
                    jnp.asarray(BACKGROUND_RGB, jnp.float32))
    return Frame(depth=depth, seg=seg, rgb=rgb.astype(jnp.uint8).reshape(shape + (3,)))
