"""The support surface and the gripper's corridor to the target, from the depth image (Sec. III-C).

Both serve the local-minimum test and the gap analysis of ``escape``.

**Support surface.** A target stands on something (a table); its pixels are seen nearer than the
target but are not in the way. With gravity known from the kinematics (B0's z is up), every valid
pixel's height in B0 is z = p_cam_z + d (R_wrist[2] . [k_u, k_v, 1]). The support is the most
populated of SUPPORT_BINS height bins (SUPPORT_BIN wide, the first in a tie) below the target centre's
height less SUPPORT_MIN_DROP, over a subsampled image, if it holds at least SUPPORT_MIN_FRAC of the
subsampled valid pixels (and the target is found); its height z_s is that bin's centre and its pixels
are those at most SUPPORT_TOL above it (or below it: under the support's level, where a gripper
reaching for the target does not go). Nothing is taken from the simulator.

**Corridor.** The gripper moves from E toward the target's centre T (``backproject(uv, d)``). A pixel's
point o (camera frame, valid, not target, not support) is in the corridor when its offset r = o - e
has 0 <= r . u <= |T - E| along the unit u = (T - E) / |T - E| and lies within the gripper's
footprint across it: |r . x_g| <= a_x and |r . y_g| <= a_y, x_g the camera's x (the jaw axis) made
orthogonal to u and y_g = u x x_g; a_x = c_gx, a_y = c_gy (the gripper's half width and half
thickness with margins). A point nearer than E along the optical axis (r_z < 0) counts when it lies in
the footprint about the optical axis, |r_x| <= c_gx and |r_y| <= c_gy (something between the camera and
E, in front of the palm; no valid pixel is nearer than E when e_z < d_min, as on ARIO). The blocked area is the sum of
those pixels' metric areas (d / fx)(d / fy), m^2, so the threshold does not depend on the resolution.
The pass runs on every ``corridor_stride(camera)``-th pixel in each direction, each pixel weighted by
stride^2.

Pure JAX, fixed shapes, NaN-free; vmappable.
"""

from __future__ import annotations

import jax.numpy as jnp

from ariojax.camera import in_depth_range
from ariojax.params import CameraParams, PlannerParams
from ariojax.planner.types import TargetObs

SUPPORT_BIN = 0.015       # m, height bins of the support histogram
SUPPORT_BINS = 32         # bins below the target's centre
SUPPORT_TOL = 0.02        # m, a pixel within this of the support height, or below it, is support
SUPPORT_MIN_FRAC = 0.05   # share of the subsampled valid pixels the support bin must hold
SUPPORT_MIN_DROP = 0.01   # m, the support lies at least this far below the target's centre
PALM_BACK = 0.10          # m, the gripper body behind E along the optical axis (palm and wrist-roll link)


def corridor_stride(camera: CameraParams) -> int:
    """Static subsampling step of the corridor and support passes: max(1, W // 160)."""
    return max(1, int(camera.width) // 160)


def _coefficients(camera: CameraParams, stride: int):
    """(k_u (W',), k_v (H',)) of the subsampled pixels: x = d k_u[u], y = d k_v[v]."""
    u = jnp.arange(0, camera.width, stride, dtype=jnp.float32)
    v = jnp.arange(0, camera.height, stride, dtype=jnp.float32)
    return (u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy


def target_centre(target: TargetObs, camera: CameraParams):
    """T (3,) in the camera frame: the target's centre pixel back-projected at its median depth."""
    uv = jnp.asarray(target.uv, jnp.float32)
    d = jnp.asarray(target.d, jnp.float32)
    return jnp.stack([(uv[0] - camera.cx) * d / camera.fx, (uv[1] - camera.cy) * d / camera.fy, d])


def pixel_heights(depth, r_wrist, p_cam, camera: CameraParams, stride: int = 1):
    """Heights in B0 (H', W') of the (subsampled) pixels: p_cam_z + d (R[2] . [k_u, k_v, 1])."""
    k_u, k_v = _coefficients(camera, stride)
    r = jnp.asarray(r_wrist, jnp.float32)
    d = jnp.asarray(depth, jnp.float32)[::stride, ::stride]
    return p_cam[2] + d * (r[2, 0] * k_u[None, :] + r[2, 1] * k_v[:, None] + r[2, 2])


def support_height(depth, target: TargetObs, r_wrist, p_cam, camera: CameraParams):
    """(z_s () m in B0, found () bool): the most populated height bin below the target's centre."""
    s = corridor_stride(camera)
    d = jnp.asarray(depth, jnp.float32)[::s, ::s]
    z = pixel_heights(depth, r_wrist, p_cam, camera, s)
    t_b0 = p_cam + jnp.asarray(r_wrist, jnp.float32) @ target_centre(target, camera)
    top = t_b0[2] - SUPPORT_MIN_DROP
    valid = in_depth_range(d, camera)
    idx = jnp.floor((top - z) / SUPPORT_BIN).astype(jnp.int32)          # 0 = just below the target
    ok = valid & (idx >= 0) & (idx < SUPPORT_BINS)
    # the histogram by a scatter-add (pixels outside the bins go to an extra last bin)
    counts = jnp.zeros(SUPPORT_BINS + 1, jnp.float32).at[jnp.where(ok, idx, SUPPORT_BINS).reshape(-1)].add(1.0)
    counts = counts[:SUPPORT_BINS]
    best = jnp.argmax(counts)
    n_valid = jnp.sum(jnp.where(valid, 1.0, 0.0))
    found = jnp.asarray(target.found, bool) & (counts[best] >= SUPPORT_MIN_FRAC * jnp.maximum(n_valid, 1.0)) \
        & (counts[best] > 0)
    z_s = top - (best.astype(jnp.float32) + 0.5) * SUPPORT_BIN
    return z_s, found


def support_mask(depth, z_s, found, r_wrist, p_cam, camera: CameraParams, stride: int = 1):
    """(H', W') bool: valid (subsampled) pixels at or below the support height z_s + SUPPORT_TOL (the
    support, and what lies under its level, where a gripper reaching for the target does not go)."""
    d = jnp.asarray(depth, jnp.float32)[::stride, ::stride]
    z = pixel_heights(depth, r_wrist, p_cam, camera, stride)
    return jnp.asarray(found, bool) & in_depth_range(d, camera) & (z <= z_s + SUPPORT_TOL)


def _frame(target: TargetObs, e_cam, camera: CameraParams, goal=None):
    """(e (3,), length (), u, x_g, y_g (3,) each): the corridor's axes (module docstring); ``goal`` (3,)
    camera frame replaces the target's centre as the corridor's end when given."""
    e = jnp.asarray(e_cam, jnp.float32)
    end = target_centre(target, camera) if goal is None else jnp.asarray(goal, jnp.float32)
    w = end - e
    length = jnp.sqrt(jnp.maximum(jnp.sum(w * w), 1e-12))
    u = w / length
    x_c = jnp.array([1.0, 0.0, 0.0], jnp.float32)
    x_g = x_c - jnp.dot(x_c, u) * u
    x_g = x_g / jnp.sqrt(jnp.maximum(jnp.sum(x_g * x_g), 1e-12))
    return e, length, u, x_g, jnp.cross(u, x_g)


def points_in_corridor(points, ok, target: TargetObs, e_cam, params: PlannerParams, camera: CameraParams,
                       back: float = PALM_BACK, goal=None) -> jnp.ndarray:
    """(K,) bool: 3-D points (K, 3) in the camera frame (``ok`` (K,)) that the gripper sweeps on its way to
    the target: in the corridor (module docstring) of E, or of E moved back along the optical axis by
    up to ``back`` (the palm and wrist behind E, sampled at 0, back / 2 and back)."""
    e, length, u, x_g, y_g = _frame(target, e_cam, camera, goal)
    hit = jnp.zeros(points.shape[0], bool)
    for b in (0.0, 0.5 * back, back):
        r = jnp.asarray(points, jnp.float32) + jnp.array([0.0, 0.0, b], jnp.float32) - e
        along = r @ u
        hit = hit | ((along >= 0) & (along <= length) & (jnp.abs(r @ x_g) <= params.c_gx)
                     & (jnp.abs(r @ y_g) <= params.c_gy))
    return hit & jnp.asarray(ok, bool) & jnp.asarray(target.found, bool)


def corridor_area(depth, target: TargetObs, e_cam, support, params: PlannerParams, camera: CameraParams,
                  goal=None):
    """(blocked area () m^2, nearest blocking depth () m or d_max when none): the corridor from E to T.

    ``support`` (H', W') bool on the subsampled grid of ``corridor_stride`` (``support_mask``); ``goal``
    (3,) camera frame: the corridor's end instead of the target's centre (the grasp point).
    """
    s = corridor_stride(camera)
    k_u, k_v = _coefficients(camera, s)
    d = jnp.asarray(depth, jnp.float32)[::s, ::s]
    mask = jnp.asarray(target.mask, bool)[::s, ::s]
    e, length, u, x_g, y_g = _frame(target, e_cam, camera, goal)
    obstacle = in_depth_range(d, camera) & ~mask & ~support & jnp.asarray(target.found, bool)
    rx = d * k_u[None, :] - e[0]
    ry = d * k_v[:, None] - e[1]
    rz = d - e[2]
    along = rx * u[0] + ry * u[1] + rz * u[2]
    across_x = rx * x_g[0] + ry * x_g[1] + rz * x_g[2]
    across_y = rx * y_g[0] + ry * y_g[1] + rz * y_g[2]
    near_e = (rz < 0) & (jnp.abs(rx) <= params.c_gx) & (jnp.abs(ry) <= params.c_gy)
    inside = (((along >= 0) & (along <= length) & (jnp.abs(across_x) <= params.c_gx)
               & (jnp.abs(across_y) <= params.c_gy)) | near_e) & obstacle
    area = jnp.sum(jnp.where(inside, (d / camera.fx) * (d / camera.fy), 0.0)) * float(s * s)
    nearest = jnp.min(jnp.where(inside, d, camera.d_max))
    return area, nearest
