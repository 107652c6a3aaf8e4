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

Two ray casters give the same frame (tests/sim/test_render_fast.py compares them):
- ``method="fused"`` (default): the formulas of ``mjx.ray`` (MuJoCo 3.17 ``mjx/_src/ray.py``: plane,
  sphere, capsule, ellipsoid, box) written element-wise over the pixels, one geom at a time, with a
  running minimum over the geoms in ``mjx.ray``'s order (types plane, sphere, capsule, ellipsoid, box;
  ascending id within a type; the first geom of the smallest distance wins, as its ``argmin``). XLA fuses
  the whole cast into one element-wise kernel: memory O(pixels), not O(geoms x pixels). Visible geoms
  are chosen statically (the group filter); transparent ones (alpha 0, no material) are masked per scene.
- ``method="mjx"``: ``jax.vmap`` of ``mjx.ray`` over the pixels (materialises pixels x geoms; also
  handles meshes, which the fused caster does not: it raises for a visible mesh).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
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


# ----------------------------------------------------------------------------- fused caster

_MINVAL = float(mujoco.mjMINVAL)
_INF = float("inf")
# mjx.ray's type order (its _RAY_FUNC dict); cylinders and height fields are not ray-cast by mjx.ray
RAY_TYPES = (int(mujoco.mjtGeom.mjGEOM_PLANE), int(mujoco.mjtGeom.mjGEOM_SPHERE), int(mujoco.mjtGeom.mjGEOM_CAPSULE),
             int(mujoco.mjtGeom.mjGEOM_ELLIPSOID), int(mujoco.mjtGeom.mjGEOM_BOX))


def _safe_div(num, den):
    """mjx.math.safe_div: num / den, den = 0 replaced by mjMINVAL."""
    return num / (den + _MINVAL * (den == 0))


def _dot3(a, b):
    """a . b over three components (each a scalar or an array)."""
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _quad(a, b, c):
    """The two roots of a x^2 + 2 b x + c = 0 (inf where none or negative), as mjx's _ray_quad."""
    det = b * b - a * c
    det_2 = jnp.sqrt(jnp.maximum(det, 0.0))
    x0, x1 = _safe_div(-b - det_2, a), _safe_div(-b + det_2, a)
    bad = det < _MINVAL
    return jnp.where(bad | (x0 < 0), _INF, x0), jnp.where(bad | (x1 < 0), _INF, x1)


def _hit_plane(size, p, v):
    x = -_safe_div(p[2], v[2])
    valid = (v[2] <= -_MINVAL) & (x >= 0)
    for i in (0, 1):
        valid &= (size[i] <= 0) | (jnp.abs(p[i] + x * v[i]) <= size[i])
    return jnp.where(valid, x, _INF)


def _hit_sphere(size, p, v):
    x0, x1 = _quad(_dot3(v, v), _dot3(v, p), _dot3(p, p) - size[0] * size[0])
    return jnp.where(jnp.isinf(x0), x1, x0)


def _hit_capsule(size, p, v):
    x0, x1 = _quad(v[0] * v[0] + v[1] * v[1], v[0] * p[0] + v[1] * p[1], p[0] * p[0] + p[1] * p[1] - size[0] * size[0])
    x = jnp.where(jnp.isinf(x0), x1, x0)
    x = jnp.where(jnp.abs(p[2] + x * v[2]) <= size[1], x, _INF)
    vv = _dot3(v, v)
    for sgn in (1.0, -1.0):  # top cap (z >= h), bottom cap (z <= -h)
        dif = (p[0], p[1], p[2] - sgn * size[1])
        x0, x1 = _quad(vv, _dot3(v, dif), _dot3(dif, dif) - size[0] * size[0])
        for xr in (x0, x1):
            z = p[2] + xr * v[2]
            on_cap = (z >= size[1]) if sgn > 0 else (z <= -size[1])
            x = jnp.where(on_cap & (xr < x), xr, x)
    return x


def _hit_ellipsoid(size, p, v):
    s = [_safe_div(1.0, size[i] * size[i]) for i in range(3)]
    sv = [s[i] * v[i] for i in range(3)]
    sp = [s[i] * p[i] for i in range(3)]
    x0, x1 = _quad(_dot3(sv, v), _dot3(sv, p), _dot3(sp, p) - 1.0)
    return jnp.where(jnp.isinf(x0), x1, x0)


_FACES = ((1, 2), (0, 2), (0, 1))


def _hit_box(size, p, v):
    best = None
    for sgn in (1.0, -1.0):            # mjx order: the three + faces, then the three - faces
        for i in range(3):
            x = _safe_div(size[i] - p[i], v[i]) if sgn > 0 else -_safe_div(size[i] + p[i], v[i])
            a, b = _FACES[i]
            valid = (jnp.abs(p[a] + x * v[a]) <= size[a]) & (jnp.abs(p[b] + x * v[b]) <= size[b]) & (x >= 0)
            x = jnp.where(valid, x, _INF)
            best = x if best is None else jnp.minimum(best, x)
    return best


_HIT = dict(zip(RAY_TYPES, (_hit_plane, _hit_sphere, _hit_capsule, _hit_ellipsoid, _hit_box)))


def visible_geoms(model, geomgroup=CAMERA_GEOMGROUP) -> tuple[tuple[int, int], ...]:
    """((geom id, type), ...) the camera can hit, in ``mjx.ray``'s order (static: group filter only)."""
    group = np.asarray(model.geom_group)
    gtype = np.asarray(model.geom_type)
    keep = np.ones(len(gtype), bool)
    if geomgroup:
        keep &= np.asarray(geomgroup, bool)[np.clip(group, 0, mujoco.mjNGROUP)]
    if np.any(keep & (gtype == int(mujoco.mjtGeom.mjGEOM_MESH))):
        raise ValueError("render(method='fused'): the model has visible mesh geoms; use method='mjx'")
    return tuple((int(g), int(t)) for t in RAY_TYPES for g in np.nonzero(keep & (gtype == t))[0])


def cast_rays_fused(model, data, origin, dirs_world, geomgroup=CAMERA_GEOMGROUP) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Fused caster: (N, 3) world directions -> (dist (N,) in direction units, -1 none; geom id (N,) int32)."""
    matid = np.asarray(model.geom_matid)
    rgba = jnp.asarray(model.geom_rgba)
    mat_rgba = jnp.asarray(model.mat_rgba)
    d = [dirs_world[:, 0], dirs_world[:, 1], dirs_world[:, 2]]
    best = jnp.full(dirs_world.shape[:1], _INF, dirs_world.dtype)
    gid = jnp.full(dirs_world.shape[:1], -1, jnp.int32)
    for g, t in visible_geoms(model, geomgroup):
        rot, pos = data.geom_xmat[g], data.geom_xpos[g]
        rel = origin - pos
        p = [rot[0, k] * rel[0] + rot[1, k] * rel[1] + rot[2, k] * rel[2] for k in range(3)]   # rot^T (o - x)
        v = [rot[0, k] * d[0] + rot[1, k] * d[1] + rot[2, k] * d[2] for k in range(3)]         # rot^T dir
        size = jnp.asarray(model.geom_size)[g]
        # mjx.ray's dynamic filter: skip transparent geoms (alpha 0 without material, or material alpha 0)
        seen = (rgba[g, 3] != 0) if matid[g] == -1 else (mat_rgba[matid[g], 3] != 0)
        x = jnp.where(seen, _HIT[t]([size[0], size[1], size[2]], p, v), _INF)
        take = x < best
        best = jnp.where(take, x, best)
        gid = jnp.where(take, g, gid)
    none = jnp.isinf(best)
    return jnp.where(none, -1.0, best), jnp.where(none, -1, gid)


def render(model, data, cam_id: int, camera: CameraParams, geomgroup=CAMERA_GEOMGROUP,
           method: str = "fused") -> Frame:
    """Depth, segmentation and flat RGB of camera ``cam_id`` at the data's current kinematics.

    ``method``: "fused" (default) or "mjx" (vmapped ``mjx.ray``): the same frame (module docstring).
    """
    if method not in ("fused", "mjx"):
        raise ValueError(f"render: method must be 'fused' or 'mjx', got {method!r}")
    origin, r_opt = camera_pose(data, cam_id)
    rays = pixel_rays(camera).reshape(-1, 3)
    if method == "fused":   # r_opt @ ray element-wise (fuses into the cast; ray z = 1)
        dirs = jnp.stack([r_opt[k, 0] * rays[:, 0] + r_opt[k, 1] * rays[:, 1] + r_opt[k, 2] for k in range(3)], -1)
        dist, gid = cast_rays_fused(model, data, origin, dirs, geomgroup)
    else:
        dist, gid = cast_rays(model, data, origin, rays @ r_opt.T, geomgroup)
    hit = gid >= 0
    shape = (camera.height, camera.width)
    depth = jnp.where(hit, dist, 0.0).astype(jnp.float32).reshape(shape)
    seg = jnp.where(hit, gid, -1).reshape(shape)
    col = geom_colors(model)[jnp.maximum(gid, 0), :3]
    rgb = jnp.where(hit[:, None], jnp.round(jnp.clip(col, 0.0, 1.0) * 255.0),
                    jnp.asarray(BACKGROUND_RGB, jnp.float32))
    return Frame(depth=depth, seg=seg, rgb=rgb.astype(jnp.uint8).reshape(shape + (3,)))
