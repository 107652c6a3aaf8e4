"""NumPy reference of the support surface and the gripper's corridor to the target (Sec. III-C).

Float64, written from the module docstring of :mod:`ariojax.planner.corridor` (not from its code):
heights in B0 from the camera pose, a histogram of the heights below the target's centre, the corridor
as a box swept from E to the target in the frame (u, x_g, y_g). Same signatures as the JAX module
where they overlap, NumPy in and out.
"""

from __future__ import annotations

import numpy as np

from ariojax.params import CameraParams, PlannerParams

SUPPORT_BIN = 0.015
SUPPORT_BINS = 32
SUPPORT_TOL = 0.02
SUPPORT_MIN_FRAC = 0.05
SUPPORT_MIN_DROP = 0.01
PALM_BACK = 0.10


def corridor_stride(camera: CameraParams) -> int:
    """Subsampling step of the corridor and support passes: max(1, W // 160)."""
    return max(1, int(camera.width) // 160)


def valid(d, camera: CameraParams) -> np.ndarray:
    """Valid depth: finite, positive, within [d_min, d_max]."""
    d = np.asarray(d, np.float64)
    with np.errstate(invalid="ignore"):
        return np.isfinite(d) & (d > 0) & (d >= float(camera.d_min)) & (d <= float(camera.d_max))


def _grid(camera: CameraParams, stride: int):
    """(u (W',), v (H',)) pixel coordinates of the subsampled grid."""
    return np.arange(0, int(camera.width), stride, dtype=np.float64), np.arange(0, int(camera.height), stride,
                                                                                 dtype=np.float64)


def target_centre(target, camera: CameraParams) -> np.ndarray:
    """T (3,): the target's centre pixel back-projected at its median depth, camera frame."""
    u, v = np.asarray(target.uv, np.float64)
    d = float(target.d)
    return np.array([(u - float(camera.cx)) * d / float(camera.fx), (v - float(camera.cy)) * d / float(camera.fy), d])


def camera_points(depth, camera: CameraParams, stride: int = 1) -> np.ndarray:
    """Camera-frame points (H', W', 3) of the subsampled pixels (invalid pixels give meaningless points)."""
    d = np.asarray(depth, np.float64)[::stride, ::stride]
    d = np.where(np.isfinite(d), d, 0.0)
    u, v = _grid(camera, stride)
    x = (u[None, :] - float(camera.cx)) / float(camera.fx) * d
    y = (v[:, None] - float(camera.cy)) / float(camera.fy) * d
    return np.stack([x, y, d], axis=-1)


def pixel_heights(depth, r_wrist, p_cam, camera: CameraParams, stride: int = 1) -> np.ndarray:
    """Heights in B0 (H', W'): the z of p_cam + R_wrist o for every (subsampled) pixel's point o."""
    pts = camera_points(depth, camera, stride)
    return float(np.asarray(p_cam, np.float64)[2]) + pts @ np.asarray(r_wrist, np.float64)[2]


def support_height(depth, target, r_wrist, p_cam, camera: CameraParams) -> tuple[float, bool]:
    """(z_s, found): the most populated SUPPORT_BIN-wide height bin among the SUPPORT_BINS bins below the
    target's centre lowered by SUPPORT_MIN_DROP, over the subsampled valid pixels; found when the target is
    and the bin holds at least SUPPORT_MIN_FRAC of those pixels (and at least one)."""
    s = corridor_stride(camera)
    d = np.asarray(depth, np.float64)[::s, ::s]
    ok = valid(d, camera)
    z = pixel_heights(depth, r_wrist, p_cam, camera, s)
    t_b0 = np.asarray(p_cam, np.float64) + np.asarray(r_wrist, np.float64) @ target_centre(target, camera)
    top = t_b0[2] - SUPPORT_MIN_DROP
    counts = np.zeros(SUPPORT_BINS)
    for k in range(SUPPORT_BINS):        # bin k: heights in (top - (k + 1) BIN, top - k BIN]
        below = (top - z) / SUPPORT_BIN
        counts[k] = np.count_nonzero(ok & (below >= k) & (below < k + 1))
    best = int(np.argmax(counts))
    n_valid = max(int(np.count_nonzero(ok)), 1)
    found = bool(target.found) and counts[best] > 0 and counts[best] >= SUPPORT_MIN_FRAC * n_valid
    return float(top - (best + 0.5) * SUPPORT_BIN), found


def support_mask(depth, z_s, found, r_wrist, p_cam, camera: CameraParams, stride: int = 1) -> np.ndarray:
    """(H', W') bool: valid (subsampled) pixels whose height is at most z_s + SUPPORT_TOL (none when not found)."""
    d = np.asarray(depth, np.float64)[::stride, ::stride]
    if not found:
        return np.zeros(d.shape, bool)
    return valid(d, camera) & (pixel_heights(depth, r_wrist, p_cam, camera, stride) <= float(z_s) + SUPPORT_TOL)


def corridor_frame(target, e_cam, camera: CameraParams, goal=None):
    """(e, length, u, x_g, y_g): E, |end - E| and the corridor's unit axes (along, jaw axis, thickness);
    the end is ``goal`` (camera frame) when given, else the target's centre."""
    e = np.asarray(e_cam, np.float64)
    end = target_centre(target, camera) if goal is None else np.asarray(goal, np.float64)
    w = end - e
    length = max(float(np.linalg.norm(w)), 1e-6)
    u = w / length
    x_g = np.array([1.0, 0.0, 0.0]) - u[0] * u          # camera x made orthogonal to u
    x_g = x_g / max(float(np.linalg.norm(x_g)), 1e-6)
    return e, length, u, x_g, np.cross(u, x_g)


def _in_box(r, length, u, x_g, y_g, params: PlannerParams) -> np.ndarray:
    """Offsets r (..., 3) from E inside the box swept along u: 0 <= r.u <= length, |r.x_g| <= c_gx, |r.y_g| <= c_gy."""
    along = r @ u
    return ((along >= 0) & (along <= length) & (np.abs(r @ x_g) <= float(params.c_gx))
            & (np.abs(r @ y_g) <= float(params.c_gy)))


def corridor_area(depth, target, e_cam, support, params: PlannerParams, camera: CameraParams,
                  goal=None) -> tuple[float, float]:
    """(blocked area m^2, nearest blocking depth m, d_max when none): the subsampled valid pixels, not the
    target's mask nor ``support`` (on the subsampled grid), in the corridor or in front of the palm (nearer
    than E, within the footprint about the optical axis); each pixel's area (d / fx)(d / fy) times stride^2."""
    s = corridor_stride(camera)
    d = np.asarray(depth, np.float64)[::s, ::s]
    if not bool(target.found):
        return 0.0, float(camera.d_max)
    obstacle = valid(d, camera) & ~np.asarray(target.mask, bool)[::s, ::s] & ~np.asarray(support, bool)
    e, length, u, x_g, y_g = corridor_frame(target, e_cam, camera, goal)
    r = camera_points(depth, camera, s) - e
    palm = (r[..., 2] < 0) & (np.abs(r[..., 0]) <= float(params.c_gx)) & (np.abs(r[..., 1]) <= float(params.c_gy))
    inside = obstacle & (_in_box(r, length, u, x_g, y_g, params) | palm)
    if not inside.any():
        return 0.0, float(camera.d_max)
    dd = d[inside]
    area = float(np.sum(dd * dd)) / (float(camera.fx) * float(camera.fy)) * s * s
    return area, float(min(dd.min(), float(camera.d_max)))


def points_in_corridor(points, ok, target, e_cam, params: PlannerParams, camera: CameraParams,
                       back: float = PALM_BACK, goal=None) -> np.ndarray:
    """(K,) bool: points (K, 3) camera frame (``ok`` (K,)) inside the corridor box of E or of E moved back
    along the optical axis by 0, back / 2 or back (the same axes and length); none when the target is not found."""
    pts = np.asarray(points, np.float64).reshape(-1, 3)
    if not bool(target.found):
        return np.zeros(pts.shape[0], bool)
    e, length, u, x_g, y_g = corridor_frame(target, e_cam, camera, goal)
    hit = np.zeros(pts.shape[0], bool)
    for b in (0.0, 0.5 * back, back):
        hit |= _in_box(pts - (e - np.array([0.0, 0.0, b])), length, u, x_g, y_g, params)
    return hit & np.asarray(ok, bool)
