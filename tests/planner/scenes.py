"""Synthetic depth scenes for the planner tests: axis-aligned boxes in B0 ray-cast from the wrist camera.

A scene is a list of boxes (lo (3,), hi (3,) corners in B0); the first box of ``target`` index is the
target. ``render`` gives the depth image (z along the optical axis, 0 where a ray hits nothing or hits
beyond d_max) and the target's mask; ``observe`` wraps it into an ``Observation`` with a perceived target
(centre, median depth, box size, upright in-plane angle). Plain NumPy, 80x60 in a few milliseconds.
"""

from __future__ import annotations

import numpy as np

from ariojax.params import CameraParams, PlannerParams, paper_params
from ariojax.planner.types import Observation, TargetObs
from ariojax.reference.step import forward_kinematics

# the two parameter sets every equivalence test runs: the paper's readings and the shipped planner
PARAM_SETS = {"paper": paper_params(), "default": PlannerParams()}


def table(z_top=0.70, x=(0.3, 1.3), y=(-0.6, 0.6), thick=0.03):
    """A table top (box) whose upper face is at height z_top."""
    return (np.array([x[0], y[0], z_top - thick]), np.array([x[1], y[1], z_top]))


def box(centre, size):
    """A box of the given centre and size (3,) each, B0."""
    c, s = np.asarray(centre, float), np.asarray(size, float)
    return (c - s / 2, c + s / 2)


def render(boxes, p_cam, r_cam, camera: CameraParams, target: int | None = 0):
    """(depth (H, W) float32 m, target mask (H, W) bool) of the boxes seen from the camera pose."""
    h, w = int(camera.height), int(camera.width)
    v, u = np.mgrid[0:h, 0:w].astype(float)
    rays = np.stack([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, np.ones_like(u)], axis=-1)
    dirs = rays @ np.asarray(r_cam, float).T                  # B0 direction per unit of depth
    best = np.full((h, w), np.inf)
    hit_id = np.full((h, w), -1)
    p = np.asarray(p_cam, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        for k, (lo, hi) in enumerate(boxes):
            t0 = (np.asarray(lo) - p) / dirs
            t1 = (np.asarray(hi) - p) / dirs
            t_near = np.nanmax(np.minimum(t0, t1), axis=-1)
            t_far = np.nanmin(np.maximum(t0, t1), axis=-1)
            ok = (t_far >= t_near) & (t_far > 0)
            t_hit = np.where(t_near > 0, t_near, t_far)
            nearer = ok & (t_hit < best)
            best = np.where(nearer, t_hit, best)
            hit_id = np.where(nearer, k, hit_id)
    depth = np.where(np.isfinite(best) & (best <= camera.d_max), best, 0.0)
    mask = (hit_id == target) if target is not None else np.zeros((h, w), bool)
    return depth.astype(np.float32), mask


def perceive(depth, mask, camera: CameraParams) -> TargetObs:
    """The perceived target of a mask: centroid, median valid depth (0 and not found when none is valid),
    [length, width] of its bounding box in px, upright (phi = pi/2) when taller than wide."""
    rows, cols = np.nonzero(mask)
    if rows.size == 0:
        return TargetObs(found=False, uv=np.array([camera.cx, camera.cy], np.float32), d=np.float32(0.0),
                         wh=np.zeros(2, np.float32), phi=np.float32(0.0), theta=np.float32(0.0), mask=mask)
    d = depth[mask]
    d = d[(d >= camera.d_min) & (d <= camera.d_max)]
    tall = rows.max() - rows.min() + 1
    wide = cols.max() - cols.min() + 1
    return TargetObs(found=bool(d.size), uv=np.array([cols.mean(), rows.mean()], np.float32),
                     d=np.float32(np.median(d) if d.size else 0.0),
                     wh=np.array([max(tall, wide), min(tall, wide)], np.float32),
                     phi=np.float32(np.pi / 2 if tall >= wide else 0.0), theta=np.float32(0.0), mask=mask)


def observe(boxes, q, t, robot, camera: CameraParams, target: int | None = 0, p_ext=None) -> Observation:
    """The Observation of the scene at joint positions q and time t (NumPy leaves)."""
    kin = forward_kinematics(np.asarray(q, float), robot)
    depth, mask = render(boxes, kin.p_cam, kin.r_cam, camera, target)
    return Observation(depth=depth, target=perceive(depth, mask, camera), q=np.asarray(q, np.float32),
                       t=np.float32(t), p_ext=np.zeros(6, np.float32) if p_ext is None else np.asarray(p_ext, np.float32),
                       has_p_ext=np.asarray(p_ext is not None))


def shift(boxes, d_xy):
    """The boxes seen from a base that moved by d_xy (2,) in B0 (they move the other way)."""
    d = np.array([d_xy[0], d_xy[1], 0.0])
    return [(lo - d, hi - d) for lo, hi in boxes]
