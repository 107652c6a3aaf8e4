"""NumPy reference of Sec. III-B: ellipsoid C, eqs (4)-(6), target exclusion, Flacco occlusion, pivot.

A direct float64 transcription of DESIGN.md section 3 (not of the JAX code): back-project every
valid pixel, keep those in C outside the target mask, compute C(O) as the ellipsoid's radius along
E->O, eq (5) from |D| and C(O), eq (4) per point, eq (6) sum/normalise with the closest point's
magnitude (ties: the first point in column-major pixel order). Same signatures as
:mod:`ariojax.planner.repulsive`, NumPy in and out.
"""

from __future__ import annotations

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


def _obstacle_points(depth, target_mask, camera: CameraParams, e_cam) -> np.ndarray:
    """Camera-frame points (N, 3) of valid non-target pixels, occluded ones moved to E's depth."""
    depth = np.asarray(depth, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        valid = (np.isfinite(depth) & (depth > 0) & (depth >= float(camera.d_min))
                 & (depth <= float(camera.d_max)))
    valid &= ~np.asarray(target_mask, dtype=bool)
    u, v = np.nonzero(valid.T)                         # column-major order: ties go to the first
    d = np.maximum(depth[v, u], float(e_cam[2]))     # Flacco: hidden space is occupied down to E
    x = (u - float(camera.cx)) * d / float(camera.fx)
    y = (v - float(camera.cy)) * d / float(camera.fy)
    return np.stack([x, y, d], axis=-1)


def repulsive_vector(depth, target_mask, params: PlannerParams, camera: CameraParams, e_cam):
    """Eqs (4)-(6) -> (v_rep_cam (3,), d_min (), n_px ()) over the obstacle points of C minus T."""
    e = np.asarray(e_cam, dtype=np.float64)
    o = _obstacle_points(depth, target_mask, camera, e)
    rel = o - e                                       # D(E, O) points from E to O
    inside = np.sum((rel / _axes(params)) ** 2, axis=-1) < 1.0
    rel = rel[inside]
    n_px = int(rel.shape[0])
    if n_px == 0:
        return np.zeros(3), float(NO_OBSTACLE_DIST), 0
    dist = np.linalg.norm(rel, axis=-1)
    has_dir = dist > 0.0
    unit = np.zeros_like(rel)
    unit[has_dir] = rel[has_dir] / dist[has_dir, None]
    c_o = np.full(n_px, float(params.c_az))
    c_o[has_dir] = ellipsoid_radius(unit[has_dir], params)
    mag = magnitude(dist, c_o, params)
    v_points = mag[:, None] * (-unit)                 # eq (4): along (e - o) / |e - o|
    total = v_points.sum(axis=0)
    k = int(np.argmin(dist))
    norm = np.linalg.norm(total)
    defined = norm > _EPS_SUM * n_px * float(params.v_max)
    direction = total / norm if defined else np.zeros(3)
    return direction * mag[k], float(dist[k]), n_px


def pivot(v_rep_r, t, state: PivotState, params: PlannerParams):
    """Pivot on the B0 vector -> (v_repf (3,), new PivotState); see DESIGN.md section 3."""
    v = np.asarray(v_rep_r, dtype=np.float64)
    new_state = PivotState(v_rep_r=v.copy(), t=float(t), valid=True)
    dt = float(t) - float(state.t)
    if not bool(state.valid) or dt <= 0.0 or dt > 4.0 * float(params.dt_plan):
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
