"""Sec. III-B, eqs (4)-(6): the repulsive action in depth space, target exclusion, and the pivot.

Reading (docs/architecture.md, "Reading the paper"). C is the ellipsoid centred at E with semi-axes a = (c_ax, c_ay, c_az)
in the camera frame. Obstacle points are the valid depth pixels (``camera.valid_depth_mask``'s
rule) outside the target mask; Flacco's occlusion rule: a pixel nearer than E (depth < e_z) is taken at
E's depth, since the space it hides is assumed occupied. With r = o - e and the quadratic form
q = sum((r_i / a_i)^2), a point is in C when q < 1, and C(O) = |r| / sqrt(q) is the ellipsoid's
radius along E->O, so eq (5) reads

    mag = V_m / (1 + exp((|D| * 2 / C(O) - 1) * gamma)) = V_m / (1 + exp((2 sqrt(q) - 1) * gamma)).

Eq (4): the point's vector is mag (e - o) / |e - o| (a point exactly at E adds nothing). Eq (6):
the direction is the normalised sum of those vectors over C minus T, the magnitude is mag of the
closest point: the Euclidean-closest (the paper), or with ``rep_closest_q`` the C-normalised closest
(smallest q: a lateral point at C's edge, Euclidean-close, has almost no magnitude); ties: the first in
column-major pixel order. No point, or a sum that cancels (shorter than 1e-6 n_px V_m), gives the zero
vector, never NaN. The sums and the closest point of a point set are its ``Terms``: pixels
(``repulsive_terms``) and remembered 3-D points (``point_terms``, the same rules) ``combine``; ``finish``
gives eq (6). ``link_repulsion`` applies the same profile to remembered points near the arm's links.

Implementation (shaped by XLA on CPU, where reductions are scalar loops but elementwise loops and
matrix-vector products are vectorised): one fused pass computes every pixel's weight
w = mag / (V_m |r|); the sums of eq (6) are matrix-vector products with the back-projection
coefficients (sum w r_x = sum_v (w d)[v, :] . k_u - e_x sum w); the closest point comes from a
column-wise minimum taken by elementwise ``minimum`` of row slices. Float32 throughout.

Culling (one call, the robot loop's case). Every point of C lies nearer than e_z + c_az (after the
occlusion rule, depth - e_z = r_z < c_az), and in a typical frame few pixels do. ``repulsive_vector``
first takes the minimum obstacle depth of each tile of a ``tile_grid`` (6 x 4 tiles: 40 x 80 pixels
at 320x240) and runs the pass above on the near tiles only, in a ``while_loop`` (sums added, the
closest point kept across tiles in column-major order); with more than MAX_TILE_FRACTION of the
tiles near it runs one dense pass instead. Under ``vmap`` (the batched simulator) a loop per image
would run every image's trip count with gathers, so a ``custom_vmap`` rule runs
``repulsive_vector_dense`` vmapped instead; gradients are those of the dense pass (``custom_vjp``).
Both give the same numbers up to float summation order (tested against each other and the reference).

Pivot: V_rep_r's rate dV/dt from consecutive planner steps; when the angle beta between dV/dt and
V exceeds pi/2 (the obstacle is leaving), V turns in the plane of V and dV/dt by
``pivot_blend * (beta - pi/2)`` toward the plane orthogonal to dV/dt, keeping |V|. Unchanged
without a usable previous step (none, dt <= 0 or dt > 4 dt_plan), for |V| or |dV/dt| below 1e-9,
when V is (anti-)parallel to dV/dt (sin beta < 1e-6: no plane), or with ``pivot_blend`` 0.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import custom_batching, lax

from ariojax.jmath import normalize, normalize_with_norm, safe_norm
from ariojax.camera import in_depth_range
from ariojax.params import CameraParams, PlannerParams
from ariojax.planner.types import NO_OBSTACLE_DIST, PivotState

_EPS_SUM = 1e-6        # eq (6) sum below _EPS_SUM * n_px * V_m: the directions cancel, no direction
_EPS_NORM = 1e-9       # pivot: |V| or |dV/dt| below this is degenerate
_EPS_PLANE = 1e-6      # pivot: sin(beta) below this means V (anti-)parallel to dV/dt
_STALE_FACTOR = 4.0    # pivot: memory older than this many planner periods is not differenced
_MAX_EXP = 80.0        # eq (5) exponent cap: exp stays finite for any gamma (mag ~ V_m e^-80 there)
_TINY = 1e-30          # floor under square roots: finite gradients at 0
_EPS_DIR = 1e-12       # a vector shorter than this has no direction (normalised to 0)
TILES = (6, 4)         # culled pass: tiles down, across (320x240: 40 x 80 pixels)
MAX_TILE_FRACTION = 0.5  # culled pass: more near tiles than this fraction -> one dense pass


def _axes(params: PlannerParams):
    """Semi-axes a (3,) of C."""
    return jnp.stack([jnp.asarray(params.c_ax, jnp.float32), jnp.asarray(params.c_ay, jnp.float32),
                      jnp.asarray(params.c_az, jnp.float32)], axis=-1)


def ellipsoid_radius(direction, params: PlannerParams):
    """C(O): radius of C along direction(s) (..., 3) from E, 1 / sqrt(sum((dir_i / a_i)^2)) -> (...)."""
    direction = jnp.asarray(direction, jnp.float32)
    unit = normalize(direction, eps=_EPS_DIR)
    s = jnp.sum((unit / _axes(params)) ** 2, axis=-1)
    return jnp.where(s > 0, 1.0 / jnp.sqrt(jnp.where(s > 0, s, 1.0)), 0.0)


def magnitude(dist, c_o, params: PlannerParams):
    """Eq (5): V_m / (1 + exp((|D| * 2 / C(O) - 1) * gamma)); C(O) <= 0 gives 0."""
    dist = jnp.asarray(dist, jnp.float32)
    c_o = jnp.asarray(c_o, jnp.float32)
    ok = c_o > 0
    ratio = jnp.where(ok, dist * 2.0 / jnp.where(ok, c_o, 1.0), 0.0)
    z = jnp.minimum((ratio - 1.0) * params.gamma, _MAX_EXP)
    return jnp.where(ok, params.v_max / (1.0 + jnp.exp(z)), 0.0)


def _mag_of_q(q, params: PlannerParams):
    """Eq (5) from the quadratic form: |D| * 2 / C(O) = 2 sqrt(q)."""
    s = jnp.sqrt(jnp.maximum(q, _TINY))
    return params.v_max / (1.0 + jnp.exp(jnp.minimum((2.0 * s - 1.0) * params.gamma, _MAX_EXP)))


def _pixel_coefficients(camera: CameraParams, height: int, width: int):
    """(k_u (W,), k_v (H,)): x = d k_u[u], y = d k_v[v], from tables of pixel offsets to the image centre.

    (A constant offset table, unlike ``arange``, stays a table in memory: XLA would otherwise rebuild
    every pixel's index from an integer iota inside the fused pixel loop.)
    """
    def coeff(n, c, f):
        mid = (n - 1) / 2.0
        offsets = jnp.asarray(np.arange(n, dtype=np.float32) - np.float32(mid))
        f = jnp.asarray(f, jnp.float32)
        return offsets / f + (mid - c) / f
    return coeff(width, camera.cx, camera.fx), coeff(height, camera.cy, camera.fy)


def _offsets(d, e, k_u, k_v):
    """r = o - e, three (H, W), for the (occluded) depths d (H, W)."""
    return d * k_u[None, :] - e[0], d * k_v[:, None] - e[1], d - e[2]


def _weights(depth, obstacle, params, e, k_u, k_v):
    """w = mag / (V_m |r|) (H, W) on C minus T (``obstacle``: valid, not target), 0 elsewhere; w > 0
    exactly on C minus T."""
    d = jnp.where(obstacle & (depth > e[2]), depth, e[2])         # Flacco's occlusion rule (finite d)
    rx, ry, rz = _offsets(d, e, k_u, k_v)
    q = (rx * (1.0 / params.c_ax)) ** 2 + (ry * (1.0 / params.c_ay)) ** 2 + (rz * (1.0 / params.c_az)) ** 2
    in_c = obstacle & (q < 1.0)
    dist2 = rx * rx + ry * ry + rz * rz
    s = jnp.sqrt(jnp.where(in_c, q, 1.0) + _TINY)
    growth = jnp.exp(jnp.minimum((2.0 * s - 1.0) * params.gamma, _MAX_EXP))
    dist = jnp.sqrt(jnp.where(dist2 > 0, dist2, 1.0))              # a point at E: weight kept, r = 0
    return jnp.where(in_c, 1.0 / ((1.0 + growth) * dist), 0.0)


def _min_rows(x):
    """Minimum over axis 0 of (N, W) -> (W,), by elementwise minimum of static row slices."""
    while x.shape[0] > 1:
        n = x.shape[0]
        k = next((f for f in (8, 6, 5, 4, 3, 2) if n % f == 0), None)
        if k is None:
            x = jnp.concatenate([x, jnp.full((1,) + x.shape[1:], jnp.inf, x.dtype)], 0)
            continue
        m = n // k
        out = x[:m]
        for i in range(1, k):
            out = jnp.minimum(out, x[i * m:(i + 1) * m])
        x = out
    return x[0]


def _dist2(d, inside, e, k_u, k_v, scale):
    """The closeness metric sum((scale_i r_i)^2) (H', W') where inside, +inf elsewhere (``scale`` (3,): ones
    for |o - e|^2, 1 / a for the C-normalised form q)."""
    rx, ry, rz = _offsets(d, e, k_u, k_v)
    rx, ry, rz = rx * scale[0], ry * scale[1], rz * scale[2]
    return jnp.where(inside, rx * rx + ry * ry + rz * rz, jnp.inf)


def _closest_pixel(d, inside, e, k_u, k_v, scale):
    """(metric (), column (), row ()) of the closest point by ``_dist2``'s metric: the first column holding
    the minimum, its first row (column-major order)."""
    col = jnp.argmin(_min_rows(_dist2(d, inside, e, k_u, k_v, scale)))
    d_col, in_col = (lax.dynamic_index_in_dim(x, col, axis=1, keepdims=True) for x in (d, inside))
    k_col = lax.dynamic_index_in_dim(k_u, col, keepdims=True)
    dist2_col = _dist2(d_col, in_col, e, k_col, k_v, scale)[:, 0]               # (H,), recomputed
    row = jnp.argmin(dist2_col)
    return dist2_col[row], col.astype(jnp.int32), row.astype(jnp.int32)


def closest_scale(params) -> jnp.ndarray:
    """(3,) the metric's scales: 1 / a (rep_closest_q = 1: C-normalised, smallest q) or ones (Euclidean)."""
    q = jnp.asarray(params.rep_closest_q, jnp.float32) > 0.5
    return jnp.where(q, 1.0 / _axes(params), jnp.ones(3, jnp.float32))


def _partials(depth, obstacle, params, e, k_u, k_v):
    """Eq (6)'s sums over C minus T of one image block (H', W') -> (sums (2, 4), closest |o - e|^2 (),
    its column (), its row ()).

    sums[0] = (sum w d k_u, sum w d, sum w, n_px), sums[1, 1] = sum w d k_v (w of ``_weights``); the
    closest point is the first of the block in column-major order; +inf (and pixel 0) when none.
    """
    w = _weights(depth, obstacle, params, e, k_u, k_v)
    inside = w > 0
    # The occluded depth again, written differently for each of the two cheap passes below (same
    # values, finite everywhere): XLA then recomputes it in each pass instead of storing an image.
    wd = jnp.where(inside, w * jnp.where(inside & (depth > e[2]), depth, e[2]), 0.0)
    ones = jnp.ones(depth.shape[1], jnp.float32)
    per_row = jnp.concatenate([wd @ jnp.stack([k_u, ones], axis=1),                # (H', 4): per row
                               (w @ ones)[:, None], (inside.astype(jnp.float32) @ ones)[:, None]], axis=1)
    sums = jnp.stack([jnp.ones_like(k_v), k_v]) @ per_row                       # (2, 4)
    d2_min, col, row = _closest_pixel(jnp.maximum(jnp.where(inside, depth, e[2]), e[2]), inside, e, k_u, k_v,
                                      closest_scale(params))
    return sums, d2_min, col, row


def _obstacle_mask(depth, target_mask, camera: CameraParams, found=True):
    """(H, W) bool: valid depth outside the target mask (the mask of a found target: ``found`` () bool)."""
    return in_depth_range(depth, camera) & ~(jnp.asarray(target_mask, bool) & found)


class Terms(NamedTuple):
    """Eq (6)'s ingredients over a set of obstacle points (pixels, remembered points, or both).

    total (3,) sum over the points of mag(E, O) (e - o) / (V_m |e - o|), camera frame; r_min (3,) o - e of
    the closest point (``closest_scale``'s metric; zeros when none); m_min () its metric (+inf when none);
    n () the number of points (float32).
    """
    total: jnp.ndarray
    r_min: jnp.ndarray
    m_min: jnp.ndarray
    n: jnp.ndarray


def _pixel_terms(sums, d2_min, col, row, depth, params, e, k_u, k_v) -> Terms:
    """Terms of the pixels from the sums and the closest pixel."""
    sum_wd_ku, sum_wd, sum_w, n_px = sums[0, 0], sums[0, 1], sums[0, 2], sums[0, 3]
    total = -jnp.stack([sum_wd_ku - e[0] * sum_w,                    # eq (6) numerator / V_m:
                        sums[1, 1] - e[1] * sum_w,                   # sum of mag (e - o) / |e - o|
                        sum_wd - e[2] * sum_w])
    found = n_px > 0
    d_o = jnp.maximum(jnp.where(found, depth[row, col], e[2]), e[2])  # its (occluded) depth; finite even
    #                                   when nothing is found and pixel (row, col) holds NaN (gradients)
    r_min = jnp.where(found, jnp.stack([d_o * k_u[col] - e[0], d_o * k_v[row] - e[1], d_o - e[2]]), 0.0)
    return Terms(total=total, r_min=r_min, m_min=jnp.where(found, d2_min, jnp.inf), n=n_px)


def point_terms(points, ok, params, e_cam) -> Terms:
    """Terms of 3-D obstacle points (K, 3) in the camera frame (``ok`` (K,) bool), by the pixels' rules:
    Flacco's occlusion rule (a point nearer than E along z is taken at E's depth), C membership q < 1,
    eq (5)'s weight, the closest point by ``closest_scale``'s metric."""
    e = jnp.asarray(e_cam, jnp.float32)
    o = jnp.asarray(points, jnp.float32)
    o = o.at[:, 2].set(jnp.maximum(o[:, 2], e[2]))
    r = o - e
    a = _axes(params)
    q = jnp.sum((r / a) ** 2, axis=-1)
    inside = jnp.asarray(ok, bool) & (q < 1.0)
    dist2 = jnp.sum(r * r, axis=-1)
    dist = jnp.sqrt(jnp.where(dist2 > 0, dist2, 1.0))
    s = jnp.sqrt(jnp.where(inside, q, 1.0) + _TINY)
    growth = jnp.exp(jnp.minimum((2.0 * s - 1.0) * params.gamma, _MAX_EXP))
    w = jnp.where(inside, 1.0 / ((1.0 + growth) * dist), 0.0)
    metric = jnp.where(inside, jnp.sum((r * closest_scale(params)) ** 2, axis=-1), jnp.inf)
    k = jnp.argmin(metric)
    any_in = jnp.any(inside)
    return Terms(total=-jnp.sum(w[:, None] * r, axis=0), r_min=jnp.where(any_in, r[k], 0.0),
                 m_min=jnp.where(any_in, metric[k], jnp.inf), n=jnp.sum(jnp.where(inside, 1.0, 0.0)))


def combine(a: Terms, b: Terms) -> Terms:
    """The Terms of the union of two point sets (the closest point of either; ties: ``a``'s)."""
    first = a.m_min <= b.m_min
    return Terms(total=a.total + b.total, r_min=jnp.where(first, a.r_min, b.r_min),
                 m_min=jnp.minimum(a.m_min, b.m_min), n=a.n + b.n)


def link_repulsion(points, ok, starts, ends, params) -> jnp.ndarray:
    """The arm's repulsion (3,) in B0 from remembered obstacle points (K, 3) (``ok`` (K,)) near the arm's
    link segments (S, 3) -> (S, 3), applied at E: for each point and segment the clearance c = the distance
    to the segment minus ``arm_radius``; below ``arm_margin`` the point pushes along the normal from it to
    the segment's nearest point (the link away from the point) with eq (5)'s profile over c / arm_margin,
    V_m / (1 + exp((2 max(c, 0) / arm_margin - 1) gamma)) (V_m / (1 + e^-gamma) at contact). As eq (6):
    the direction of the pushes' sum, the magnitude of the strongest; times ``arm_rep``."""
    pts = jnp.asarray(points, jnp.float32)
    a = jnp.asarray(starts, jnp.float32)[None]
    d = jnp.asarray(ends, jnp.float32)[None] - a
    rel = pts[:, None, :] - a                                              # (K, S, 3)
    len2 = jnp.maximum(jnp.sum(d * d, axis=-1), 1e-12)
    s = jnp.clip(jnp.sum(rel * d, axis=-1) / len2, 0.0, 1.0)
    away = -(rel - s[..., None] * d)                                       # from the point to the segment
    dist = jnp.sqrt(jnp.maximum(jnp.sum(away * away, axis=-1), 1e-12))
    c = dist - params.arm_radius
    margin = jnp.maximum(params.arm_margin, 1e-6)
    ratio = jnp.maximum(c, 0.0) / margin
    mag = params.v_max / (1.0 + jnp.exp(jnp.minimum((2.0 * ratio - 1.0) * params.gamma, _MAX_EXP)))
    near = jnp.asarray(ok, bool)[:, None] & (c < margin)
    push = jnp.where(near[..., None], mag[..., None] * away / dist[..., None], 0.0)
    total = jnp.sum(push, axis=(0, 1))
    strongest = jnp.max(jnp.where(near, mag, 0.0))
    return normalize(total, eps=_EPS_DIR) * strongest * params.arm_rep


def finish(terms: Terms, params) -> tuple[jnp.ndarray, jnp.ndarray, jnp.ndarray]:
    """Eq (6) from Terms -> (v_rep_cam (3,), d_min () = |o - e| of the closest point, n_px () int32)."""
    found = terms.n > 0
    q_min = jnp.sum((terms.r_min / _axes(params)) ** 2)
    unit, norm = normalize_with_norm(terms.total, eps=_EPS_DIR)
    defined = found & (norm > _EPS_SUM * terms.n)                          # per point |w r| <= 1
    v_rep = jnp.where(defined, unit * _mag_of_q(q_min, params), 0.0)
    d2 = jnp.sum(terms.r_min * terms.r_min)
    positive = found & (d2 > 0)
    d_min = jnp.where(positive, jnp.sqrt(jnp.where(positive, d2, 1.0)), jnp.where(found, 0.0, NO_OBSTACLE_DIST))
    return v_rep, d_min.astype(jnp.float32), terms.n.astype(jnp.int32)


def _assemble(sums, d2_min, col, row, depth, params, e, k_u, k_v):
    """Eq (6) from the sums and the closest pixel -> (v_rep_cam (3,), d_min (), n_px () int32)."""
    return finish(_pixel_terms(sums, d2_min, col, row, depth, params, e, k_u, k_v), params)


def repulsive_terms_dense(depth, target_mask, params: PlannerParams, camera: CameraParams, e_cam,
                          found=True) -> Terms:
    """The pixels' Terms over every pixel in one pass."""
    depth = jnp.asarray(depth, jnp.float32)
    e = jnp.asarray(e_cam, jnp.float32)
    k_u, k_v = _pixel_coefficients(camera, *depth.shape)
    obstacle = _obstacle_mask(depth, target_mask, camera, found)
    sums, d2_min, col, row = _partials(depth, obstacle, params, e, k_u, k_v)
    return _pixel_terms(sums, d2_min, col, row, depth, params, e, k_u, k_v)


def repulsive_vector_dense(depth, target_mask, params: PlannerParams, camera: CameraParams, e_cam, found=True):
    """Eqs (4)-(6) over every pixel in one pass -> (v_rep_cam (3,), d_min (), n_px () int32)."""
    return finish(repulsive_terms_dense(depth, target_mask, params, camera, e_cam, found), params)


def tile_grid(height: int, width: int) -> tuple[int, int, int, int]:
    """(tile rows th, tile columns tw, tiles down nh, tiles across nw) of the culled pass (static)."""
    nh, nw = min(TILES[0], height), min(TILES[1], width)
    th, tw = -(-height // nh), -(-width // nw)
    return th, tw, -(-height // th), -(-width // tw)


def near_tiles(depth, target_mask, params: PlannerParams, camera: CameraParams, e, grid, found=True) -> jnp.ndarray:
    """(nh * nw,) bool, tiles in column-major order: the tile holds an obstacle pixel nearer than
    e_z + c_az, which every point of C is (after the occlusion rule, depth - e_z = r_z < c_az)."""
    th, tw, nh, nw = grid
    h, w = depth.shape
    near = jnp.where(_obstacle_mask(depth, target_mask, camera, found), depth, jnp.inf)
    if (nh * th, nw * tw) != (h, w):
        near = jnp.pad(near, ((0, nh * th - h), (0, nw * tw - w)), constant_values=jnp.inf)
    tile_min = jnp.min(near.reshape(nh, th, nw, tw), axis=(1, 3))
    return (tile_min < e[2] + params.c_az).T.reshape(-1)


def _culled(depth, target_mask, found, params: PlannerParams, camera: CameraParams, e_cam):
    """``repulsive_vector_dense``'s result from the near tiles alone (see ``repulsive_vector``)."""
    depth = jnp.asarray(depth, jnp.float32)
    e = jnp.asarray(e_cam, jnp.float32)
    h, w = depth.shape
    k_u, k_v = _pixel_coefficients(camera, h, w)
    grid = th, tw, nh, nw = tile_grid(h, w)
    target_mask = jnp.asarray(target_mask, bool)
    active = near_tiles(depth, target_mask, params, camera, e, grid, found)
    ids = jnp.arange(nh * nw, dtype=jnp.int32)
    end = jnp.int32(nh * nw)

    def next_tile(after):
        later = active & (ids > after)
        return jnp.where(jnp.any(later), jnp.argmax(later).astype(jnp.int32), end)

    def body(carry):
        t, sums, best, bc, br = carry
        ti, tj = t % nh, t // nh
        r0, c0 = ti * th, tj * tw
        r1, c1 = jnp.minimum(r0, h - th), jnp.minimum(c0, w - tw)    # a last tile that would overhang ends at
        rows, cols = r1 + jnp.arange(th), c1 + jnp.arange(tw)        # the border; pixels of the tile before
        own = (rows >= r0)[:, None] & (cols >= c0)[None, :]           # it are left to that tile
        block = lambda x: lax.dynamic_slice(x, (r1, c1), (th, tw))   # noqa: E731
        d_tile = block(depth)   # the obstacle mask is recomputed per tile: no (H, W) bool image is stored
        s, d2, col, row = _partials(d_tile, _obstacle_mask(d_tile, block(target_mask), camera, found) & own, params, e,
                                    lax.dynamic_slice(k_u, (c1,), (tw,)), lax.dynamic_slice(k_v, (r1,), (th,)))
        col, row = c1 + col, r1 + row
        better = (d2 < best) | ((d2 == best) & ((col < bc) | ((col == bc) & (row < br))))
        return (next_tile(t), sums + s, jnp.where(better, d2, best), jnp.where(better, col, bc),
                jnp.where(better, row, br))

    def tiles():
        init = (next_tile(jnp.int32(-1)), jnp.zeros((2, 4), jnp.float32), jnp.float32(jnp.inf),
                jnp.int32(w), jnp.int32(h))
        _, sums, best, bc, br = lax.while_loop(lambda c: c[0] < end, body, init)
        return _pixel_terms(sums, best, jnp.minimum(bc, w - 1), jnp.minimum(br, h - 1), depth, params, e, k_u, k_v)

    many = jnp.sum(active) > int(MAX_TILE_FRACTION * nh * nw)
    return lax.cond(many, lambda: repulsive_terms_dense(depth, target_mask, params, camera, e, found), tiles)


class _Ellipsoid(NamedTuple):
    """The PlannerParams leaves the repulsive pass reads (fewer inputs to the custom_vmap call)."""
    v_max: jnp.ndarray
    gamma: jnp.ndarray
    c_ax: jnp.ndarray
    c_ay: jnp.ndarray
    c_az: jnp.ndarray
    rep_closest_q: jnp.ndarray


class _Pinhole(NamedTuple):
    """The CameraParams leaves the repulsive pass reads (the image size is the depth's shape)."""
    fx: jnp.ndarray
    fy: jnp.ndarray
    cx: jnp.ndarray
    cy: jnp.ndarray
    d_min: jnp.ndarray
    d_max: jnp.ndarray


_culled_vmappable = custom_batching.custom_vmap(_culled)


@_culled_vmappable.def_vmap
def _batched(axis_size, in_batched, depth, target_mask, found, params, camera, e_cam):
    """Under vmap: the dense pass, vmapped (no per-image loop trip counts, no gathers)."""
    del axis_size
    in_axes = jax.tree.map(lambda b: 0 if b else None, in_batched)
    out = jax.vmap(_dense, in_axes=tuple(in_axes))(depth, target_mask, found, params, camera, e_cam)
    return out, Terms(True, True, True, True)


def _dense(depth, target_mask, found, params, camera, e_cam):
    """``repulsive_terms_dense`` in ``_culled``'s argument order."""
    return repulsive_terms_dense(depth, target_mask, params, camera, e_cam, found)


def _dense_fwd(depth, target_mask, found, params, camera, e_cam):
    """Differentiated: the dense pass's value and VJP (a while_loop has no reverse mode)."""
    return jax.vjp(_dense, depth, target_mask, found, params, camera, e_cam)


def _dense_bwd(vjp_fn, cotangent):
    return vjp_fn(cotangent)


_repulsive = jax.custom_vjp(_culled_vmappable)
_repulsive.defvjp(_dense_fwd, _dense_bwd)


def repulsive_terms(depth, target_mask, params: PlannerParams, camera: CameraParams, e_cam, found=True) -> Terms:
    """The pixels' Terms over C minus T (see ``repulsive_vector``)."""
    pick = lambda kind, tree: kind(*(jnp.asarray(getattr(tree, f), jnp.float32) for f in kind._fields))  # noqa: E731
    return _repulsive(jnp.asarray(depth, jnp.float32), jnp.asarray(target_mask, bool), jnp.asarray(found, bool),
                      pick(_Ellipsoid, params), pick(_Pinhole, camera), jnp.asarray(e_cam, jnp.float32))


def repulsive_vector(depth, target_mask, params: PlannerParams, camera: CameraParams, e_cam, found=True):
    """Eqs (4)-(6) over C minus T -> (v_rep_cam (3,), d_min (), n_px () int32); depth (H, W) m, mask (H, W),
    T the mask of a found target (``found`` () bool; by default the mask is excluded as given).

    One call: the tiles of a ``tile_grid`` that hold a pixel nearer than e_z + c_az, only (all of them
    in one pass when more than MAX_TILE_FRACTION do); under ``vmap``: ``repulsive_vector_dense``;
    gradients: those of ``repulsive_vector_dense``. The same numbers up to float summation order.
    """
    return finish(repulsive_terms(depth, target_mask, params, camera, e_cam, found), params)


def pivot(v_rep_r, t, state: PivotState, params: PlannerParams):
    """Pivot on V_rep_r (3,) in B0 -> (v_repf (3,), new PivotState) (Sec. III-B, obstacle velocity)."""
    v = jnp.asarray(v_rep_r, jnp.float32)
    t = jnp.asarray(t, jnp.float32)
    dt = t - state.t
    usable = jnp.asarray(state.valid, bool) & (dt > 0) & (dt <= _STALE_FACTOR * params.dt_plan)
    rate = (v - state.v_rep_r) / jnp.where(usable, dt, 1.0)          # dV/dt
    a, n_v = normalize_with_norm(v, eps=_EPS_DIR)                    # unit V
    n_r = safe_norm(rate, eps=_EPS_DIR)
    along = jnp.dot(rate, a)
    perp = rate - along * a                                           # dV/dt orthogonal to V
    b, n_p = normalize_with_norm(perp, eps=_EPS_DIR)                 # unit, in the plane, toward dV/dt
    defined = n_p * n_p + along * along > _TINY                      # atan2(0, 0) has no gradient
    beta = jnp.arctan2(jnp.where(defined, n_p, 0.0), jnp.where(defined, along, 1.0))   # angle V, dV/dt
    delta = params.pivot_blend * (beta - 0.5 * math.pi)
    turned = n_v * (jnp.cos(delta) * a + jnp.sin(delta) * b)
    leaving = (usable & (n_v > _EPS_NORM) & (n_r > _EPS_NORM) & (n_p > _EPS_PLANE * n_r)
               & (beta > 0.5 * math.pi) & (params.pivot_blend > 0))
    v_repf = jnp.where(leaving, turned, v)
    return v_repf, PivotState(v_rep_r=v, t=t, valid=jnp.asarray(True))
