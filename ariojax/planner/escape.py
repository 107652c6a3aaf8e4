"""Sec. III-C: the local-minimum test, the gap analysis (area moments) and the Table I escape action.

Reading (docs/architecture.md, "Reading the paper", local minimum and escape):

- **Local minimum** is suspected when the target is found, at least ``lm_min_px`` obstacle pixels
  of C \\ T lie in front of the target (depth < target depth - ``depth_margin``), V_repf (taken into
  the camera frame) points within ``lm_angle`` of the camera's -z, and V_repf opposes the
  translation of V_attf (negative dot product).
- **Obstacle pixels** for the gap analysis: valid depth < target depth - ``depth_margin``, outside
  the target mask. ``escape`` analyses every ``corridor_stride``-th pixel in each direction (the
  corridor's grid: 160x120 of a 320x240 image), with the camera of that image (``camera.strided``).
  The **window** is the axis-aligned box of half size ``gap_window * W`` pixels
  centred at the target's pixel centre.
- **Gap candidates**: free (non-obstacle) pixels of the window that lie *between* obstacle pixels of
  the window: an obstacle pixel of the window to the left and to the right in the same row, or above
  and below in the same column. This implies "inside the obstacles' bounding box"
  and additionally keeps the free corners of that box out when the obstacles are rotated bars of
  finite length (the corners would otherwise join the gap between the bars into one region).
- **Connected components** (4-connectivity) by label propagation on parent pointers with hooking
  and pointer jumping (FastSV, :func:`connected_components`); it stops when nothing changes or
  after ``cc_iters`` iterations (static bound; ``lax.while_loop``). For speed the labelling runs on
  a coarse grid of ``block x block`` pixel cells (``block = max(1, W // params.cc_grid)`` of the analysed
  image: 8 at 320x240, 4 at 160x120 (``escape`` on a 320x240 frame), 2 at 80x60 with the default
  cc_grid = 40): a cell is free when all its
  pixels are candidates (obstacles are ``or``-pooled). Moments are then summed over the
  *full-resolution* candidate pixels: a cell's pixels take the cell's label, or, for a partly
  blocked cell, the smallest label among its 3x3 neighbour cells, so the moments are the exact
  pixel moments of the gap whenever every gap pixel lies within one cell of a free cell.
  Consequences at ``block > 1``: a gap narrower than about 2.5 blocks (20 px at 320x240, i.e.
  2.4 cm at 0.25 m, far below any gripper width) has no free cell and is not seen; two gaps
  separated by an obstacle wall thinner than a block can exchange the pixels of the cells that
  straddle the wall. At ``block = 1`` the labelling is exact. The tests compare the orientation and
  width with the full-resolution OpenCV reference on rotated two-bar gaps at 320x240 (block 8) and
  160x120 (block 4).
- **Moments** of the largest component (area m00): m00, m10, m01 and the central mu20, mu11, mu02
  in pixel coordinates (u right = column, v down = row, pixel centres at integers, as OpenCV). The
  paper computes them from the contour by Green's formula; the area sums of the filled region are
  the same quantity. ``phi_gap = 0.5 atan2(2 mu11, mu20 - mu02)`` (the major axis' angle from +u
  toward +v = a rotation about the optical +z axis), ``w_px = sqrt(12 lambda_min / m00)`` (exact
  for a rectangle), ``w_gap = w_px * z_obs / sqrt(fx fy)`` with ``z_obs`` the mean depth of the
  window's obstacle pixels.
- **Table I**: ROTATE when a gap is found and ``w_gap > gripper_width + gap_margin``:
  ``V_p = [0, 0, 0, R_wrist [0, 0, phi_gap] / dt_plan]`` with the rotation clipped to
  ``omega_max`` (eq 7). Otherwise UP, LEFT or RIGHT from the distances of E's projection to the
  window's obstacle pixels' top row, left column and right column, in metres at ``z_obs``
  (``d_top = (v_E - v_min) z_obs / fy``, ``d_left = (u_E - u_min) z_obs / fx``,
  ``d_right = (u_max - u_E) z_obs / fx``, each >= 0): UP if ``d_top < d_e`` or both side distances
  exceed ``d_side``, else the nearer side (LEFT on a tie); never down. Camera-frame displacement
  UP = (0, -d_top, 0) (optical y points down), LEFT = (-d_left, 0, 0), RIGHT = (d_right, 0, 0),
  rotated into B0 by R_wrist, divided by dt_plan and clipped to v_max: ``V_p = [v, 0, 0, 0]``
  (eq 8). No obstacle pixel in the window gives zero distances (UP by zero).

``lm_test`` = 1 (the shipped planner) changes four readings:

- **Local minimum** = the gripper's corridor to the target (or to the grasp point) is blocked:
  ``corridor.corridor_area`` >= ``lm_min_area``, the support surface's pixels left out, or a remembered
  point the frame cannot show in the corridor of E or of the palm behind it
  (``corridor.points_in_corridor``). The test runs every step.
- **Gap analysis**: the support's pixels are no obstacles; the gap is the region of the labelling cell
  holding the target's centre pixel (the gap it is seen through; a partly blocked cell takes the region
  of its 3 x 3 neighbour cells with the smallest label, so at block = 1 a non-candidate centre pixel takes
  that of its 8 neighbours first in raster order), else the largest; its orientation comes from its walls
  (``wall_gap``: the structure tensor of the obstacle pixels bordering it, robust to a gap the image cuts
  short), w_gap from the region's spread across the walls and l_gap along them (``gap_length_px``).
- **Table I**: ROTATE when the gripper's footprint turned onto the gap fits (w_gap > 2 c_gy, l_gap > 2
  c_gx) and turning changes something (|phi_gap| > ROTATE_MIN); otherwise the shortest step round the
  obstacle, UP (d_top + c_gy) against the nearer side (+ c_gx) (UP on a tie, LEFT on a tie of the sides);
  an obstacle edge in the image's first or last row or column is unseen (EDGE_UNSEEN).
- **Displacements** (``escape_displacement``, by table: ``ESCAPE_DISPLACEMENT``): past the edge by the
  footprint, scaled by ``line_scale`` (d_T - e_z) / (d_T - z_obs) so that E's line to the target clears
  the edge at the obstacle's depth; ``EscapeResult.disp`` carries it (B0) for the decision's escape goal.

Fixed shapes, no Python branching on traced values, never NaN; vmappable over inputs and params.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp

from ariojax.camera import e_depth_space, in_depth_range, sanitize_depth, strided
from ariojax.jmath import clip_norm, safe_norm
from ariojax.planner.corridor import (corridor_area, corridor_stride, points_in_corridor, support_height,
                                     support_mask)
from ariojax.params import CameraParams, PlannerParams, pytree_dataclass
from ariojax.planner.types import EscapeAction, TargetObs

DEPTH_MARGIN = 0.02  # m: a pixel is "in front of the target" when nearer than target depth minus this
EDGE_UNSEEN = 10.0    # m: with lm_test = 1, the distance to an obstacle edge that lies beyond the image
LINE_SCALE_MAX = 3.0  # the largest factor of line_scale
ROTATE_MIN = 0.17    # rad: with lm_test = 1, a gap this close to the jaw axis is not worth a rotation


@pytree_dataclass
class Gap:
    """The largest gap: found () bool; m00, m10, m01, mu20, mu11, mu02 () px moments;
    phi_gap () rad (major axis from +u toward +v); w_px () width in pixels."""

    found: Any
    m00: Any
    m10: Any
    m01: Any
    mu20: Any
    mu11: Any
    mu02: Any
    phi_gap: Any
    w_px: Any


@pytree_dataclass
class EscapeResult:
    """Table I outcome: local_minimum () bool; action () int32 (EscapeAction); v_p (6,) in B0
    (eqs 7, 8: Table I's displacement per dt_plan, not scaled by line_scale); phi_gap () rad; w_gap () m;
    d_top, d_left, d_right () m; gap_found () bool; blocked () bool the corridor to the target is blocked
    (lm_test = 1); z_block () m the camera-frame depth of the nearest blocking pixel or remembered point
    (d_max when none); disp (3,) Table I's translation in B0 (``escape_displacement``) times
    ``line_scale``."""

    local_minimum: Any
    action: Any
    v_p: Any
    phi_gap: Any
    w_gap: Any
    d_top: Any
    d_left: Any
    d_right: Any
    gap_found: Any
    blocked: Any = False
    z_block: Any = 0.0
    disp: Any = None


# ----------------------------------------------------------------------------- small helpers

def _safe_div(a, b) -> jnp.ndarray:
    """a / b, 0 where b == 0."""
    nz = b != 0
    return jnp.where(nz, a / jnp.where(nz, b, 1.0), 0.0)


def cc_block(params: PlannerParams, camera: CameraParams) -> int:
    """Static cell size of the coarse labelling grid: max(1, W // params.cc_grid)."""
    return max(1, int(camera.width) // max(1, int(params.cc_grid)))


# ----------------------------------------------------------------------------- local-minimum test

def _c_inside(d, e_cam, params: PlannerParams, camera: CameraParams) -> jnp.ndarray:
    """(H, W) bool: the pixel's point (Flacco: moved to E's depth if nearer) is in C,
    sum(((o - e)_i / a_i)^2) < 1; separable in u and v (cheaper on XLA CPU than an (H, W, 3) point
    stack). Meaningless on invalid pixels: combine with _valid."""
    e = jnp.asarray(e_cam, jnp.float32)
    inv_ax, inv_ay, inv_az = 1.0 / params.c_ax, 1.0 / params.c_ay, 1.0 / params.c_az
    au = (jnp.arange(camera.width, dtype=jnp.float32) - camera.cx) * (inv_ax / camera.fx)
    av = (jnp.arange(camera.height, dtype=jnp.float32) - camera.cy) * (inv_ay / camera.fy)
    z = jnp.maximum(jnp.where(d > 0, d, 0.0), e[2])
    qx = au[None, :] * z - e[0] * inv_ax
    qy = av[:, None] * z - e[1] * inv_ay
    qz = (z - e[2]) * inv_az
    return qx * qx + qy * qy + qz * qz < 1.0


def in_ellipsoid_c(depth, e_cam, params: PlannerParams, camera: CameraParams) -> jnp.ndarray:
    """Eq (4)'s region (H, W) bool: valid pixels whose point lies in the ellipsoid C around E."""
    d = jnp.asarray(depth, jnp.float32)
    return in_depth_range(d, camera) & _c_inside(d, e_cam, params, camera)


def _count(mask) -> jnp.ndarray:
    """Number of True pixels () float32 (a float sum is the fast reduction on XLA CPU)."""
    return jnp.sum(jnp.where(mask, 1.0, 0.0).astype(jnp.float32))


def front_obstacle_px(depth, target: TargetObs, e_cam, params: PlannerParams,
                      camera: CameraParams, depth_margin: float = DEPTH_MARGIN) -> jnp.ndarray:
    """Number () float32 of pixels of C \\ T nearer than the target (depth < d_T - margin); one pass."""
    d = jnp.asarray(depth, jnp.float32)
    ok = (in_depth_range(d, camera) & (d < jnp.asarray(target.d, jnp.float32) - depth_margin)
          & ~jnp.asarray(target.mask, bool) & _c_inside(d, e_cam, params, camera))
    return _count(ok)


def _local_minimum_test(n_front, target: TargetObs, v_repf_b, v_attf_b, r_wrist, params: PlannerParams):
    """() bool from the front-pixel count and the vectors (see local_minimum)."""
    v_b = jnp.asarray(v_repf_b, jnp.float32)
    v_cam = jnp.asarray(r_wrist, jnp.float32).T @ v_b
    n = safe_norm(v_cam)
    along_minus_z = (n > 1e-9) & (-v_cam[2] > jnp.cos(params.lm_angle) * n)
    opposing = jnp.dot(v_b, jnp.asarray(v_attf_b, jnp.float32)[:3]) < 0
    return jnp.asarray(target.found, bool) & (n_front >= params.lm_min_px) & along_minus_z & opposing


def local_minimum(depth, target: TargetObs, v_repf_b, v_attf_b, r_wrist, e_cam,
                  params: PlannerParams, camera: CameraParams,
                  depth_margin: float = DEPTH_MARGIN) -> jnp.ndarray:
    """Sec. III-C test () bool: target found, behind >= lm_min_px pixels of C, V_repf near -z_cam, opposing V_attf."""
    n_front = front_obstacle_px(depth, target, e_cam, params, camera, depth_margin)
    return _local_minimum_test(n_front, target, v_repf_b, v_attf_b, r_wrist, params)


# ----------------------------------------------------------------------------- gap analysis

def _obstacle(d, valid, target_d, target_mask, depth_margin: float) -> jnp.ndarray:
    """obstacle_mask on an already sanitized depth ``d`` with its ``valid`` mask (all three of one shape)."""
    return valid & (d < jnp.asarray(target_d, jnp.float32) - depth_margin) & ~jnp.asarray(target_mask, bool)


def obstacle_mask(depth, target: TargetObs, camera: CameraParams,
                  depth_margin: float = DEPTH_MARGIN) -> jnp.ndarray:
    """(H, W) bool: valid depth < target depth - margin, outside the target mask."""
    d, valid = sanitize_depth(depth, camera)
    return _obstacle(d, valid, target.d, target.mask, depth_margin)


def gap_window(uv, params: PlannerParams, camera: CameraParams) -> jnp.ndarray:
    """(H, W) bool: |u - u_T| <= h and |v - v_T| <= h, h = gap_window * W pixels."""
    uv = jnp.asarray(uv, jnp.float32)
    half = params.gap_window * camera.width
    cols = jnp.abs(jnp.arange(camera.width, dtype=jnp.float32) - uv[0]) <= half
    rows = jnp.abs(jnp.arange(camera.height, dtype=jnp.float32) - uv[1]) <= half
    return rows[:, None] & cols[None, :]


def _group(n: int) -> int:
    """Largest of 16, 8, 4, 2, 1 dividing n (static)."""
    return next(g for g in (16, 8, 4, 2, 1) if n % g == 0)


def _first_last(m, axis: int):
    """First and last True index of a (H, W) bool along ``axis`` (size L; L and -1 where none).

    Two levels (XLA CPU reduces a bool group-any much faster than an index min over full rows):
    any over groups of g, the first/last group, then the exact index inside that group.
    """
    length = m.shape[axis]
    g = _group(length)
    ng = length // g
    if axis == 1:
        grp = m.reshape(m.shape[0], ng, g)             # (R, ng, g), R = H
        gany = jnp.any(grp, axis=2)                     # (R, ng)
    else:
        cols = m.reshape(ng, g, m.shape[1])            # grouped without transposing the mask
        gany = jnp.any(cols, axis=1).T                  # (R, ng), R = W
        grp = jnp.moveaxis(cols, 2, 0)                  # (R, ng, g)
    gi = jnp.arange(ng, dtype=jnp.int32)[None, :]
    gf = jnp.min(jnp.where(gany, gi, ng), axis=1)
    gl = jnp.max(jnp.where(gany, gi, -1), axis=1)
    k = jnp.arange(g, dtype=jnp.int32)[None, :]
    in_f = jnp.take_along_axis(grp, jnp.clip(gf, 0, ng - 1)[:, None, None], axis=1)[:, 0]
    in_l = jnp.take_along_axis(grp, jnp.clip(gl, 0, ng - 1)[:, None, None], axis=1)[:, 0]
    first = jnp.where(gf < ng, gf * g + jnp.min(jnp.where(in_f, k, g), axis=1), length)
    last = jnp.where(gl >= 0, gl * g + jnp.max(jnp.where(in_l, k, -1), axis=1), -1)
    return first.astype(jnp.int32), last.astype(jnp.int32)


def obstacle_profiles(obstacle, window):
    """Per row the first/last obstacle column (H,) and per column the first/last obstacle row (W,)
    of the window's obstacle pixels; W / -1 (rows) and H / -1 (columns) where there is none."""
    obs = jnp.asarray(obstacle, bool) & jnp.asarray(window, bool)
    row_min, row_max = _first_last(obs, 1)
    col_min, col_max = _first_last(obs, 0)
    return row_min, row_max, col_min, col_max


def gap_candidates(obstacle, window, profiles=None) -> jnp.ndarray:
    """(H, W) bool: free window pixels with window obstacles left and right (row) or above and below
    (column); ``profiles`` = obstacle_profiles(obstacle, window) when already computed."""
    row_min, row_max, col_min, col_max = obstacle_profiles(obstacle, window) if profiles is None else profiles
    h, w = row_min.shape[0], col_min.shape[0]
    col = jnp.arange(w, dtype=jnp.int32)[None, :]
    row = jnp.arange(h, dtype=jnp.int32)[:, None]
    between = (((row_min[:, None] < col) & (col < row_max[:, None]))
               | ((col_min[None, :] < row) & (row < col_max[None, :])))
    return jnp.asarray(window, bool) & ~jnp.asarray(obstacle, bool) & between


def connected_components(mask, cc_iters: int) -> jnp.ndarray:
    """4-connected labels (h, w) int32 of a bool mask: each component's smallest flat index, h*w off the mask.

    FastSV-style (Zhang, Azad, Hu 2020) on parent pointers f: grandparents gp = f[f]; mn = min of
    gp over the pixel and its 4 neighbours; hook f[f[p]] <- min(., mn[p]) (scatter-min), then
    f <- min(f, mn, gp). Labels only decrease and stay inside their component; the fixed point is
    the component minimum. About 10 iterations for strips, random blobs and spirals at 80x60;
    stops early when nothing changes, at the latest after ``cc_iters`` (static) iterations (an
    unconverged component is split into several labels, never merged with another).
    """
    mask = jnp.asarray(mask, bool)
    h, w = mask.shape
    n = h * w
    tail = jnp.full((1,), n, jnp.int32)
    on = jnp.concatenate([mask.reshape(-1), jnp.zeros((1,), bool)])
    f0 = jnp.where(on, jnp.arange(n + 1, dtype=jnp.int32), n)

    def neighbour_min(g):
        g2 = g[:n].reshape(h, w)
        p = jnp.pad(g2, 1, constant_values=n)
        m = jnp.minimum(jnp.minimum(p[:-2, 1:-1], p[2:, 1:-1]), jnp.minimum(p[1:-1, :-2], p[1:-1, 2:]))
        return jnp.concatenate([jnp.minimum(g2, m).reshape(-1), tail])

    def cond(carry):
        i, _, changed = carry
        return (i < cc_iters) & changed

    def body(carry):
        i, f, _ = carry
        gp = f[f]
        mn = neighbour_min(gp)
        new = jnp.minimum(jnp.minimum(f.at[f].min(mn), mn), gp)
        new = jnp.where(on, new, n)
        return i + 1, new, jnp.any(new != f)

    _, f, _ = jax.lax.while_loop(cond, body, (jnp.asarray(0, jnp.int32), f0, jnp.asarray(True)))
    return f[:n].reshape(h, w)


def region_moments(region) -> jnp.ndarray:
    """Area sums S (3, 3), S[b, a] = sum over the (H, W) region of y^b x^a, x = u - (W-1)/2, y = v - (H-1)/2."""
    h, w = region.shape
    x = jnp.arange(w, dtype=jnp.float32) - (w - 1) / 2.0
    y = jnp.arange(h, dtype=jnp.float32) - (h - 1) / 2.0
    pu = jnp.stack([jnp.ones_like(x), x, x * x], axis=1)
    pv = jnp.stack([jnp.ones_like(y), y, y * y], axis=1)
    hi = jax.lax.Precision.HIGHEST
    return jnp.matmul(pv.T, jnp.matmul(jnp.asarray(region, jnp.float32), pu, precision=hi), precision=hi)


def moments_to_gap(s, x0, y0) -> Gap:
    """Gap from area sums S (3, 3) about (x0, y0) (see region_moments): central moments, phi_gap, w_px."""
    m00, sx, sy = s[0, 0], s[0, 1], s[1, 0]
    sxx, sxy, syy = s[0, 2], s[1, 1], s[2, 0]
    found = m00 > 0
    cx, cy = _safe_div(sx, m00), _safe_div(sy, m00)
    mu20 = jnp.where(found, sxx - sx * cx, 0.0)
    mu11 = jnp.where(found, sxy - sx * cy, 0.0)
    mu02 = jnp.where(found, syy - sy * cy, 0.0)
    phi = 0.5 * jnp.arctan2(2.0 * mu11, mu20 - mu02)
    half_diff = 0.5 * (mu20 - mu02)
    lam_min = jnp.maximum(0.5 * (mu20 + mu02) - jnp.sqrt(half_diff ** 2 + mu11 ** 2), 0.0)
    w2 = _safe_div(12.0 * lam_min, m00)
    w_px = jnp.where(w2 > 0, jnp.sqrt(jnp.where(w2 > 0, w2, 1.0)), 0.0)
    return Gap(found=found, m00=m00, m10=jnp.where(found, sx + x0 * m00, 0.0),
               m01=jnp.where(found, sy + y0 * m00, 0.0), mu20=mu20, mu11=mu11, mu02=mu02,
               phi_gap=jnp.where(found, phi, 0.0), w_px=w_px)


def gap_analysis(obstacle, window, cc_iters: int, block: int = 1) -> Gap:
    """Largest gap (Sec. III-C) of (H, W) bool obstacle/window masks: labelling on block x block cells."""
    return largest_gap(gap_candidates(obstacle, window), cc_iters, block)


def gap_region(cand, cc_iters: int, block: int = 1, at_uv=None, prefer=True) -> jnp.ndarray:
    """Largest 4-connected region (H, W) bool of the (H, W) bool gap candidates; with ``at_uv`` (2,) and
    ``prefer`` () bool: the region holding that pixel's cell when it is a free cell (the gap the target is
    seen through)."""
    h, w = cand.shape
    hc, wc = -(-h // block), -(-w // block)
    cand_p = jnp.pad(cand, ((0, hc * block - h), (0, wc * block - w)))
    # candidate pixels per cell; a cell is free when all its pixels are candidates
    count = cand_p.astype(jnp.int32).reshape(hc * block, wc, block).sum(-1)
    count = count.reshape(hc, block, wc).sum(1)
    free_cell = count == block * block
    nc = hc * wc
    lab = connected_components(free_cell, cc_iters)
    p = jnp.pad(lab, 1, constant_values=nc)
    dil = jnp.min(jnp.stack([p[i:i + hc, j:j + wc] for i in range(3) for j in range(3)]), axis=0)
    cell_label = jnp.where(free_cell, lab, dil)
    area = jax.ops.segment_sum(count.reshape(-1), cell_label.reshape(-1), num_segments=nc + 1)[:nc]
    best = jnp.argmax(area).astype(jnp.int32)
    if at_uv is not None:
        cu = jnp.clip(jnp.floor(jnp.asarray(at_uv[0], jnp.float32) / block).astype(jnp.int32), 0, wc - 1)
        cv = jnp.clip(jnp.floor(jnp.asarray(at_uv[1], jnp.float32) / block).astype(jnp.int32), 0, hc - 1)
        here = cell_label[cv, cu]
        best = jnp.where(jnp.asarray(prefer, bool) & (here < nc), here, best).astype(jnp.int32)
    pix_label = jnp.broadcast_to(cell_label[:, None, :, None], (hc, block, wc, block))
    region = cand & (pix_label.reshape(hc * block, wc * block)[:h, :w] == best)
    return region


def largest_gap(cand, cc_iters: int, block: int = 1, at_uv=None, prefer=True) -> Gap:
    """The moments (Gap) of ``gap_region``."""
    h, w = cand.shape
    region = gap_region(cand, cc_iters, block, at_uv, prefer)
    return moments_to_gap(region_moments(region), (w - 1) / 2.0, (h - 1) / 2.0)


def wall_gap(obstacle, region) -> Gap:
    """The gap's orientation from its walls, for a gap the image cuts short (lm_test = 1).

    Wall pixels: obstacle pixels with a 4-neighbour in the (H, W) bool ``region``. Their structure tensor
    J = sum g g^T (g the central-difference gradient of the given obstacle mask, zero outside the image)
    has the walls' normal as its major eigenvector (on a staircase edge of a binary mask these gradients
    lean toward the nearest diagonal, which biases an oblique wall's direction that way); phi_gap is the
    walls' direction (the normal turned by pi/2, wrapped to (-pi/2, pi/2]) and
    w_px = sqrt(12 s_n^2) from the region's spread s_n^2 along the normal (its central moments). The
    moments m00, m10, m01, mu20, mu11, mu02 are the region's; found needs wall pixels."""
    h, w = region.shape
    g = moments_to_gap(region_moments(region), (w - 1) / 2.0, (h - 1) / 2.0)
    m = jnp.pad(jnp.asarray(obstacle, jnp.float32), 1)
    r = jnp.pad(jnp.asarray(region, bool), 1)
    touches = (r[:-2, 1:-1] | r[2:, 1:-1] | r[1:-1, :-2] | r[1:-1, 2:])
    wall = jnp.asarray(obstacle, bool) & touches
    gx = 0.5 * (m[1:-1, 2:] - m[1:-1, :-2])
    gy = 0.5 * (m[2:, 1:-1] - m[:-2, 1:-1])
    wf = jnp.where(wall, 1.0, 0.0)
    jxx, jxy, jyy = jnp.sum(wf * gx * gx), jnp.sum(wf * gx * gy), jnp.sum(wf * gy * gy)
    normal = 0.5 * jnp.arctan2(2.0 * jxy, jxx - jyy)
    phi = normal + 0.5 * jnp.pi
    phi = jnp.where(phi > 0.5 * jnp.pi, phi - jnp.pi, phi)
    c, s_ = jnp.cos(normal), jnp.sin(normal)
    spread = _safe_div(g.mu20 * c * c + 2.0 * g.mu11 * c * s_ + g.mu02 * s_ * s_, g.m00)
    w_px = jnp.sqrt(jnp.maximum(12.0 * spread, 0.0))
    ok = g.found & (jnp.sum(wf) > 0) & (jxx + jyy > 0)
    return Gap(found=ok, m00=g.m00, m10=g.m10, m01=g.m01, mu20=g.mu20, mu11=g.mu11, mu02=g.mu02,
               phi_gap=jnp.where(ok, phi, 0.0), w_px=jnp.where(ok, w_px, 0.0))


# ----------------------------------------------------------------------------- Table I

def obstacle_extent(depth, obstacle, window, e_cam, camera: CameraParams, profiles=None, open_edges=False):
    """(z_obs, d_top, d_left, d_right) () m: mean depth of the window's obstacles and E's distances to
    their edges; ``profiles`` = obstacle_profiles(obstacle, window) when already computed; with
    ``open_edges`` () bool an edge on the image's border is not seen, and that distance is EDGE_UNSEEN."""
    obs = jnp.asarray(obstacle, bool) & jnp.asarray(window, bool)
    n = _count(obs)
    any_obs = n > 0
    z_obs = _safe_div(jnp.sum(jnp.where(obs, jnp.asarray(depth, jnp.float32), 0.0)), n)  # obstacle px are valid
    row_min, row_max, col_min, _ = obstacle_profiles(obstacle, window) if profiles is None else profiles
    u_min = jnp.min(row_min).astype(jnp.float32)
    u_max = jnp.max(row_max).astype(jnp.float32)
    v_min = jnp.min(col_min).astype(jnp.float32)
    e_uv = e_depth_space(e_cam, camera)
    d_top = jnp.where(any_obs, jnp.maximum(e_uv[1] - v_min, 0.0), 0.0) * z_obs / camera.fy
    d_left = jnp.where(any_obs, jnp.maximum(e_uv[0] - u_min, 0.0), 0.0) * z_obs / camera.fx
    d_right = jnp.where(any_obs, jnp.maximum(u_max - e_uv[0], 0.0), 0.0) * z_obs / camera.fx
    open_edges = jnp.asarray(open_edges, bool) & any_obs
    d_top = jnp.where(open_edges & (v_min <= 0), EDGE_UNSEEN, d_top)
    d_left = jnp.where(open_edges & (u_min <= 0), EDGE_UNSEEN, d_left)
    d_right = jnp.where(open_edges & (u_max >= camera.width - 1), EDGE_UNSEEN, d_right)
    return z_obs, d_top, d_left, d_right


def table_i_action(gap_found, w_gap, d_top, d_left, d_right, gripper_width,
                   params: PlannerParams, l_gap=None, phi_gap=None) -> jnp.ndarray:
    """Table I choice () int32: ROTATE if the gap fits the gripper, else UP / LEFT / RIGHT (never down).

    lm_test = 0 (the paper): the gap fits when w_gap > gripper_width + gap_margin; UP when d_top < d_e or both
    side distances exceed d_side, else the nearer side. lm_test = 1: the gap fits when the gripper's
    footprint turned onto it fits (w_gap > 2 c_gy, l_gap > 2 c_gx) and turning changes something (|phi_gap| >
    ROTATE_MIN); otherwise the shortest step round the obstacle (d_top + c_gy against the nearer side + c_gx)."""
    paper_fit = w_gap > gripper_width + params.gap_margin
    l_gap = w_gap if l_gap is None else l_gap
    phi_gap = jnp.pi / 2 if phi_gap is None else phi_gap
    footprint_fit = (w_gap > 2.0 * params.c_gy) & (l_gap > 2.0 * params.c_gx) & (jnp.abs(phi_gap) > ROTATE_MIN)
    rotate = gap_found & jnp.where(params.lm_test > 0.5, footprint_fit, paper_fit)
    up = (d_top < params.d_e) | ((d_left > params.d_side) & (d_right > params.d_side))
    side = jnp.where(d_left <= d_right, EscapeAction.LEFT, EscapeAction.RIGHT)
    # lm_test = 1: the way round the obstacle that needs the shortest step (its edge plus the footprint)
    up_near = d_top + params.c_gy <= jnp.minimum(d_left, d_right) + params.c_gx
    up = jnp.where(params.lm_test > 0.5, up_near, up)
    return jnp.where(rotate, EscapeAction.ROTATE, jnp.where(up, EscapeAction.UP, side)).astype(jnp.int32)


def _stay(d_top, d_left, d_right, clear, params):
    """NONE and ROTATE: no translation."""
    return jnp.zeros(3, jnp.float32)


def _up(d_top, d_left, d_right, clear, params):
    """UP: camera -y (image up) by the distance to the obstacle's top edge (plus the footprint)."""
    z = jnp.zeros((), jnp.float32)
    return jnp.stack([z, -(d_top + clear * params.c_gy), z])


def _left(d_top, d_left, d_right, clear, params):
    """LEFT: camera -x by the distance to the obstacle's left edge (plus the footprint)."""
    z = jnp.zeros((), jnp.float32)
    return jnp.stack([-(d_left + clear * params.c_gx), z, z])


def _right(d_top, d_left, d_right, clear, params):
    """RIGHT: camera +x by the distance to the obstacle's right edge (plus the footprint)."""
    z = jnp.zeros((), jnp.float32)
    return jnp.stack([d_right + clear * params.c_gx, z, z])


# Table I's translations, one entry an action (the order of EscapeAction); the reference iterates the same enum
ESCAPE_DISPLACEMENT = {EscapeAction.NONE: _stay, EscapeAction.ROTATE: _stay, EscapeAction.UP: _up,
                       EscapeAction.LEFT: _left, EscapeAction.RIGHT: _right}


def escape_displacement(action, d_top, d_left, d_right, r_wrist, params: PlannerParams) -> jnp.ndarray:
    """Table I's translation of ``action`` (3,) in B0 (``ESCAPE_DISPLACEMENT``); with lm_test = 1 past the
    edge by the gripper's footprint (c_gy up, c_gx sideways)."""
    clear = jnp.where(params.lm_test > 0.5, 1.0, 0.0)
    table = jnp.stack([ESCAPE_DISPLACEMENT[a](d_top, d_left, d_right, clear, params) for a in EscapeAction])
    return jnp.asarray(r_wrist, jnp.float32) @ table[jnp.clip(action, 0, len(EscapeAction) - 1)]


def line_scale(target: TargetObs, z_obs, e_cam, params: PlannerParams) -> jnp.ndarray:
    """() The factor (d_T - e_z) / (d_T - z_obs), clipped to [1, LINE_SCALE_MAX], by which E must move so that
    its line to the target moves by the edge distance at the obstacle's depth z_obs (lm_test = 1; 1 else)."""
    d_t = jnp.asarray(target.d, jnp.float32)
    e_z = jnp.asarray(e_cam, jnp.float32)[2]
    k = (d_t - e_z) / jnp.maximum(d_t - z_obs, 1e-3)
    k = jnp.where(d_t > z_obs, jnp.clip(k, 1.0, LINE_SCALE_MAX), LINE_SCALE_MAX)
    return jnp.where(params.lm_test > 0.5, k, 1.0)


def escape_velocity(action, phi_gap, d_top, d_left, d_right, r_wrist, params: PlannerParams) -> jnp.ndarray:
    """V_p (6,) in B0: eq (7) for ROTATE, eq (8) for UP / LEFT / RIGHT (the displacement per dt_plan, clipped
    to v_max and v_escape), zero for NONE."""
    r = jnp.asarray(r_wrist, jnp.float32)
    zero = jnp.zeros((), jnp.float32)
    omega = clip_norm(r @ jnp.stack([zero, zero, phi_gap]) / params.dt_plan, params.omega_max)
    disp = escape_displacement(action, d_top, d_left, d_right, r, params)
    vel = clip_norm(disp / params.dt_plan, jnp.minimum(params.v_max, params.v_escape))
    is_rot = action == EscapeAction.ROTATE
    return jnp.concatenate([jnp.where(is_rot, 0.0, vel), jnp.where(is_rot, omega, 0.0)])


def _no_escape() -> EscapeResult:
    z = jnp.zeros((), jnp.float32)
    return EscapeResult(local_minimum=jnp.asarray(False), action=jnp.asarray(EscapeAction.NONE, jnp.int32),
                        v_p=jnp.zeros(6, jnp.float32), phi_gap=z, w_gap=z, d_top=z, d_left=z, d_right=z,
                        gap_found=jnp.asarray(False), blocked=jnp.asarray(False), z_block=z,
                        disp=jnp.zeros(3, jnp.float32))


def escape(depth, target: TargetObs, v_repf_b, v_attf_b, r_wrist, e_cam, gripper_width,
           params: PlannerParams, camera: CameraParams, depth_margin: float = DEPTH_MARGIN,
           p_cam=None, support=None, mem_points=None, mem_ok=None, goal=None) -> EscapeResult:
    """Sec. III-C / Table I: local-minimum test, then (lax.cond) gap analysis and eqs (7), (8).

    lm_test = 0 (the paper): V_repf near -z and opposing V_attf with lm_min_px pixels of C in front of
    the target. lm_test = 1: the corridor from E to the target is blocked (``corridor.corridor_area`` >=
    lm_min_area, support pixels excluded; ``p_cam`` (3,) the camera position in B0 is needed for the
    support's heights; ``support`` (z_s, found) when already computed by ``corridor.support_height``;
    ``mem_points`` (K, 3) camera frame and ``mem_ok`` (K,): remembered obstacle points that block the
    corridor too, ``corridor.points_in_corridor``; ``goal`` (3,) camera frame: the corridor's end, e.g.
    the grasp point, instead of the target's centre); the gap analysis then excludes the support too and
    takes the gap the target is seen through.
    """
    depth = jnp.asarray(depth, jnp.float32)
    r_wrist = jnp.asarray(r_wrist, jnp.float32)
    p_cam = jnp.zeros(3, jnp.float32) if p_cam is None else jnp.asarray(p_cam, jnp.float32)
    corridor_on = params.lm_test > 0.5
    z_s, s_found = support_height(depth, target, r_wrist, p_cam, camera) if support is None else support
    s_found = s_found & corridor_on
    stride = corridor_stride(camera)
    support_sub = support_mask(depth, z_s, s_found, r_wrist, p_cam, camera, stride)
    area, z_block = corridor_area(depth, target, e_cam, support_sub, params, camera, goal)
    blocked = corridor_on & jnp.asarray(target.found, bool) & (area >= params.lm_min_area)
    if mem_points is not None:
        hit = points_in_corridor(mem_points, mem_ok, target, e_cam, params, camera, goal=goal)
        z_block = jnp.minimum(z_block, jnp.min(jnp.where(hit, jnp.maximum(mem_points[:, 2], 0.0), camera.d_max)))
        blocked = blocked | (corridor_on & jnp.any(hit))

    # the vector conditions first (an infinite count passes the pixel test): the image pass that
    # counts the front pixels runs only when they hold (lax.cond; a select under vmap)
    vectors_ok = _local_minimum_test(jnp.inf, target, v_repf_b, v_attf_b, r_wrist, params) & ~corridor_on
    n_front = jax.lax.cond(vectors_ok, lambda: front_obstacle_px(depth, target, e_cam, params, camera, depth_margin),
                           lambda: jnp.zeros((), jnp.float32))
    lm = (vectors_ok & (n_front >= params.lm_min_px)) | blocked

    # the gap analysis runs on the corridor's pixel grid: the image every stride-th pixel, its own camera
    cam_a = strided(camera, stride)
    uv_a = jnp.asarray(target.uv, jnp.float32) / float(stride)

    def analyse(ops):
        d, obstacle = ops
        window = gap_window(uv_a, params, cam_a)
        profiles = obstacle_profiles(obstacle, window)
        cand = gap_candidates(obstacle, window, profiles)
        region = gap_region(cand, params.cc_iters, cc_block(params, cam_a), at_uv=uv_a, prefer=corridor_on)
        h, w = region.shape
        gap_m = moments_to_gap(region_moments(region), (w - 1) / 2.0, (h - 1) / 2.0)
        gap_w = wall_gap(obstacle & window, region)
        gap = jax.tree.map(lambda a, b: jnp.where(corridor_on, a, b), gap_w, gap_m)
        z_obs, d_top, d_left, d_right = obstacle_extent(d, obstacle, window, e_cam, cam_a, profiles, corridor_on)
        scale = z_obs / jnp.sqrt(cam_a.fx * cam_a.fy)
        w_gap = gap.w_px * scale
        l_gap = gap_length_px(gap) * scale
        action = table_i_action(gap.found, w_gap, d_top, d_left, d_right, gripper_width, params, l_gap,
                                gap.phi_gap)
        v_p = escape_velocity(action, gap.phi_gap, d_top, d_left, d_right, r_wrist, params)
        return EscapeResult(local_minimum=jnp.asarray(True), action=action, v_p=v_p.astype(jnp.float32),
                            phi_gap=gap.phi_gap.astype(jnp.float32), w_gap=w_gap.astype(jnp.float32),
                            d_top=d_top.astype(jnp.float32), d_left=d_left.astype(jnp.float32),
                            d_right=d_right.astype(jnp.float32), gap_found=gap.found,
                            blocked=blocked, z_block=z_block.astype(jnp.float32),
                            disp=escape_displacement(action, d_top, d_left, d_right, r_wrist, params)
                            * line_scale(target, z_obs, e_cam, params))

    def masks_then_analyse(depth):
        depth = depth[::stride, ::stride]
        d_san, valid = sanitize_depth(depth, camera)
        mask = jnp.asarray(target.mask, bool)[::stride, ::stride]
        obstacle = _obstacle(d_san, valid, target.d, mask, depth_margin) & ~support_sub
        # a second cond on the same (true) predicate: its operands are materialised once; without
        # it XLA re-derives the obstacle mask from the depth inside every consumer (much slower).
        # Obstacle pixels are valid, so the raw depth serves for their mean depth.
        return jax.lax.cond(lm, analyse, lambda _: _none(), (depth, obstacle))

    def _none():
        return replace_result(_no_escape(), blocked=blocked, z_block=z_block.astype(jnp.float32))

    return jax.lax.cond(lm, masks_then_analyse, lambda _: _none(), depth)


def replace_result(r: EscapeResult, **changes) -> EscapeResult:
    """EscapeResult with fields replaced."""
    return dataclasses.replace(r, **changes)


def gap_length_px(gap: Gap) -> jnp.ndarray:
    """Length of the gap along phi_gap, px: sqrt(12 s^2) from the region's spread s^2 along that direction
    (sqrt(12 lambda_max / m00) when phi_gap is the major axis; exact for a rectangle)."""
    c, s = jnp.cos(gap.phi_gap), jnp.sin(gap.phi_gap)
    spread = _safe_div(gap.mu20 * c * c + 2.0 * gap.mu11 * c * s + gap.mu02 * s * s, gap.m00)
    return jnp.sqrt(jnp.maximum(12.0 * spread, 0.0))
