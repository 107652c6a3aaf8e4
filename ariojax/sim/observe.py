"""The simulator's target detector: a TargetObs from the rendered segmentation (ground-truth mask).

The seam: a perception function maps one frame ``(rgb (H, W, 3) uint8, depth (H, W) m, seg (H, W)
int32) -> TargetObs``. ``segmentation_perception(target_geom, camera)`` builds the default one;
a colour-based detector (``ariojax.perception``) can replace it in ``make_rollout(..., perceive=)``.

From the mask M = (seg == target geom), with n = |M| pixels (all mask moments are pixel-area moments):
- found: n >= min_px and at least one mask pixel has a valid depth;
- uv: the centroid of M (pixels);
- d: the median of the valid depths in M (m), 0 when none;
- wh, phi from the second central moments (mu20, mu11, mu02 per pixel), in the project's TargetObs
  convention (docs/architecture.md, as ``ariojax.perception_jax``): the principal variances
  lambda_max >= lambda_min; for a uniform bar the extent is sqrt(12 lambda), so
  ``wh = [length along phi, width across]`` = [sqrt(12 lambda_max), sqrt(12 lambda_min)];
  ``phi = 0.5 atan2(2 mu11, mu20 - mu02)``, the major axis' angle in image coordinates (u right,
  v down: a right-handed rotation about the optical z), wrapped to (-pi/2, pi/2]. (An upright
  bottle gives phi = pi/2.) When the blob is nearly isotropic
  ((lambda_max - lambda_min) < ISOTROPY (lambda_max + lambda_min)) its angle is undefined and phi = 0;
- theta: tilt about the optical y axis from a least-squares plane z = a x + b y + c through the
  mask's valid 3-D points (camera frame): theta = -atan(a) = atan2(-n_x, -n_z) of the camera-facing
  normal n = (a, b, -1) (a surface turned by theta about y has z = c - tan(theta) x); 0 with fewer than MIN_FIT_PX points or an ill-conditioned fit; clipped to
  +-THETA_MAX. ``fit_theta=False`` gives theta = 0.
Detection noise (``detection_noise``): uv + N(0, uv_noise_px^2) per axis; the detection is dropped
(found = False) with probability miss_p.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from ariojax.camera import backproject, pixel_grid, valid_depth_mask
from ariojax.params import CameraParams, replace
from ariojax.planner.types import TargetObs
from ariojax.sim.scene import Sensor

ISOTROPY = 0.1
MIN_FIT_PX = 6
THETA_MAX = 1.05  # rad (60 degrees)


def masked_median(x, mask) -> jnp.ndarray:
    """Median of x over mask (any shape), 0 when the mask is empty; sort-based, NaN-free."""
    flat = jnp.where(mask, x, jnp.inf).reshape(-1)
    srt = jnp.sort(flat)
    n = jnp.sum(mask)
    lo = srt[jnp.maximum((n - 1) // 2, 0)]
    hi = srt[jnp.maximum(n // 2, 0)]
    return jnp.where(n > 0, 0.5 * (jnp.where(n > 0, lo, 0.0) + jnp.where(n > 0, hi, 0.0)), 0.0)


def mask_moments(mask) -> tuple[jnp.ndarray, jnp.ndarray, jnp.ndarray, jnp.ndarray, jnp.ndarray, jnp.ndarray]:
    """(n, u_c, v_c, mu20, mu11, mu02) of a boolean mask (H, W): count, centroid, central moments / n."""
    h, w = mask.shape
    v, u = jnp.meshgrid(jnp.arange(h, dtype=jnp.float32), jnp.arange(w, dtype=jnp.float32), indexing="ij")
    m = mask.astype(jnp.float32)
    n = jnp.sum(m)
    ns = jnp.where(n > 0, n, 1.0)
    uc, vc = jnp.sum(m * u) / ns, jnp.sum(m * v) / ns
    du, dv = u - uc, v - vc
    return n, uc, vc, jnp.sum(m * du * du) / ns, jnp.sum(m * du * dv) / ns, jnp.sum(m * dv * dv) / ns


def blob_shape(mu20, mu11, mu02) -> tuple[jnp.ndarray, jnp.ndarray]:
    """(wh (2,) = [length along phi, width across] in px, phi () major-axis angle in (-pi/2, pi/2])."""
    tr = mu20 + mu02
    diff = mu20 - mu02
    root2 = diff * diff + 4.0 * mu11 * mu11
    root = jnp.sqrt(jnp.where(root2 > 0, root2, 1.0)) * (root2 > 0)
    lam_max = jnp.maximum(0.5 * (tr + root), 0.0)
    lam_min = jnp.maximum(0.5 * (tr - root), 0.0)
    wh = jnp.stack([jnp.sqrt(12.0 * lam_max), jnp.sqrt(12.0 * lam_min)])
    phi = 0.5 * jnp.arctan2(2.0 * mu11, jnp.where(root2 > 0, diff, 1.0))   # in [-pi/2, pi/2]
    phi = jnp.where(phi <= -0.5 * jnp.pi, phi + jnp.pi, phi)
    iso = (lam_max - lam_min) < ISOTROPY * jnp.maximum(lam_max + lam_min, 1e-12)
    return wh, jnp.where(iso, 0.0, phi)


def plane_tilt(depth, mask, camera: CameraParams) -> jnp.ndarray:
    """theta = -atan(a) of the least-squares plane z = a x + b y + c over mask points (camera frame)."""
    u, v = pixel_grid(camera)
    p = backproject(u, v, depth, camera)
    m = mask.astype(jnp.float32)
    n = jnp.sum(m)
    ns = jnp.where(n > 0, n, 1.0)
    mean = jnp.sum(p * m[..., None], axis=(0, 1)) / ns
    q = (p - mean) * m[..., None]
    sxx, sxy, syy = jnp.sum(q[..., 0] ** 2), jnp.sum(q[..., 0] * q[..., 1]), jnp.sum(q[..., 1] ** 2)
    sxz, syz = jnp.sum(q[..., 0] * q[..., 2]), jnp.sum(q[..., 1] * q[..., 2])
    det = sxx * syy - sxy * sxy
    scale = jnp.maximum(sxx * syy, 1e-20)
    ok = (n >= MIN_FIT_PX) & (det > 1e-6 * scale) & (det > 1e-14)
    dets = jnp.where(ok, det, 1.0)
    a = (sxz * syy - syz * sxy) / dets
    return jnp.where(ok, jnp.clip(-jnp.arctan(a), -THETA_MAX, THETA_MAX), 0.0)


def target_from_mask(mask, depth, camera: CameraParams, min_px: int = 3, fit_theta: bool = True) -> TargetObs:
    """TargetObs (module docstring) from a target mask (H, W) bool and a measured depth (H, W)."""
    mask = jnp.asarray(mask, bool)
    depth = jnp.asarray(depth, jnp.float32)
    n, uc, vc, mu20, mu11, mu02 = mask_moments(mask)
    valid = mask & valid_depth_mask(depth, camera)
    d = masked_median(depth, valid)
    wh, phi = blob_shape(mu20, mu11, mu02)
    theta = plane_tilt(jnp.where(valid, depth, 0.0), valid, camera) if fit_theta else jnp.asarray(0.0)
    found = (n >= min_px) & jnp.any(valid)
    return TargetObs(found=found, uv=jnp.stack([uc, vc]).astype(jnp.float32), d=d.astype(jnp.float32),
                     wh=wh.astype(jnp.float32), phi=phi.astype(jnp.float32),
                     theta=jnp.asarray(theta, jnp.float32), mask=mask)


def target_from_segmentation(rgb, depth, seg, target_geom: int, camera: CameraParams, min_px: int = 3,
                             fit_theta: bool = True) -> TargetObs:
    """The seam's default: mask = (seg == target_geom); ``rgb`` is unused (same signature as a colour
    detector)."""
    del rgb
    return target_from_mask(jnp.asarray(seg) == target_geom, depth, camera, min_px, fit_theta)


def segmentation_perception(target_geom: int, camera: CameraParams, min_px: int = 3, fit_theta: bool = True):
    """A perception function (rgb, depth, seg) -> TargetObs for the rollout."""
    return functools.partial(target_from_segmentation, target_geom=int(target_geom), camera=camera,
                             min_px=int(min_px), fit_theta=bool(fit_theta))


def detection_noise(target: TargetObs, key, sensor: Sensor) -> TargetObs:
    """uv jitter N(0, uv_noise_px^2) and a miss with probability miss_p (module docstring)."""
    k_uv, k_miss = jax.random.split(key)
    uv = target.uv + sensor.uv_noise_px * jax.random.normal(k_uv, (2,), jnp.float32)
    missed = jax.random.uniform(k_miss) < sensor.miss_p
    return replace(target, uv=uv, found=jnp.asarray(target.found, bool) & ~missed)
