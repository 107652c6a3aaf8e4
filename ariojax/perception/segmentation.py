"""The simulator's detector: the rendered segmentation's target pixels -> ``TargetObs``.

A perception function maps one rendered frame ``(rgb (H, W, 3) uint8, depth (H, W) m, seg (H, W)
int32) -> TargetObs`` (``sim.rollout.make_rollout(..., perceive=)``); the default takes the target
geom's pixels as the mask (ground truth) and measures it as every detector does
(``target.target_from_mask``); the colour detector (``color.detect_target``) fits the same seam.
"""

from __future__ import annotations

import functools

import jax.numpy as jnp

from ariojax.params import CameraParams
from ariojax.perception.target import target_from_mask
from ariojax.planner.types import TargetObs


def target_from_segmentation(rgb, depth, seg, target_geom: int, camera: CameraParams, min_px: int = 3,
                             fit_theta: bool = True) -> TargetObs:
    """mask = (seg == target_geom), at least ``min_px`` pixels for a found target; ``rgb`` is unused
    (the colour detector's signature)."""
    del rgb
    return target_from_mask(jnp.asarray(seg) == target_geom, depth, camera, min_px, fit_theta=fit_theta)


def segmentation_perception(target_geom: int, camera: CameraParams, min_px: int = 3, fit_theta: bool = True):
    """A perception function (rgb, depth, seg) -> TargetObs for the rollout."""
    return functools.partial(target_from_segmentation, target_geom=int(target_geom), camera=camera,
                             min_px=int(min_px), fit_theta=bool(fit_theta))
