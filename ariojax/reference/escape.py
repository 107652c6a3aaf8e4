"""NumPy / OpenCV reference of Sec. III-C: local-minimum test, gap moments and the Table I action.

Written from DESIGN.md section 3 and the brief of :mod:`ariojax.planner.escape` (not from the JAX
code): full-resolution ``cv2.connectedComponentsWithStats`` (4-connectivity), the largest
component's contour (``cv2.findContours``) and ``cv2.moments`` on it (Green's formula, as the
paper). ``cv2.findContours`` traces pixel *centres*, which shrinks a region by half a pixel on each
side; to measure the pixel region itself the component's bounding-box crop is upsampled
``contour_upsample`` times (nearest) before tracing, which leaves a bias of half a sub-pixel
(``0.5 / contour_upsample`` px) on each side. Holes (obstacle islands inside a gap) are subtracted
(``RETR_CCOMP``); their traced contours are half a sub-pixel too large. Float64 throughout.
"""

from __future__ import annotations

import cv2
import numpy as np

from ariojax.params import CameraParams, PlannerParams

DEPTH_MARGIN = 0.02
NONE, ROTATE, UP, LEFT, RIGHT = 0, 1, 2, 3, 4   # EscapeAction values


def _valid(depth, camera: CameraParams) -> np.ndarray:
    depth = np.asarray(depth, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        return (np.isfinite(depth) & (depth > 0) & (depth >= float(camera.d_min))
                & (depth <= float(camera.d_max)))


def _clean_depth(depth, camera: CameraParams) -> np.ndarray:
    depth = np.asarray(depth, dtype=np.float64)
    return np.where(_valid(depth, camera), depth, 0.0)


def front_obstacle_px(depth, target_mask, target_d, e_cam, params: PlannerParams, camera: CameraParams,
                      depth_margin: float = DEPTH_MARGIN) -> int:
    """Pixels of C minus T nearer than target depth - margin (Flacco occlusion: nearer than E -> at E's depth)."""
    d = _clean_depth(depth, camera)
    ok = _valid(depth, camera) & ~np.asarray(target_mask, bool) & (d < float(target_d) - depth_margin)
    rows, cols = np.nonzero(ok)
    e = np.asarray(e_cam, dtype=np.float64)
    z = np.maximum(d[rows, cols], e[2])
    pts = np.stack([(cols - float(camera.cx)) * z / float(camera.fx),
                    (rows - float(camera.cy)) * z / float(camera.fy), z], axis=-1)
    axes = np.array([params.c_ax, params.c_ay, params.c_az], dtype=np.float64)
    return int(np.count_nonzero(np.sum(((pts - e) / axes) ** 2, axis=-1) < 1.0))


def local_minimum(depth, target, v_repf_b, v_attf_b, r_wrist, e_cam, params: PlannerParams,
                  camera: CameraParams, depth_margin: float = DEPTH_MARGIN) -> bool:
    """Found, >= lm_min_px pixels of C in front of T, V_repf within lm_angle of -z_cam, opposing V_attf."""
    if not bool(target.found):
        return False
    v_b = np.asarray(v_repf_b, dtype=np.float64)
    v_cam = np.asarray(r_wrist, dtype=np.float64).T @ v_b
    norm = np.linalg.norm(v_cam)
    if norm <= 1e-9:
        return False
    angle = np.arccos(np.clip(-v_cam[2] / norm, -1.0, 1.0))
    if not angle < float(params.lm_angle):
        return False
    if not float(v_b @ np.asarray(v_attf_b, dtype=np.float64)[:3]) < 0.0:
        return False
    n = front_obstacle_px(depth, target.mask, target.d, e_cam, params, camera, depth_margin)
    return n >= float(params.lm_min_px)


def obstacle_mask(depth, target_d, target_mask, camera: CameraParams,
                  depth_margin: float = DEPTH_MARGIN) -> np.ndarray:
    """Valid pixels nearer than target depth - margin, outside the target mask."""
    d = _clean_depth(depth, camera)
    return _valid(depth, camera) & (d < float(target_d) - depth_margin) & ~np.asarray(target_mask, bool)


def gap_window(uv, params: PlannerParams, camera: CameraParams) -> np.ndarray:
    """Box of half size gap_window * W px around the target's pixel centre."""
    h, w = int(camera.height), int(camera.width)
    half = float(params.gap_window) * w
    rows = np.abs(np.arange(h) - float(uv[1])) <= half
    cols = np.abs(np.arange(w) - float(uv[0])) <= half
    return rows[:, None] & cols[None, :]


def gap_candidates(obstacle, window) -> np.ndarray:
    """Free window pixels with window obstacles on both sides in their row or in their column."""
    obs = np.asarray(obstacle, bool) & np.asarray(window, bool)
    # obstacles strictly left / right (running "any" along the row), above / below (along the column)
    left = np.logical_or.accumulate(obs, axis=1)
    right = np.logical_or.accumulate(obs[:, ::-1], axis=1)[:, ::-1]
    up = np.logical_or.accumulate(obs, axis=0)
    down = np.logical_or.accumulate(obs[::-1, :], axis=0)[::-1, :]
    free = np.asarray(window, bool) & ~np.asarray(obstacle, bool)
    return free & ((left & right) | (up & down))


def contour_moments(region, contour_upsample: int = 4) -> dict:
    """Raw moments m00, m10, m01, m20, m11, m02 (pixel units) of a bool region by Green's formula on its contours."""
    k = int(contour_upsample)
    region = np.asarray(region, bool)
    rows, cols = np.nonzero(region)
    if rows.size == 0:
        return dict.fromkeys(("m00", "m10", "m01", "m20", "m11", "m02"), 0.0)
    r0, c0 = int(rows.min()), int(cols.min())
    crop = region[r0:rows.max() + 1, c0:cols.max() + 1].astype(np.uint8)
    big = np.repeat(np.repeat(crop, k, axis=0), k, axis=1)
    big = cv2.copyMakeBorder(big, 1, 1, 1, 1, cv2.BORDER_CONSTANT, value=0)
    contours, hierarchy = cv2.findContours(big, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE)
    keys = ("m00", "m10", "m01", "m20", "m11", "m02")
    tot = dict.fromkeys(keys, 0.0)
    for i, cnt in enumerate(contours):
        sign = -1.0 if hierarchy[0][i][3] >= 0 else 1.0      # a hole has a parent
        mom = cv2.moments(cnt)
        for key in keys:
            tot[key] += sign * mom[key]
    # sub-pixel coordinates X of the crop (with its 1-px border) -> pixel u = c0 + (X - 1 - (k - 1) / 2) / k
    m00 = tot["m00"]
    if m00 <= 0:
        return dict.fromkeys(keys, 0.0)
    cx, cy = tot["m10"] / m00, tot["m01"] / m00
    mu20 = tot["m20"] - cx * tot["m10"]
    mu11 = tot["m11"] - cx * tot["m01"]
    mu02 = tot["m02"] - cy * tot["m01"]
    off = 1.0 + (k - 1) / 2.0
    a = m00 / k ** 2
    u_c, v_c = c0 + (cx - off) / k, r0 + (cy - off) / k
    c20, c11, c02 = mu20 / k ** 4, mu11 / k ** 4, mu02 / k ** 4
    return dict(m00=a, m10=a * u_c, m01=a * v_c, m20=c20 + a * u_c ** 2, m11=c11 + a * u_c * v_c,
                m02=c02 + a * v_c ** 2)


def gap_analysis(obstacle, window, contour_upsample: int = 4) -> dict:
    """Largest 4-connected gap: found, m00, m10, m01, mu20, mu11, mu02, phi_gap, w_px, region (H, W) bool."""
    cand = gap_candidates(obstacle, window).astype(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(cand, connectivity=4)
    empty = dict(found=False, m00=0.0, m10=0.0, m01=0.0, mu20=0.0, mu11=0.0, mu02=0.0, phi_gap=0.0,
                 w_px=0.0, region=np.zeros(cand.shape, bool))
    if n <= 1:
        return empty
    best = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    region = labels == best
    m = contour_moments(region, contour_upsample)
    if m["m00"] <= 0:
        return empty
    cu, cv_ = m["m10"] / m["m00"], m["m01"] / m["m00"]
    mu20 = m["m20"] - m["m00"] * cu ** 2
    mu11 = m["m11"] - m["m00"] * cu * cv_
    mu02 = m["m02"] - m["m00"] * cv_ ** 2
    cov = np.array([[mu20, mu11], [mu11, mu02]])
    lam_min = max(float(np.linalg.eigvalsh(cov)[0]), 0.0)
    return dict(found=True, m00=m["m00"], m10=m["m10"], m01=m["m01"], mu20=mu20, mu11=mu11, mu02=mu02,
                phi_gap=0.5 * np.arctan2(2.0 * mu11, mu20 - mu02), w_px=np.sqrt(12.0 * lam_min / m["m00"]),
                region=region)


def obstacle_extent(depth, obstacle, window, e_cam, camera: CameraParams):
    """(z_obs, d_top, d_left, d_right) m: mean obstacle depth in the window and E's distances to the edges."""
    obs = np.asarray(obstacle, bool) & np.asarray(window, bool)
    if not obs.any():
        return 0.0, 0.0, 0.0, 0.0
    d = _clean_depth(depth, camera)
    z = float(d[obs].mean())
    rows, cols = np.nonzero(obs)
    e = np.asarray(e_cam, dtype=np.float64)
    u_e = float(camera.fx) * e[0] / e[2] + float(camera.cx)
    v_e = float(camera.fy) * e[1] / e[2] + float(camera.cy)
    d_top = max(v_e - rows.min(), 0.0) * z / float(camera.fy)
    d_left = max(u_e - cols.min(), 0.0) * z / float(camera.fx)
    d_right = max(cols.max() - u_e, 0.0) * z / float(camera.fx)
    return z, d_top, d_left, d_right


def _clip(x, limit):
    n = np.linalg.norm(x)
    return x * (limit / n) if n > limit else x


def escape(depth, target, v_repf_b, v_attf_b, r_wrist, e_cam, gripper_width, params: PlannerParams,
           camera: CameraParams, depth_margin: float = DEPTH_MARGIN, contour_upsample: int = 4) -> dict:
    """Table I: dict(local_minimum, action, v_p (6,), phi_gap, w_gap, d_top, d_left, d_right, gap_found, gap)."""
    out = dict(local_minimum=False, action=NONE, v_p=np.zeros(6), phi_gap=0.0, w_gap=0.0, d_top=0.0,
               d_left=0.0, d_right=0.0, gap_found=False, gap=None)
    if not local_minimum(depth, target, v_repf_b, v_attf_b, r_wrist, e_cam, params, camera, depth_margin):
        return out
    obstacle = obstacle_mask(depth, target.d, target.mask, camera, depth_margin)
    window = gap_window(target.uv, params, camera)
    gap = gap_analysis(obstacle, window, contour_upsample)
    z, d_top, d_left, d_right = obstacle_extent(depth, obstacle, window, e_cam, camera)
    w_gap = gap["w_px"] * z / np.sqrt(float(camera.fx) * float(camera.fy))
    r = np.asarray(r_wrist, dtype=np.float64)
    dt = float(params.dt_plan)
    v_p = np.zeros(6)
    if gap["found"] and w_gap > float(gripper_width) + float(params.gap_margin):
        action = ROTATE
        v_p[3:] = _clip(r @ np.array([0.0, 0.0, gap["phi_gap"]]) / dt, float(params.omega_max))
    else:
        if d_top < float(params.d_e) or (d_left > float(params.d_side) and d_right > float(params.d_side)):
            action, step = UP, np.array([0.0, -d_top, 0.0])
        elif d_left <= d_right:
            action, step = LEFT, np.array([-d_left, 0.0, 0.0])
        else:
            action, step = RIGHT, np.array([d_right, 0.0, 0.0])
        v_p[:3] = _clip(r @ step / dt, float(params.v_max))
    out.update(local_minimum=True, action=action, v_p=v_p, phi_gap=float(gap["phi_gap"]), w_gap=float(w_gap),
               d_top=d_top, d_left=d_left, d_right=d_right, gap_found=bool(gap["found"]), gap=gap)
    return out
