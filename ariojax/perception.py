"""Host-side target perception (robot path): colour model, back projection, CamShift tracking.

The paper finds the target by colour and tracks it with CamShift (Bradski 1998), then projects it
into depth space (Sec. III-A, V). Per frame, :func:`track`:

1. checks the frame at the boundary (:func:`check_frame`: shapes, dtypes, units -> ``ValueError``);
2. back-projects the colour model onto the colour image (:func:`back_project`, uint8 0..255);
3. runs ``cv2.CamShift`` from the previous track window; when there is no window, or the tracked
   mass falls below ``min_area_px``, re-detects by a global search of the back projection (the
   largest connected blob above ``bp_thresh``) and runs CamShift from there;
4. target mask = back projection >= ``bp_thresh`` inside CamShift's rotated rectangle (grown by
   ``box_margin``); ``uv`` and ``wh`` come from the mask's area moments (``cv2.moments``; CamShift
   rounds its centre to whole pixels), ``phi`` from CamShift's rotated rectangle (its longer side's
   angle in (u right, v down), wrapped to (-pi/2, pi/2]); colour pixels map to depth pixels through
   the ``CameraParams`` registration;
5. ``d`` = median valid depth over the target's depth pixels, ``theta`` from a least-squares plane
   fit (``np.linalg.lstsq``), ``found`` false when the target is not in view, has no valid depth, or
   (with a :class:`~ariojax.perception_jax.ReachCheck`) lies beyond the arm's reach.

Conventions (depth-resolution mask sampling, ``wh``, ``phi``, ``theta``) are those of
:mod:`ariojax.perception_jax`, the batched JAX path, so both give the same ``TargetObs``. The
returned ``TargetObs`` holds NumPy arrays (``plan_step`` takes them as they are).
"""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np

from ariojax.params import CameraParams
from ariojax.perception_jax import (PLANE_COND_EPS, PLANE_MIN_PX, ColorRange, ReachCheck, arm_reach,
                                    make_reach_check, reach_check_at, red_range,
                                    shoulder_position)
from ariojax.planner.types import TargetObs

__all__ = ["ColorModel", "TrackerConfig", "TrackerState", "ColorRange", "ReachCheck", "arm_reach",
           "make_reach_check", "reach_check_at", "shoulder_position", "red_range", "make_color_model", "back_project",
           "check_frame", "color_shape", "detect_window", "make_tracker", "track", "depth_mask",
           "median_depth", "plane_tilt", "rect_phi", "target_in_reach"]


@dataclasses.dataclass(frozen=True)
class ColorModel:
    """A target colour model: a hue-saturation histogram (h_bins, s_bins) float32 0..255 with
    ``v_min`` / ``s_min`` gates (from a template), or an HSV box (``hsv_range``)."""

    hist: np.ndarray | None = None
    hsv_range: ColorRange | None = None
    s_min: float = 60.0
    v_min: float = 40.0


@dataclasses.dataclass(frozen=True)
class TrackerConfig:
    """Tracker settings: ``min_area_px`` target area in depth pixels below which the track is lost;
    ``bp_thresh`` back-projection level of a target pixel; ``box_margin`` growth of CamShift's
    rectangle for the mask; CamShift's termination (``max_iter``, ``eps`` px)."""

    min_area_px: float = 8.0
    bp_thresh: int = 64
    box_margin: float = 1.3
    max_iter: int = 10
    eps: float = 0.5


@dataclasses.dataclass(frozen=True)
class TrackerState:
    """The track: colour model, config, window (x, y, w, h) in colour pixels or None (lost)."""

    model: ColorModel
    config: TrackerConfig = TrackerConfig()
    window: tuple[int, int, int, int] | None = None


# ----------------------------------------------------------------------------- colour model

def make_color_model(template_bgr: np.ndarray | None = None, *, hsv_range: ColorRange | None = None,
                     h_bins: int = 30, s_bins: int = 32, s_min: float = 60.0,
                     v_min: float = 40.0) -> ColorModel:
    """Colour model from a BGR template (hue-saturation histogram) or from an HSV box."""
    if (template_bgr is None) == (hsv_range is None):
        raise ValueError("make_color_model: give exactly one of template_bgr or hsv_range")
    if hsv_range is not None:
        return ColorModel(hsv_range=hsv_range, s_min=s_min, v_min=v_min)
    t = np.asarray(template_bgr)
    if t.ndim != 3 or t.shape[2] != 3 or t.dtype != np.uint8:
        raise ValueError(f"template_bgr: expected uint8 (h, w, 3), got {t.dtype} {t.shape}")
    hsv = cv2.cvtColor(t, cv2.COLOR_BGR2HSV)
    gate = cv2.inRange(hsv, (0, s_min, v_min), (180, 255, 255))
    if not gate.any():
        raise ValueError(f"template_bgr: no pixel with saturation >= {s_min} and value >= {v_min}")
    hist = cv2.calcHist([hsv], [0, 1], gate, [h_bins, s_bins], [0, 180, 0, 256])
    cv2.normalize(hist, hist, 0, 255, cv2.NORM_MINMAX)
    return ColorModel(hist=hist.astype(np.float32), s_min=s_min, v_min=v_min)


def _in_hsv_range(hsv: np.ndarray, c: ColorRange) -> np.ndarray:
    """uint8 0/255 mask of an HSV box (hue wraps through 0 when h_lo > h_hi)."""
    lo_sv, hi_sv = (float(c.s_lo), float(c.v_lo)), (float(c.s_hi), float(c.v_hi))
    if float(c.h_lo) <= float(c.h_hi):
        return cv2.inRange(hsv, (float(c.h_lo),) + lo_sv, (float(c.h_hi),) + hi_sv)
    return cv2.inRange(hsv, (float(c.h_lo),) + lo_sv, (180.0,) + hi_sv) | \
        cv2.inRange(hsv, (0.0,) + lo_sv, (float(c.h_hi),) + hi_sv)


def back_project(model: ColorModel, bgr: np.ndarray) -> np.ndarray:
    """Colour image (Hc, Wc, 3) uint8 BGR -> back projection (Hc, Wc) uint8 0..255."""
    hsv = cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV)
    if model.hsv_range is not None:
        return _in_hsv_range(hsv, model.hsv_range)
    bp = cv2.calcBackProject([hsv], [0, 1], model.hist, [0, 180, 0, 256], 1)
    gate = cv2.inRange(hsv, (0, model.s_min, model.v_min), (180, 255, 255))
    return bp & gate


# ----------------------------------------------------------------------------- boundary checks

def color_shape(camera: CameraParams) -> tuple[int, int]:
    """Colour image (Hc, Wc) registered to the depth camera: depth size times ``color_scale``."""
    s = float(camera.color_scale)
    return int(round(camera.height * s)), int(round(camera.width * s))


def check_frame(bgr, depth, camera: CameraParams) -> tuple[np.ndarray, np.ndarray]:
    """Validate one frame -> (bgr uint8 (Hc, Wc, 3), depth float32 (H, W)); ``ValueError`` naming the array."""
    if not isinstance(bgr, np.ndarray):
        raise ValueError(f"bgr: expected a numpy array, got {type(bgr).__name__}")
    if not isinstance(depth, np.ndarray):
        raise ValueError(f"depth: expected a numpy array, got {type(depth).__name__}")
    hc, wc = color_shape(camera)
    if bgr.shape != (hc, wc, 3):
        raise ValueError(f"bgr: expected shape {(hc, wc, 3)} (colour registered at scale "
                         f"{float(camera.color_scale)}), got {bgr.shape} dtype {bgr.dtype}")
    if bgr.dtype != np.uint8:
        raise ValueError(f"bgr: expected dtype uint8, got {bgr.dtype} shape {bgr.shape}")
    if depth.shape != (camera.height, camera.width):
        raise ValueError(f"depth: expected shape {(camera.height, camera.width)}, got {depth.shape} "
                         f"dtype {depth.dtype}")
    if not np.issubdtype(depth.dtype, np.floating):
        raise ValueError(f"depth: expected float metres (invalid = 0 or NaN), got dtype {depth.dtype} "
                         f"shape {depth.shape} (raw sensor units? convert to metres)")
    return np.ascontiguousarray(bgr), depth.astype(np.float32, copy=False)


# ----------------------------------------------------------------------------- geometry

def rect_phi(rect) -> float:
    """Angle of a rotated rectangle's longer side, radians in (u right, v down), wrapped to (-pi/2, pi/2]."""
    (_, _), (w, h), angle = rect
    a = math.radians(angle if w >= h else angle + 90.0)
    return math.pi / 2 - math.fmod(math.fmod(math.pi / 2 - a, math.pi) + math.pi, math.pi)


def depth_mask(mask_c: np.ndarray, camera: CameraParams) -> np.ndarray:
    """Colour mask (Hc, Wc) -> depth mask (H, W) bool: nearest registered colour pixel (ties up)."""
    hc, wc = mask_c.shape
    u = np.arange(camera.width, dtype=np.float64) * float(camera.color_scale) + float(camera.color_offset_u)
    v = np.arange(camera.height, dtype=np.float64) * float(camera.color_scale) + float(camera.color_offset_v)
    iu, iv = np.floor(u + 0.5).astype(np.int64), np.floor(v + 0.5).astype(np.int64)
    ok_u, ok_v = (iu >= 0) & (iu < wc), (iv >= 0) & (iv < hc)
    out = mask_c[np.clip(iv, 0, hc - 1)[:, None], np.clip(iu, 0, wc - 1)[None, :]] > 0
    return out & ok_v[:, None] & ok_u[None, :]


def _valid(depth: np.ndarray, camera: CameraParams) -> np.ndarray:
    with np.errstate(invalid="ignore"):
        return np.isfinite(depth) & (depth > 0) & (depth >= float(camera.d_min)) & \
            (depth <= float(camera.d_max))


def median_depth(depth: np.ndarray, mask: np.ndarray, camera: CameraParams) -> tuple[float, int]:
    """(median valid depth over mask, number of valid pixels); (0, 0) when none."""
    vals = depth[mask & _valid(depth, camera)]
    return (float(np.median(vals)), int(vals.size)) if vals.size else (0.0, 0)


def plane_tilt(depth: np.ndarray, mask: np.ndarray, camera: CameraParams) -> float:
    """theta = atan2(-n_x, -n_z) of the LSQ plane z = a x + b y + c over the mask's interior points."""
    inner = cv2.erode(mask.astype(np.uint8), np.ones((3, 3), np.uint8), borderType=cv2.BORDER_CONSTANT,
                      borderValue=0).astype(bool) & _valid(depth, camera)
    v, u = np.nonzero(inner)
    if u.size < PLANE_MIN_PX:
        return 0.0
    z = depth[v, u].astype(np.float64)
    x = (u - float(camera.cx)) * z / float(camera.fx)
    y = (v - float(camera.cy)) * z / float(camera.fy)
    cov = np.cov(np.stack([x, y]), bias=True)
    if np.linalg.det(cov) <= PLANE_COND_EPS * np.trace(cov) ** 2 or np.trace(cov) <= 0:
        return 0.0
    (a, b, c), *_ = np.linalg.lstsq(np.stack([x, y, np.ones_like(x)], axis=1), z, rcond=None)
    return float(math.atan2(-a, 1.0))


def target_in_reach(uv, d: float, camera: CameraParams, check: ReachCheck) -> bool:
    """|p_B0(target) - shoulder| <= reach, target = the depth-space point (uv, d) in the camera frame."""
    p_c = np.array([(uv[0] - float(camera.cx)) * d / float(camera.fx),
                    (uv[1] - float(camera.cy)) * d / float(camera.fy), d])
    p_b = np.asarray(check.p_cam, np.float64) + np.asarray(check.r_cam, np.float64) @ p_c
    return bool(np.linalg.norm(p_b - np.asarray(check.shoulder, np.float64)) <= float(check.reach))


# ----------------------------------------------------------------------------- tracking

def make_tracker(model: ColorModel, config: TrackerConfig = TrackerConfig()) -> TrackerState:
    """A fresh (lost) track."""
    return TrackerState(model=model, config=config, window=None)


def detect_window(bp: np.ndarray, min_mass_px: float, bp_thresh: int):
    """Global search: bounding window (x, y, w, h) of the largest blob of bp >= bp_thresh, or None."""
    binary = (bp >= bp_thresh).astype(np.uint8)
    n, _, stats, _ = cv2.connectedComponentsWithStats(binary, connectivity=8)
    if n <= 1:
        return None
    i = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    if stats[i, cv2.CC_STAT_AREA] < min_mass_px:
        return None
    x, y, w, h = (int(s) for s in stats[i, :4])
    return x, y, max(w, 1), max(h, 1)


def _camshift(bp: np.ndarray, window, cfg: TrackerConfig, min_mass_px: float):
    """CamShift from window -> (rect, new window, colour mask uint8) or None when the mass is too low."""
    crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, cfg.max_iter, cfg.eps)
    try:
        rect, win = cv2.CamShift(bp, tuple(int(x) for x in window), crit)
    except cv2.error:  # degenerate window: treat as a lost track, never raise inside the loop
        return None
    (cx, cy), (w, h), angle = rect
    if w <= 0 or h <= 0 or win[2] <= 0 or win[3] <= 0:
        return None
    grown = ((cx, cy), (w * cfg.box_margin + 2.0, h * cfg.box_margin + 2.0), angle)
    region = np.zeros(bp.shape, np.uint8)
    cv2.fillPoly(region, [np.round(cv2.boxPoints(grown)).astype(np.int32)], 1)
    mask = ((bp >= cfg.bp_thresh) & (region > 0)).astype(np.uint8)
    if mask.sum() < min_mass_px:
        return None
    return rect, win, mask


def _not_found(camera: CameraParams, mask: np.ndarray | None = None) -> TargetObs:
    m = np.zeros((camera.height, camera.width), bool) if mask is None else mask
    return TargetObs(found=np.bool_(False), uv=np.array([camera.cx, camera.cy], np.float32),
                     d=np.float32(0.0), wh=np.zeros(2, np.float32), phi=np.float32(0.0),
                     theta=np.float32(0.0), mask=m)


def track(state: TrackerState, bgr: np.ndarray, depth: np.ndarray, camera: CameraParams,
          reach: ReachCheck | None = None) -> tuple[TrackerState, TargetObs]:
    """One frame: (track, BGR (Hc, Wc, 3) uint8, depth (H, W) float m) -> (new track, TargetObs)."""
    bgr, depth = check_frame(bgr, depth, camera)
    cfg = state.config
    s = float(camera.color_scale)
    min_mass = cfg.min_area_px * s * s
    bp = back_project(state.model, bgr)
    res = _camshift(bp, state.window, cfg, min_mass) if state.window is not None else None
    if res is None:
        window = detect_window(bp, min_mass, cfg.bp_thresh)
        res = _camshift(bp, window, cfg, min_mass) if window is not None else None
    if res is None:
        return dataclasses.replace(state, window=None), _not_found(camera)
    rect, win, mask_c = res
    state = dataclasses.replace(state, window=tuple(int(x) for x in win))
    m = cv2.moments(mask_c, binaryImage=True)
    uc, vc = m["m10"] / m["m00"], m["m01"] / m["m00"]
    a, b, c = m["mu20"] / m["m00"], m["mu11"] / m["m00"], m["mu02"] / m["m00"]
    root = math.sqrt(max((a - c) ** 2 + 4 * b * b, 0.0))
    wh = np.sqrt(12.0 * np.maximum([0.5 * (a + c + root), 0.5 * (a + c - root)], 0.0)) / s
    uv = np.array([(uc - float(camera.color_offset_u)) / s, (vc - float(camera.color_offset_v)) / s])
    mask = depth_mask(mask_c, camera)
    d, n_d = median_depth(depth, mask, camera)
    if n_d == 0 or (reach is not None and not target_in_reach(uv, d, camera, reach)):
        return state, _not_found(camera, mask)
    return state, TargetObs(found=np.bool_(True), uv=uv.astype(np.float32), d=np.float32(d),
                            wh=wh.astype(np.float32), phi=np.float32(rect_phi(rect)),
                            theta=np.float32(plane_tilt(depth, mask, camera)), mask=mask)
