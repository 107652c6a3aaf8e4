"""NumPy reference of Sec. III-B: ellipsoid C, eqs (4)-(6), target exclusion, Flacco occlusion, pivot.

A direct float64 transcription of the readings in docs/architecture.md ("Reading the paper") and of the docstring of
:mod:`ariojax.planner.repulsive`, independent of its code: back-project every valid pixel, keep those in C
outside the target mask, compute C(O) as the ellipsoid's radius along E->O, eq (5) from |D| and C(O),
eq (4) per point, eq (6) sum/normalise with the closest point's magnitude (closest by |o - e| or, with
``rep_closest_q``, by the C-normalised form; ties: the first point in column-major pixel order). Point
sets (pixels, remembered 3-D points) give ``Terms`` that ``combine``; ``finish`` gives eq (6). The
arm-link repulsion loops over points and segments. Same signatures as :mod:`ariojax.planner.repulsive`,
NumPy in and out.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ariojax.params import CameraParams, PlannerParams
from ariojax.planner.types import NO_OBSTACLE_DIST, PivotState

_EPS_NORM = 1e-9    # below this a direction is undefined (m or m/s)
_EPS_SUM = 1e-6     # eq (6) sum shorter than this times n_px * V_m: directions cancel, no direction


def _axes(params: PlannerParams) -> np.ndarray:
    """Semi-axes (3,) of C."""
    return np.array([params.c_ax, params.c_ay, params.c_az], dtype=np.float64)


def ellipsoid_radius(direction, params: PlannerParams) -> np.ndarray:
    """C(O): radius of C along unit direction(s) (..., 3), 1 / sqrt(sum((dir_i / a_i)^2))."""
    direction = np.asarray(direction, dtype=np.float64)
    return 1.0 / np.sqrt(np.sum((direction / _axes(params)) ** 2, axis=-1))


def magnitude(dist, c_o, params: PlannerParams) -> np.ndarray:
    """Eq (5): V_m / (1 + exp((|D| * 2 / C(O) - 1) * gamma))."""
    dist = np.asarray(dist, dtype=np.float64)
    c_o = np.asarray(c_o, dtype=np.float64)
    with np.errstate(over="ignore"):
        return float(params.v_max) / (1.0 + np.exp((dist * 2.0 / c_o - 1.0) * float(params.gamma)))


def _obstacle_points(depth, target_mask, camera: CameraParams, e_cam, found=True) -> np.ndarray:
    """Camera-frame points (N, 3) of valid pixels outside the mask of a found target (``found``), in
    column-major pixel order, occluded ones (nearer than E) moved to E's depth."""
    depth = np.asarray(depth, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        valid = (np.isfinite(depth) & (depth > 0) & (depth >= float(camera.d_min))
                 & (depth <= float(camera.d_max)))
    if bool(found):
        valid &= ~np.asarray(target_mask, dtype=bool)
    u, v = np.nonzero(valid.T)                         # column-major order: ties go to the first
    d = np.maximum(depth[v, u], float(e_cam[2]))     # Flacco: hidden space is occupied down to E
    x = (u - float(camera.cx)) * d / float(camera.fx)
    y = (v - float(camera.cy)) * d / float(camera.fy)
    return np.stack([x, y, d], axis=-1)


@dataclass(frozen=True)
class Terms:
    """Eq (6)'s ingredients of a point set: total (3,) the sum of the eq (4) vectors divided by V_m (camera
    frame); r_min (3,) o - e of the closest point (zeros when none); m_min its metric (inf when none); n the
    number of points in C."""

    total: np.ndarray
    r_min: np.ndarray
    m_min: float
    n: int


def closest_scale(params: PlannerParams) -> np.ndarray:
    """Per-axis scale of the closeness metric sum((scale_i r_i)^2): 1 / a (rep_closest_q) or ones (Euclidean)."""
    return 1.0 / _axes(params) if float(params.rep_closest_q) > 0.5 else np.ones(3)


def terms_of_points(o, params: PlannerParams, e_cam) -> Terms:
    """Terms of obstacle points o (N, 3) (occlusion rule already applied; ties: the first in o's order)."""
    e = np.asarray(e_cam, dtype=np.float64)
    rel = np.asarray(o, np.float64).reshape(-1, 3) - e     # D(E, O) points from E to O
    rel = rel[np.sum((rel / _axes(params)) ** 2, axis=-1) < 1.0]
    n = int(rel.shape[0])
    if n == 0:
        return Terms(total=np.zeros(3), r_min=np.zeros(3), m_min=float("inf"), n=0)
    dist = np.linalg.norm(rel, axis=-1)
    has_dir = dist > 0.0
    unit = np.zeros_like(rel)
    unit[has_dir] = rel[has_dir] / dist[has_dir, None]
    c_o = np.full(n, float(params.c_az))
    c_o[has_dir] = ellipsoid_radius(unit[has_dir], params)
    mag = magnitude(dist, c_o, params)
    total = np.sum(mag[:, None] * (-unit), axis=0) / float(params.v_max)   # eq (4): along (e - o) / |e - o|
    metric = np.sum((rel * closest_scale(params)) ** 2, axis=-1)
    k = int(np.argmin(metric))
    return Terms(total=total, r_min=rel[k].copy(), m_min=float(metric[k]), n=n)


def repulsive_terms(depth, target_mask, params: PlannerParams, camera: CameraParams, e_cam, found=True) -> Terms:
    """Terms of the pixels of C minus T (T: the mask, when ``found``)."""
    return terms_of_points(_obstacle_points(depth, target_mask, camera, e_cam, found), params, e_cam)


def point_terms(points, ok, params: PlannerParams, e_cam) -> Terms:
    """Terms of 3-D points (K, 3) camera frame where ``ok``, by the pixels' rules (occlusion rule included)."""
    o = np.asarray(points, np.float64).reshape(-1, 3)[np.asarray(ok, bool)].copy()
    o[:, 2] = np.maximum(o[:, 2], float(e_cam[2]))
    return terms_of_points(o, params, e_cam)


def combine(a: Terms, b: Terms) -> Terms:
    """Terms of the union: sums added, the closest point of either (a's on a tie)."""
    first = a.m_min <= b.m_min
    return Terms(total=a.total + b.total, r_min=(a.r_min if first else b.r_min).copy(),
                 m_min=min(a.m_min, b.m_min), n=a.n + b.n)


def finish(terms: Terms, params: PlannerParams):
    """Eq (6) -> (v_rep_cam (3,), d_min = |o - e| of the closest point, n): the sum's direction, the closest
    point's eq (5) magnitude; zero (and NO_OBSTACLE_DIST) without points, zero when the sum cancels."""
    if terms.n == 0:
        return np.zeros(3), float(NO_OBSTACLE_DIST), 0
    r = np.asarray(terms.r_min, np.float64)
    dist = float(np.linalg.norm(r))
    c_o = float(ellipsoid_radius(r / dist, params)) if dist > 0 else float(params.c_az)
    mag = float(magnitude(dist, c_o, params))
    norm = float(np.linalg.norm(terms.total))
    if not norm > _EPS_SUM * terms.n:
        return np.zeros(3), dist, terms.n
    return terms.total / norm * mag, dist, terms.n


def repulsive_vector(depth, target_mask, params: PlannerParams, camera: CameraParams, e_cam, found=True):
    """Eqs (4)-(6) -> (v_rep_cam (3,), d_min (), n_px ()) over the obstacle points of C minus T."""
    return finish(repulsive_terms(depth, target_mask, params, camera, e_cam, found), params)


def link_repulsion(points, ok, starts, ends, params: PlannerParams) -> np.ndarray:
    """Arm-link repulsion (3,) in B0 applied at E: every remembered point (``ok``) whose clearance c (distance
    to a link segment minus arm_radius) is below arm_margin pushes that link from the point toward the
    segment with V_m / (1 + exp((2 max(c, 0) / arm_margin - 1) gamma)); the pushes' direction, the strongest
    push's magnitude, times arm_rep."""
    total, strongest = np.zeros(3), 0.0
    gain = float(params.arm_rep)
    margin = max(float(params.arm_margin), 1e-6)
    for p, use in zip(np.asarray(points, np.float64).reshape(-1, 3), np.asarray(ok, bool).reshape(-1)):
        if not use:
            continue
        for a, b in zip(np.asarray(starts, np.float64), np.asarray(ends, np.float64)):
            seg = b - a
            s = float(np.clip(np.dot(p - a, seg) / max(float(seg @ seg), 1e-12), 0.0, 1.0))
            to_link = a + s * seg - p
            dist = max(float(np.linalg.norm(to_link)), 1e-6)
            c = dist - float(params.arm_radius)
            if not c < margin:
                continue
            with np.errstate(over="ignore"):
                mag = float(params.v_max) / (1.0 + np.exp((2.0 * max(c, 0.0) / margin - 1.0) * float(params.gamma)))
            total += mag * to_link / dist
            strongest = max(strongest, mag)
    n = float(np.linalg.norm(total))
    return total / n * strongest * gain if n > 0 else np.zeros(3)


def pivot(v_rep_r, t, state: PivotState, params: PlannerParams):
    """Pivot on the B0 vector -> (v_repf (3,), new PivotState); the reading: docs/architecture.md, "Pivot"."""
    v = np.asarray(v_rep_r, dtype=np.float64)
    new_state = PivotState(v_rep_r=v.copy(), t=float(t), valid=True)
    dt = float(t) - float(state.t)
    if not bool(state.valid) or dt <= 0.0 or dt > 4.0 * float(params.dt_plan) or float(params.pivot_blend) <= 0.0:
        return v.copy(), new_state
    rate = (v - np.asarray(state.v_rep_r, dtype=np.float64)) / dt     # dV/dt
    nv, nr = np.linalg.norm(v), np.linalg.norm(rate)
    if nv < _EPS_NORM or nr < _EPS_NORM:
        return v.copy(), new_state
    cos_beta = np.clip(np.dot(v, rate) / (nv * nr), -1.0, 1.0)
    beta = np.arccos(cos_beta)
    if beta <= np.pi / 2:
        return v.copy(), new_state                   # obstacle approaching: unchanged
    # Rotate v about the normal of the (v, rate) plane, toward rate, by blend * (beta - pi/2).
    axis = np.cross(v, rate)
    na = np.linalg.norm(axis)
    if na < 1e-6 * nv * nr:
        return v.copy(), new_state                   # v anti-parallel to dV: no plane
    axis /= na
    delta = float(params.pivot_blend) * (beta - np.pi / 2)
    rotated = (v * np.cos(delta) + np.cross(axis, v) * np.sin(delta)
               + axis * np.dot(axis, v) * (1.0 - np.cos(delta)))    # Rodrigues
    return rotated, new_state
