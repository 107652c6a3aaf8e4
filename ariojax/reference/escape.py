"""NumPy / OpenCV reference of Sec. III-C: local-minimum test, gap moments and the Table I action.

Follows docs/architecture.md ("Reading the paper") and the docstring of :mod:`ariojax.planner.escape`,
independently of the JAX code: full-resolution ``cv2.connectedComponentsWithStats`` (4-connectivity), the largest
component's contour (``cv2.findContours``) and ``cv2.moments`` on it (Green's formula, as the
paper). ``cv2.findContours`` traces pixel *centres*, which shrinks a region by half a pixel on each
side; to measure the pixel region itself the component's bounding-box crop is upsampled
``contour_upsample`` times (nearest) before tracing, which leaves a bias of half a sub-pixel
(``0.5 / contour_upsample`` px) on each side. Holes (obstacle islands inside a gap) are subtracted
(``RETR_CCOMP``); their traced contours are half a sub-pixel too large. Float64 throughout.

``lm_test`` = 1 (written from the escape module's docstring): the local minimum is the corridor test
(``ariojax.reference.corridor``) with the remembered points; the support's pixels are no obstacles; the
gap is the component holding the target's centre pixel (``gap_region``); its orientation and width come
from its walls (``wall_gap``: the structure tensor of the obstacle pixels 4-adjacent to it, gradients by
``cv2.filter2D``); Table I takes the gripper's footprint; the displacements come from this module's own
``ESCAPE_DISPLACEMENT`` table over ``EscapeAction``, scaled by ``line_scale``.
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np

from ariojax.npmath import clip_norm
from ariojax.params import CameraParams, PlannerParams
from ariojax.planner.types import EscapeAction
from ariojax.reference import corridor as ref_corridor

DEPTH_MARGIN = 0.02
NONE, ROTATE, UP, LEFT, RIGHT = (int(a) for a in EscapeAction)
EDGE_UNSEEN = 10.0
LINE_SCALE_MAX = 3.0
ROTATE_MIN = 0.17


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


def obstacle_extent(depth, obstacle, window, e_cam, camera: CameraParams, open_edges=False):
    """(z_obs, d_top, d_left, d_right) m: mean obstacle depth in the window and E's distances to the edges;
    ``open_edges``: an edge in the image's first / last row or column is unseen (EDGE_UNSEEN)."""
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
    if open_edges:
        d_top = EDGE_UNSEEN if rows.min() == 0 else d_top
        d_left = EDGE_UNSEEN if cols.min() == 0 else d_left
        d_right = EDGE_UNSEEN if cols.max() == int(camera.width) - 1 else d_right
    return z, d_top, d_left, d_right


def gap_region(cand, at_uv=None) -> np.ndarray:
    """The gap region (H, W) bool among the 4-connected components of the candidates (OpenCV): without
    ``at_uv`` the largest (the first in raster order on a tie); with it the component holding the pixel
    (floor u, floor v) (clipped into the image), or if that pixel is no candidate the component among its
    8 neighbours that starts first in raster order, or if none the largest."""
    cand = np.asarray(cand, bool)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(cand.astype(np.uint8), connectivity=4)
    if n <= 1:
        return np.zeros(cand.shape, bool)
    best = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    if at_uv is not None and np.all(np.isfinite(np.asarray(at_uv, np.float64))):
        h, w = cand.shape
        u = int(np.clip(np.floor(float(at_uv[0])), 0, w - 1))
        v = int(np.clip(np.floor(float(at_uv[1])), 0, h - 1))
        if labels[v, u] > 0:
            best = int(labels[v, u])
        else:
            near = {int(labels[y, x]) for y in range(max(v - 1, 0), min(v + 2, h))
                    for x in range(max(u - 1, 0), min(u + 2, w)) if labels[y, x] > 0}
            if near:   # OpenCV numbers components in raster order of their first pixel
                best = min(near)
    return labels == best


def _region_moments(region) -> dict:
    """Area moments of a bool region (cv2.moments of the filled region): m00, centroid, mu20, mu11, mu02."""
    m = cv2.moments(np.asarray(region, np.uint8), binaryImage=True)
    return dict(m00=m["m00"], m10=m["m10"], m01=m["m01"], mu20=m["mu20"], mu11=m["mu11"], mu02=m["mu02"])


def spread_px(m: dict, angle: float) -> float:
    """sqrt(12 s^2), s^2 the region's variance along the direction at ``angle`` (from +u toward +v), px."""
    if m["m00"] <= 0:
        return 0.0
    c, s = np.cos(angle), np.sin(angle)
    var = (m["mu20"] * c * c + 2.0 * m["mu11"] * c * s + m["mu02"] * s * s) / m["m00"]
    return float(np.sqrt(max(12.0 * var, 0.0)))


def wall_gap(obstacle, region) -> dict:
    """Gap orientation from its walls: the wall pixels are the obstacle pixels 4-adjacent to the region;
    g = the central-difference gradient of the obstacle mask (zero outside the image); the structure tensor
    sum g g^T over the walls has the walls' normal as its major eigenvector; phi_gap = that normal turned
    by pi/2, in (-pi/2, pi/2]; w_px = spread_px along the normal, l_px along phi_gap."""
    obstacle = np.asarray(obstacle, bool)
    region = np.asarray(region, bool)
    m = _region_moments(region)
    cross = np.array([[0, 1, 0], [1, 1, 1], [0, 1, 0]], np.uint8)
    wall = obstacle & (cv2.dilate(region.astype(np.uint8), cross, borderType=cv2.BORDER_CONSTANT,
                                  borderValue=0) > 0)
    f = obstacle.astype(np.float64)
    kx = np.array([[-0.5, 0.0, 0.5]])
    gx = cv2.filter2D(f, -1, kx, borderType=cv2.BORDER_CONSTANT)
    gy = cv2.filter2D(f, -1, kx.T, borderType=cv2.BORDER_CONSTANT)
    jxx, jxy, jyy = (float(np.sum(a[wall])) for a in (gx * gx, gx * gy, gy * gy))
    empty = dict(found=False, phi_gap=0.0, w_px=0.0, l_px=0.0, n_wall=int(wall.sum()), **m)
    if m["m00"] <= 0 or not wall.any() or not jxx + jyy > 0:
        return empty
    evals, evecs = np.linalg.eigh(np.array([[jxx, jxy], [jxy, jyy]]))
    nx, ny = evecs[:, 1]                                  # the major eigenvector: the walls' normal
    normal = float(np.arctan2(ny, nx))
    phi = (normal + np.pi / 2) % np.pi                     # the walls' direction, in [0, pi)
    phi = phi - np.pi if phi > np.pi / 2 else phi          # into (-pi/2, pi/2]
    return dict(found=True, phi_gap=float(phi), w_px=spread_px(m, normal), l_px=spread_px(m, phi),
                n_wall=int(wall.sum()), **m)


def table_i_action(gap_found, w_gap, d_top, d_left, d_right, gripper_width, params: PlannerParams,
                   l_gap=None, phi_gap=None) -> int:
    """Table I's choice: ROTATE when the gap fits, else UP or the nearer side (LEFT on a tie), never down.

    lm_test = 0: fits when w_gap > gripper_width + gap_margin; UP when d_top < d_e or both sides beyond d_side.
    lm_test = 1: fits when w_gap > 2 c_gy, l_gap > 2 c_gx and |phi_gap| > ROTATE_MIN; UP when its step
    d_top + c_gy is no longer than the nearer side's, min(d_left, d_right) + c_gx."""
    corridor = float(params.lm_test) > 0.5
    if corridor:
        fits = (gap_found and w_gap > 2.0 * float(params.c_gy) and l_gap > 2.0 * float(params.c_gx)
                and abs(phi_gap) > ROTATE_MIN)
        up = d_top + float(params.c_gy) <= min(d_left, d_right) + float(params.c_gx)
    else:
        fits = gap_found and w_gap > float(gripper_width) + float(params.gap_margin)
        up = d_top < float(params.d_e) or (d_left > float(params.d_side) and d_right > float(params.d_side))
    if fits:
        return ROTATE
    if up:
        return UP
    return LEFT if d_left <= d_right else RIGHT


# Table I's translations in the camera frame, one per EscapeAction; ``clear`` 1 adds the footprint (lm_test = 1)
ESCAPE_DISPLACEMENT = {
    EscapeAction.NONE: lambda d_top, d_left, d_right, clear, p: np.zeros(3),
    EscapeAction.ROTATE: lambda d_top, d_left, d_right, clear, p: np.zeros(3),
    EscapeAction.UP: lambda d_top, d_left, d_right, clear, p: np.array([0.0, -(d_top + clear * float(p.c_gy)), 0.0]),
    EscapeAction.LEFT: lambda d_top, d_left, d_right, clear, p: np.array([-(d_left + clear * float(p.c_gx)), 0.0, 0.0]),
    EscapeAction.RIGHT: lambda d_top, d_left, d_right, clear, p: np.array([d_right + clear * float(p.c_gx), 0.0, 0.0]),
}


def escape_displacement(action, d_top, d_left, d_right, r_wrist, params: PlannerParams) -> np.ndarray:
    """Table I's translation (3,) in B0 of ``action``."""
    clear = 1.0 if float(params.lm_test) > 0.5 else 0.0
    return np.asarray(r_wrist, np.float64) @ ESCAPE_DISPLACEMENT[EscapeAction(int(action))](
        d_top, d_left, d_right, clear, params)


def line_scale(target_d, z_obs, e_z, params: PlannerParams) -> float:
    """lm_test = 1: (d_T - e_z) / (d_T - z_obs) clipped to [1, LINE_SCALE_MAX] (LINE_SCALE_MAX when the
    obstacle is not nearer than the target); 1 for lm_test = 0."""
    if float(params.lm_test) <= 0.5:
        return 1.0
    d_t = float(target_d)
    if not d_t > z_obs:
        return LINE_SCALE_MAX
    return float(np.clip((d_t - float(e_z)) / max(d_t - z_obs, 1e-3), 1.0, LINE_SCALE_MAX))


def escape(depth, target, v_repf_b, v_attf_b, r_wrist, e_cam, gripper_width, params: PlannerParams,
           camera: CameraParams, depth_margin: float = DEPTH_MARGIN, contour_upsample: int = 4, p_cam=None,
           support=None, mem_points=None, mem_ok=None, goal=None) -> dict:
    """Table I: dict(local_minimum, action, v_p (6,), phi_gap, w_gap, d_top, d_left, d_right, gap_found, gap,
    blocked, z_block, disp (3,) B0)."""
    r = np.asarray(r_wrist, dtype=np.float64)
    e = np.asarray(e_cam, np.float64)
    p_cam = np.zeros(3) if p_cam is None else np.asarray(p_cam, np.float64)
    corridor = float(params.lm_test) > 0.5
    found = bool(target.found)
    if support is None:
        support = ref_corridor.support_height(depth, target, r, p_cam, camera)
    z_s, s_found = float(support[0]), bool(support[1]) and corridor
    blocked, z_block = False, float(camera.d_max)
    if corridor:
        stride = ref_corridor.corridor_stride(camera)
        sub = ref_corridor.support_mask(depth, z_s, s_found, r, p_cam, camera, stride)
        area, z_block = ref_corridor.corridor_area(depth, target, e, sub, params, camera, goal)
        blocked = found and area >= float(params.lm_min_area)
        if mem_points is not None:
            hit = ref_corridor.points_in_corridor(mem_points, mem_ok, target, e, params, camera, goal=goal)
            if hit.any():
                blocked = True
                z_block = min(z_block, float(np.min(np.maximum(np.asarray(mem_points, np.float64)[hit, 2], 0.0))))
        lm = blocked
    else:
        lm = local_minimum(depth, target, v_repf_b, v_attf_b, r, e, params, camera, depth_margin)
    out = dict(local_minimum=False, action=NONE, v_p=np.zeros(6), phi_gap=0.0, w_gap=0.0, d_top=0.0,
               d_left=0.0, d_right=0.0, gap_found=False, gap=None, blocked=blocked, z_block=z_block,
               disp=np.zeros(3))
    if not lm:
        return out
    # the analysis sees every s-th pixel (the corridor's grid): pixel u' = u / s, a camera of f / s, c / s
    s = ref_corridor.corridor_stride(camera)
    depth_s = np.asarray(depth)[::s, ::s]
    cam = dataclasses.replace(camera, width=depth_s.shape[1], height=depth_s.shape[0], fx=float(camera.fx) / s,
                              fy=float(camera.fy) / s, cx=float(camera.cx) / s, cy=float(camera.cy) / s)
    uv = np.asarray(target.uv, np.float64) / s
    obstacle = obstacle_mask(depth_s, target.d, np.asarray(target.mask, bool)[::s, ::s], cam, depth_margin)
    obstacle &= ~ref_corridor.support_mask(depth, z_s, s_found, r, p_cam, camera, s)
    window = gap_window(uv, params, cam)
    z, d_top, d_left, d_right = obstacle_extent(depth_s, obstacle, window, e, cam, open_edges=corridor)
    scale = z / np.sqrt(float(cam.fx) * float(cam.fy))
    if corridor:
        gap = wall_gap(obstacle & window, gap_region(gap_candidates(obstacle, window), uv))
        l_gap = gap["l_px"] * scale
    else:
        gap = gap_analysis(obstacle, window, contour_upsample)
        l_gap = None
    w_gap = gap["w_px"] * scale
    action = table_i_action(gap["found"], w_gap, d_top, d_left, d_right, gripper_width, params, l_gap,
                            gap["phi_gap"])
    dt = float(params.dt_plan)
    v_p = np.zeros(6)
    if action == ROTATE:
        v_p[3:] = clip_norm(r @ np.array([0.0, 0.0, gap["phi_gap"]]) / dt, float(params.omega_max))
    disp = escape_displacement(action, d_top, d_left, d_right, r, params)
    if action != ROTATE:
        v_p[:3] = clip_norm(disp / dt, min(float(params.v_max), float(params.v_escape)))
    out.update(local_minimum=True, action=action, v_p=v_p, phi_gap=float(gap["phi_gap"]), w_gap=float(w_gap),
               d_top=d_top, d_left=d_left, d_right=d_right, gap_found=bool(gap["found"]), gap=gap,
               disp=disp * line_scale(target.d, z, e[2], params))
    return out
