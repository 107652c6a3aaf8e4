"""The target's depth d and surface tilt theta from a depth image and its mask (Sec. III-A, eq 1's T).

- ``d``: the median of the valid depths over the mask, the mean of the two middle values for an
  even count (``np.median``), by exact selection (:func:`masked_kth`, no sort).
- ``theta``: least-squares plane ``z = a x + b y + c`` through the camera-frame points of the mask's
  interior (3x3 erosion, outside the image counting as background) with valid depth; its camera-facing
  normal is ``n = (a, b, -1)`` and ``theta = atan2(-n_x, -n_z) = -atan(a)``, the right-handed rotation
  of the surface about the optical y axis, clipped to +-THETA_MAX; 0 with fewer than PLANE_MIN_PX
  points or points nearly collinear in x-y (``det C_xy <= PLANE_COND_EPS tr(C_xy)^2``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ariojax.camera import backproject, pixel_grid
from ariojax.params import CameraParams

PLANE_MIN_PX = 6          # fewest interior depth pixels for the plane fit of theta
PLANE_COND_EPS = 1e-3     # det(C_xy) / tr(C_xy)^2 at or below this: points nearly collinear -> theta 0
THETA_MAX = 1.05          # |theta| clip, rad (about 60 degrees)


def _order_key(x) -> jnp.ndarray:
    """float32 -> int32 with the same order (sign-magnitude bits folded for negatives)."""
    b = jax.lax.bitcast_convert_type(x.astype(jnp.float32), jnp.int32)
    return jnp.where(b < 0, b ^ jnp.int32(0x7FFFFFFF), b)


def masked_kth(x, mask, k) -> jnp.ndarray:
    """The k-th smallest (0-based, k (m,) int32) finite value of x over mask -> (m,) float32, exactly.

    Bisection over the order-preserving integer keys of float32 (32 fixed steps of a masked count):
    O(32 N) and no sort, which XLA runs slowly on CPU. Requires 0 <= k < count(mask).
    """
    key = _order_key(jnp.asarray(x)).ravel()
    m = jnp.asarray(mask).ravel()
    lo = jnp.full(k.shape, jnp.iinfo(jnp.int32).min, jnp.int32)   # count(key <= lo) <= k
    hi = jnp.full(k.shape, jnp.iinfo(jnp.int32).max, jnp.int32)   # count(key <= hi) > k

    def step(_, lohi):
        lo, hi = lohi
        mid = (lo >> 1) + (hi >> 1) + (lo & hi & 1)
        c = jnp.sum(m[None, :] & (key[None, :] <= mid[:, None]), axis=1)
        above = c > k
        return jnp.where(above, lo, mid), jnp.where(above, mid, hi)

    _, hi = jax.lax.fori_loop(0, 32, step, (lo, hi))
    b = jnp.where(hi < 0, hi ^ jnp.int32(0x7FFFFFFF), hi)
    return jax.lax.bitcast_convert_type(b, jnp.float32)


def masked_median(x, mask) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Median of x over ``mask`` (any shape; x finite there) -> (median (), count () int32); (0, 0) when empty."""
    mask = jnp.asarray(mask, bool)
    n = jnp.sum(mask).astype(jnp.int32)
    ns = jnp.maximum(n, 1)
    mid = masked_kth(jnp.where(mask, x, 0.0), mask, jnp.stack([(ns - 1) // 2, ns // 2]))
    med = 0.5 * mid[0] + 0.5 * mid[1]
    return jnp.where(n > 0, med, 0.0).astype(jnp.float32), n


def erode_mask(mask) -> jnp.ndarray:
    """3x3 binary erosion (outside the image counts as background), (H, W) bool -> (H, W) bool."""
    mask = jnp.asarray(mask, bool)
    p = jnp.pad(mask, 1, constant_values=False)
    h, w = mask.shape
    out = mask
    for dv in range(3):
        for du in range(3):
            out = out & p[dv:dv + h, du:du + w]
    return out


def plane_tilt(depth, mask, camera: CameraParams) -> jnp.ndarray:
    """theta () of the LSQ plane through ``mask``'s points (module docstring); ``mask`` (H, W) selects
    valid depths (the caller erodes it)."""
    mask = jnp.asarray(mask, bool)
    pts = backproject(*pixel_grid(camera), jnp.where(mask, depth, 0.0), camera)
    w = mask.astype(jnp.float32)
    n = jnp.sum(w)
    mean = jnp.sum(pts * w[..., None], axis=(0, 1)) / jnp.where(n > 0, n, 1.0)
    q = (pts - mean) * w[..., None]
    x, y, z = q[..., 0], q[..., 1], q[..., 2]
    cxx, cxy, cyy = jnp.sum(x * x), jnp.sum(x * y), jnp.sum(y * y)
    cxz, cyz = jnp.sum(x * z), jnp.sum(y * z)
    det = cxx * cyy - cxy * cxy
    tr = cxx + cyy
    ok = (n >= PLANE_MIN_PX) & (det > PLANE_COND_EPS * tr * tr) & (tr > 0)
    a = (cyy * cxz - cxy * cyz) / jnp.where(ok, det, 1.0)
    return jnp.where(ok, jnp.clip(jnp.arctan2(-a, 1.0), -THETA_MAX, THETA_MAX), 0.0).astype(jnp.float32)

