"""A target mask and the depth image -> ``TargetObs``: the one measurement every detector ends in.

The mask is the detector's: the colour path's HSV range test, the CamShift region of the tracker, or
the simulator's segmentation. It is at the colour image's resolution, or at the depth image's (H, W),
which is then taken as registered to the depth pixels (the simulator shoots colour through the depth
rays). Colour pixel (u_c, v_c) registers to depth pixel ``((u_c - off_u) / s, (v_c - off_v) / s)``
(``camera.color_to_depth_uv``, pixel centres at integer coordinates); the depth-resolution mask samples
the colour mask at each depth pixel's registered point (nearest colour pixel, ties rounded up).

- ``uv``, ``wh``, ``phi``: the mask's area moments (:mod:`~ariojax.perception.moments`), in depth pixels.
- ``d``, ``theta``: over the depth-resolution mask's valid depths (:mod:`~ariojax.perception.depth`).
- ``found``: an area of at least ``min_area_px`` depth pixels, a valid depth and, with a
  ``kinematics.ReachCheck``, the target point within the arm's reach (the paper: no inverse-kinematics
  solution -> the target "does not exist").
- in view (area >= ``min_area_px``) but not found for want of depth or reach: every field as measured
  (``d`` 0 without a valid depth), so the planner still sees where the mask is; not in view: ``uv`` the
  principal point, ``d``, ``wh``, ``phi``, ``theta`` 0 and the mask empty.
"""

from __future__ import annotations

import jax.numpy as jnp

from ariojax.camera import backproject, color_to_depth_uv, pixel_grid, valid_depth_mask
from ariojax.kinematics import ReachCheck, in_reach
from ariojax.params import CameraParams
from ariojax.perception.depth import erode_mask, masked_median, plane_tilt
from ariojax.perception.moments import ellipse_from_moments, mask_moments
from ariojax.planner.types import TargetObs


def color_mask_to_depth(mask_c, camera: CameraParams) -> jnp.ndarray:
    """(Hc, Wc) colour-image mask -> (H, W) depth-image mask: nearest registered colour pixel."""
    mask_c = jnp.asarray(mask_c, bool)
    hc, wc = mask_c.shape
    u, v = pixel_grid(camera)
    iu = jnp.floor(u * camera.color_scale + camera.color_offset_u + 0.5).astype(jnp.int32)
    iv = jnp.floor(v * camera.color_scale + camera.color_offset_v + 0.5).astype(jnp.int32)
    inside = (iu >= 0) & (iu < wc) & (iv >= 0) & (iv < hc)
    return inside & mask_c[jnp.clip(iv, 0, hc - 1), jnp.clip(iu, 0, wc - 1)]


def mask_blob(mask, camera: CameraParams):
    """(area (), uv (2,), wh (2,), phi (), depth mask (H, W)) of a colour- or depth-resolution mask, in depth pixels."""
    mask = jnp.asarray(mask, bool)
    m = mask_moments(mask)
    centre, wh, phi = ellipse_from_moments(*m)
    if mask.shape == (camera.height, camera.width):
        return m[0], centre, wh, phi, mask
    s = camera.color_scale
    uv = jnp.stack(color_to_depth_uv(centre[0], centre[1], camera))
    return m[0] / (s * s), uv, wh / s, phi, color_mask_to_depth(mask, camera)


def target_from_mask(mask, depth, camera: CameraParams, min_area_px=8.0, reach: ReachCheck | None = None,
                     fit_theta: bool = True) -> TargetObs:
    """mask (Hc, Wc) or (H, W) bool, depth (H, W) m -> TargetObs (module docstring); ``fit_theta`` (static)
    False gives theta 0 without the plane fit."""
    depth = jnp.asarray(depth)
    area, uv, wh, phi, dmask = mask_blob(mask, camera)
    valid = valid_depth_mask(depth, camera)
    depth0 = jnp.where(valid, depth, 0.0).astype(jnp.float32)
    d, n_d = masked_median(depth0, dmask & valid)
    theta = plane_tilt(depth0, erode_mask(dmask) & valid, camera) if fit_theta else jnp.float32(0.0)
    in_view = area >= min_area_px
    found = in_view & (n_d > 0)
    if reach is not None:
        found = found & in_reach(backproject(uv[0], uv[1], d, camera), reach)
    zero = jnp.float32(0.0)
    return TargetObs(found=found,
                     uv=jnp.where(in_view, uv, jnp.stack([camera.cx, camera.cy])).astype(jnp.float32),
                     d=jnp.where(in_view, d, zero).astype(jnp.float32),
                     wh=jnp.where(in_view, wh, zero).astype(jnp.float32),
                     phi=jnp.where(in_view, phi, zero).astype(jnp.float32),
                     theta=jnp.where(in_view, theta, zero).astype(jnp.float32),
                     mask=dmask & in_view)
