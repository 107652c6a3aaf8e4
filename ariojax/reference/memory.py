"""NumPy reference of the obstacle memory (the points the wrist camera can no longer show), float64.

Written from the module docstring of :mod:`ariojax.planner.memory` (not from its code): one slot per
cell of a MEM_GRID over the image, a loop over the slots with the keep / replace / drop rule spelled out.
The memory is the dataclass :class:`ObstacleMemory` with the JAX memory's fields (NumPy arrays).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ariojax.params import CameraParams, PlannerParams
from ariojax.reference.corridor import SUPPORT_TOL, valid

MEM_GRID = (6, 8)
MEM_TOL = 0.03


@dataclass(frozen=True)
class ObstacleMemory:
    """p (K, 3) points in B0; t (K,) time each was seen, s; ok (K,) bool; sup (K,) bool on the support."""

    p: np.ndarray
    t: np.ndarray
    ok: np.ndarray
    sup: np.ndarray


def empty_memory() -> ObstacleMemory:
    k = MEM_GRID[0] * MEM_GRID[1]
    return ObstacleMemory(p=np.zeros((k, 3)), t=np.zeros(k), ok=np.zeros(k, bool), sup=np.zeros(k, bool))


def cell_size(camera: CameraParams) -> tuple[int, int]:
    """(rows, columns) of pixels per cell: ceil(H / 6), ceil(W / 8)."""
    return -(-int(camera.height) // MEM_GRID[0]), -(-int(camera.width) // MEM_GRID[1])


def candidates(depth, obstacle, camera: CameraParams) -> tuple[np.ndarray, np.ndarray]:
    """Per cell (row-major over the grid) its obstacle pixel of least depth (the first in row-major order
    within the cell on ties), back-projected: (points (K, 3) camera frame, ok (K,))."""
    depth = np.asarray(depth, np.float64)
    obstacle = np.asarray(obstacle, bool)
    ch, cw = cell_size(camera)
    k = MEM_GRID[0] * MEM_GRID[1]
    pts, ok = np.zeros((k, 3)), np.zeros(k, bool)
    for i in range(MEM_GRID[0]):
        for j in range(MEM_GRID[1]):
            block = np.where(obstacle[i * ch:(i + 1) * ch, j * cw:(j + 1) * cw],
                             depth[i * ch:(i + 1) * ch, j * cw:(j + 1) * cw], np.inf)
            if block.size == 0 or not np.isfinite(block).any():
                continue
            r, c = np.unravel_index(int(np.argmin(block)), block.shape)
            z = block[r, c]
            u, v = j * cw + c, i * ch + r
            n = i * MEM_GRID[1] + j
            pts[n] = [(u - float(camera.cx)) * z / float(camera.fx), (v - float(camera.cy)) * z / float(camera.fy), z]
            ok[n] = True
    return pts, ok


def to_camera(mem: ObstacleMemory, r_wrist, p_cam) -> np.ndarray:
    """Remembered points in the camera frame (K, 3): R_wrist^T (p - p_cam)."""
    return (np.asarray(mem.p, np.float64) - np.asarray(p_cam, np.float64)) @ np.asarray(r_wrist, np.float64)


def look_up(pts_cam, depth, camera: CameraParams) -> tuple[np.ndarray, np.ndarray]:
    """(seen (K,): in front at depth >= d_min and projecting (rounded, half to even) into the image,
    depth (K,) at that pixel (NaN where not seen))."""
    depth = np.asarray(depth, np.float64)
    pts = np.asarray(pts_cam, np.float64)
    seen = np.zeros(pts.shape[0], bool)
    d_pix = np.full(pts.shape[0], np.nan)
    for n, (x, y, z) in enumerate(pts):
        if not z >= float(camera.d_min):
            continue
        u = np.round(float(camera.fx) * x / z + float(camera.cx))
        v = np.round(float(camera.fy) * y / z + float(camera.cy))
        if 0 <= u <= int(camera.width) - 1 and 0 <= v <= int(camera.height) - 1:
            seen[n] = True
            d_pix[n] = depth[int(v), int(u)]
    return seen, d_pix


def hidden(mem: ObstacleMemory, pts_cam, depth, camera: CameraParams) -> np.ndarray:
    """(K,) bool: remembered points the frame cannot show (nearer than d_min, outside the image, or an
    invalid pixel where they project)."""
    seen, d_pix = look_up(pts_cam, depth, camera)
    return np.asarray(mem.ok, bool) & ~(seen & valid(d_pix, camera))


def update(mem: ObstacleMemory, depth, obstacle, support_z, r_wrist, p_cam, t, live, base_shift,
           params: PlannerParams, camera: CameraParams) -> ObstacleMemory:
    """The memory after one frame: shifted by the base's motion, then (live and mem_on) slot by slot: the old
    point stays when it is not contradicted (its pixel valid and deeper by MEM_TOL), not older than
    mem_hold_s, and the cell offers no candidate or one deeper than it by MEM_TOL; otherwise the cell's
    candidate (seen now, on the support when at most support_z + SUPPORT_TOL high) or nothing. Not live:
    only shifted; mem_on = 0: empty."""
    r = np.asarray(r_wrist, np.float64)
    p_cam = np.asarray(p_cam, np.float64)
    p = np.asarray(mem.p, np.float64) - np.asarray(base_shift, np.float64)
    t_old, ok, sup = np.asarray(mem.t, np.float64).copy(), np.asarray(mem.ok, bool).copy(), np.asarray(mem.sup, bool)
    if float(params.mem_on) <= 0.5:
        return ObstacleMemory(p=p, t=t_old, ok=np.zeros_like(ok), sup=sup.copy())
    if not live:
        return ObstacleMemory(p=p, t=t_old, ok=ok, sup=sup.copy())
    old_cam = (p - p_cam) @ r
    seen, d_pix = look_up(old_cam, depth, camera)
    cand, c_ok = candidates(depth, obstacle, camera)
    out_p, out_t, out_ok, out_sup = p.copy(), t_old.copy(), np.zeros_like(ok), np.zeros_like(sup)
    for n in range(p.shape[0]):
        contradicted = seen[n] and bool(valid(d_pix[n], camera)) and d_pix[n] > old_cam[n, 2] + MEM_TOL
        keep = (ok[n] and not contradicted and float(t) - t_old[n] <= float(params.mem_hold_s)
                and (not c_ok[n] or cand[n, 2] > old_cam[n, 2] + MEM_TOL))
        if keep:
            out_ok[n], out_sup[n] = True, sup[n]
        elif c_ok[n]:
            out_p[n] = p_cam + r @ cand[n]
            out_t[n], out_ok[n] = float(t), True
            out_sup[n] = out_p[n, 2] <= float(support_z) + SUPPORT_TOL
    return ObstacleMemory(p=out_p, t=out_t, ok=out_ok, sup=out_sup)
