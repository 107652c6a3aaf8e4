"""Obstacle memory: the points the wrist camera saw, kept in B0 where it cannot see them now.

The DS325 sees nothing nearer than d_min (0.15 m), so an obstacle the gripper comes close to turns
into invalid pixels; once the target is held the camera is blocked altogether. The memory keeps one
point per cell of a MEM_GRID over the image, in B0 (where static obstacles stay put while the base
stands; the base's commanded motion shifts them):

- **Candidates.** Each cell offers its obstacle pixel (valid depth, not the target's mask, found or not)
  of least depth (the first in row-major order within the cell on a tie), back-projected and moved into
  B0 by the camera pose.
- **Update** (perception live, i.e. not GRASPED). A slot's old point is *contradicted* when it lies in
  front of the camera beyond d_min, inside the image, and the pixel it projects to (rounded to the
  nearest) is valid and deeper than it by more than MEM_TOL (free space is seen where it was): it is
  dropped. A slot keeps its old point only when that point is not contradicted, is at most
  ``mem_hold_s`` old and the cell has no candidate or one deeper (camera z) than the point by more than
  MEM_TOL (the old point is hidden nearer than anything the cell shows); otherwise the candidate
  replaces it (when the cell has one; else the slot empties: an empty slot's p, t and sup mean nothing).
- **Hidden points** are those the current frame cannot show: nearer than d_min along the optical
  axis, outside the image, or projecting to an invalid pixel. The repulsion and the corridor test add
  them to what the image shows; in GRASPED (no image) every remembered point counts.
- A slot also records whether its point belonged to the support surface (``corridor.support_mask``),
  which the corridor test leaves out, as it does for pixels.

Fixed shapes (K = cells), no Python branching on traced values; vmappable.
"""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp
import numpy as np

from ariojax.camera import in_depth_range
from ariojax.jmath import first_min
from ariojax.params import CameraParams, PlannerParams, pytree_dataclass
from ariojax.planner.corridor import SUPPORT_TOL

MEM_GRID = (6, 8)     # cells down, across: K = 48 remembered points
MEM_TOL = 0.03        # m, a remembered point is contradicted when its pixel sees this much deeper


@pytree_dataclass
class ObstacleMemory:
    """Remembered obstacle points: p (K, 3) in B0; t (K,) time seen, s; ok (K,) bool; sup (K,) bool
    (the point was on the support surface)."""

    p: Any
    t: Any
    ok: Any
    sup: Any


def empty_memory() -> ObstacleMemory:
    """No remembered point."""
    k = MEM_GRID[0] * MEM_GRID[1]
    return ObstacleMemory(p=jnp.zeros((k, 3), jnp.float32), t=jnp.zeros(k, jnp.float32),
                          ok=jnp.zeros(k, bool), sup=jnp.zeros(k, bool))


def _cells(camera: CameraParams) -> tuple[int, int]:
    """(cell rows, cell columns) in pixels (static; the last cells may be partly outside the image)."""
    return -(-int(camera.height) // MEM_GRID[0]), -(-int(camera.width) // MEM_GRID[1])


def candidates(depth, obstacle, camera: CameraParams):
    """Per cell the obstacle pixel nearest to the camera: (points (K, 3) camera frame, ok (K,))."""
    ch, cw = _cells(camera)
    gh, gw = MEM_GRID
    h, w = int(camera.height), int(camera.width)
    pad = ((0, gh * ch - h), (0, gw * cw - w))
    d = jnp.pad(jnp.where(obstacle, jnp.asarray(depth, jnp.float32), jnp.inf), pad, constant_values=jnp.inf)
    # per cell the first pixel (row-major inside the cell) at the cell's minimum
    cells = d.reshape(gh, ch, gw, cw)
    z, j = first_min(cells, axis=(1, 3))
    z, j = z.reshape(-1), j.reshape(-1)
    ok = jnp.isfinite(z)
    cell = jnp.arange(gh * gw)
    v = (cell // gw) * ch + j // cw
    u = (cell % gw) * cw + j % cw
    zs = jnp.where(ok, z, 0.0)
    pts = jnp.stack([(u - camera.cx) * zs / camera.fx, (v - camera.cy) * zs / camera.fy, zs], axis=-1)
    return pts.astype(jnp.float32), ok


def to_camera(mem: ObstacleMemory, r_wrist, p_cam) -> jnp.ndarray:
    """The remembered points in the camera frame (K, 3)."""
    return (mem.p - jnp.asarray(p_cam, jnp.float32)) @ jnp.asarray(r_wrist, jnp.float32)


def _look_up(pts_cam, depth, camera: CameraParams):
    """(in front beyond d_min and inside the image (K,), the depth at the projected pixel (K,))."""
    z = pts_cam[:, 2]
    front = z >= camera.d_min
    zs = jnp.where(front, z, 1.0)
    u = jnp.round(camera.fx * pts_cam[:, 0] / zs + camera.cx)
    v = jnp.round(camera.fy * pts_cam[:, 1] / zs + camera.cy)
    inside = front & (u >= 0) & (u <= camera.width - 1) & (v >= 0) & (v <= camera.height - 1)
    ui = jnp.clip(u, 0, camera.width - 1).astype(jnp.int32)
    vi = jnp.clip(v, 0, camera.height - 1).astype(jnp.int32)
    return inside, jnp.asarray(depth, jnp.float32)[vi, ui]


def hidden(mem: ObstacleMemory, pts_cam, depth, camera: CameraParams) -> jnp.ndarray:
    """(K,) bool: remembered points the current frame cannot show (module docstring)."""
    inside, d_pix = _look_up(pts_cam, depth, camera)
    return mem.ok & ~(inside & in_depth_range(d_pix, camera))


def update(mem: ObstacleMemory, depth, obstacle, support_z, r_wrist, p_cam, t, live, base_shift,
           params: PlannerParams, camera: CameraParams) -> ObstacleMemory:
    """The memory after one frame (module docstring); ``support_z`` () the support height in B0 (+inf or
    below everything when there is none: a point at or below it + SUPPORT_TOL is support); ``live`` ()
    bool: the frame is used (else the memory is only shifted by ``base_shift`` (3,), the base's commanded
    motion in B0)."""
    r = jnp.asarray(r_wrist, jnp.float32)
    p_cam = jnp.asarray(p_cam, jnp.float32)
    shifted = ObstacleMemory(p=mem.p - base_shift, t=mem.t, ok=mem.ok, sup=mem.sup)
    old_cam = to_camera(shifted, r, p_cam)
    inside, d_pix = _look_up(old_cam, depth, camera)
    contradicted = inside & in_depth_range(d_pix, camera) & (d_pix > old_cam[:, 2] + MEM_TOL)
    cand, c_ok = candidates(depth, obstacle, camera)
    keep = (shifted.ok & ~contradicted & (t - shifted.t <= params.mem_hold_s)
            & (~c_ok | (cand[:, 2] > old_cam[:, 2] + MEM_TOL)))
    c_b0 = p_cam + cand @ r.T
    c_sup = c_ok & (c_b0[:, 2] <= support_z + SUPPORT_TOL)
    new = ObstacleMemory(p=jnp.where(keep[:, None], shifted.p, c_b0), t=jnp.where(keep, shifted.t, t),
                         ok=keep | c_ok, sup=jnp.where(keep, shifted.sup, c_sup))
    on = jnp.asarray(live, bool) & (params.mem_on > 0.5)
    off = ObstacleMemory(p=shifted.p, t=shifted.t, ok=shifted.ok & (params.mem_on > 0.5), sup=shifted.sup)
    return ObstacleMemory(p=jnp.where(on, new.p, off.p), t=jnp.where(on, new.t, off.t),
                          ok=jnp.where(on, new.ok, off.ok), sup=jnp.where(on, new.sup, off.sup))


def memory_grid_size() -> int:
    """K, the number of remembered points."""
    return int(np.prod(MEM_GRID))
