"""The batched colour detector in pure JAX: HSV range test -> target mask -> ``TargetObs`` (Sec. III-A, V).

HSV in OpenCV's 8-bit units: H in [0, 180) (degrees / 2), S and V in [0, 255]; a range with
``h_lo > h_hi`` wraps through 0 (red). Every in-range pixel is the target (scenes carry one
target-coloured object; the tracker's CamShift window separates several). Jittable and vmappable over
batch axes of the images, of :class:`ColorRange`, of CameraParams leaves and of ``ReachCheck``.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from ariojax.kinematics import ReachCheck
from ariojax.params import CameraParams, leaf, pytree_dataclass
from ariojax.perception.target import target_from_mask
from ariojax.planner.types import TargetObs


@pytree_dataclass
class ColorRange:
    """Target colour as an HSV box in OpenCV 8-bit units (H wraps through 0 when h_lo > h_hi)."""

    h_lo: float = leaf(170.0, 0.0, 180.0, "lowest hue, OpenCV units (deg / 2)")
    h_hi: float = leaf(10.0, 0.0, 180.0, "highest hue (h_hi < h_lo: the range wraps through 0)")
    s_lo: float = leaf(100.0, 0.0, 255.0, "lowest saturation")
    s_hi: float = leaf(255.0, 0.0, 255.0, "highest saturation")
    v_lo: float = leaf(50.0, 0.0, 255.0, "lowest value")
    v_hi: float = leaf(255.0, 0.0, 255.0, "highest value")


def red_range() -> ColorRange:
    """The default target colour: saturated red (hue 170..10, S >= 100, V >= 50)."""
    return ColorRange()


def _rgb_to_hsv_u8(rgb) -> jnp.ndarray:
    """OpenCV's 8-bit fixed-point RGB -> HSV (``hsv_shift`` 12 division tables), bit-exact."""
    x = rgb.astype(jnp.int32)
    r, g, b = x[..., 0], x[..., 1], x[..., 2]
    v = jnp.max(x, axis=-1)
    diff = v - jnp.min(x, axis=-1)
    i = np.arange(256, dtype=np.float64)
    with np.errstate(divide="ignore"):
        sdiv = np.where(i > 0, np.round((255 << 12) / i), 0).astype(np.int32)
        hdiv = np.where(i > 0, np.round((180 << 12) / (6.0 * i)), 0).astype(np.int32)
    s = jnp.right_shift(diff * jnp.asarray(sdiv)[v] + (1 << 11), 12)
    h = jnp.where(v == r, g - b, jnp.where(v == g, b - r + 2 * diff, r - g + 4 * diff))
    h = jnp.right_shift(h * jnp.asarray(hdiv)[diff] + (1 << 11), 12)
    h = jnp.where(h < 0, h + 180, h)
    return jnp.stack([h, s, v], axis=-1).astype(jnp.float32)


def rgb_to_hsv(rgb) -> jnp.ndarray:
    """(..., 3) RGB (uint8, or float in [0, 1]) -> (..., 3) float32 HSV in OpenCV 8-bit units.

    uint8 input: bit-exact ``cv2.cvtColor(..., COLOR_RGB2HSV)`` (its fixed-point arithmetic).
    Float input: the same quantities unrounded (V = 255 max, S = 255 (max - min) / max, H = deg / 2).
    """
    rgb = jnp.asarray(rgb)
    if rgb.dtype == jnp.uint8:
        return _rgb_to_hsv_u8(rgb)
    x = rgb.astype(jnp.float32) * 255.0
    r, g, b = x[..., 0], x[..., 1], x[..., 2]
    v = jnp.max(x, axis=-1)
    c = v - jnp.min(x, axis=-1)
    s = jnp.where(v > 0, 255.0 * c / jnp.where(v > 0, v, 1.0), 0.0)
    cs = jnp.where(c > 0, c, 1.0)
    h = jnp.where(v == r, 60.0 * (g - b) / cs,
                  jnp.where(v == g, 120.0 + 60.0 * (b - r) / cs, 240.0 + 60.0 * (r - g) / cs))
    h = jnp.where(c > 0, h, 0.0)
    h = jnp.mod(jnp.where(h < 0, h + 360.0, h) / 2.0, 180.0)
    return jnp.stack([h, s, v], axis=-1)


def in_color_range(hsv, color: ColorRange) -> jnp.ndarray:
    """(..., 3) HSV -> (...) bool: inside the (hue-wrapping) HSV box."""
    h, s, v = hsv[..., 0], hsv[..., 1], hsv[..., 2]
    in_h = jnp.where(color.h_lo <= color.h_hi, (h >= color.h_lo) & (h <= color.h_hi),
                     (h >= color.h_lo) | (h <= color.h_hi))
    return in_h & (s >= color.s_lo) & (s <= color.s_hi) & (v >= color.v_lo) & (v <= color.v_hi)


def _check_shapes(rgb, depth, camera: CameraParams) -> None:
    """Trace-time shape/dtype checks (static information only)."""
    if depth.shape != (camera.height, camera.width):
        raise ValueError(f"depth: expected shape {(camera.height, camera.width)}, got {depth.shape}")
    if not jnp.issubdtype(depth.dtype, jnp.floating):
        raise ValueError(f"depth: expected float metres, got dtype {depth.dtype}")
    if rgb.ndim != 3 or rgb.shape[-1] != 3:
        raise ValueError(f"rgb: expected shape (H, W, 3), got {rgb.shape}")
    if not (rgb.dtype == jnp.uint8 or jnp.issubdtype(rgb.dtype, jnp.floating)):
        raise ValueError(f"rgb: expected uint8 or float in [0, 1], got dtype {rgb.dtype}")


def detect_target(rgb, depth, color: ColorRange, camera: CameraParams, min_area_px=8.0,
                  reach: ReachCheck | None = None) -> TargetObs:
    """rgb (Hc, Wc, 3) or (H, W, 3), depth (H, W) m -> TargetObs of the in-range pixels
    (``target.target_from_mask``)."""
    rgb, depth = jnp.asarray(rgb), jnp.asarray(depth)
    _check_shapes(rgb, depth, camera)
    return target_from_mask(in_color_range(rgb_to_hsv(rgb), color), depth, camera, min_area_px, reach)
