"""The robot's target tracker: colour model, back projection, CamShift (OpenCV) -> ``TargetObs``.

The paper finds the target by colour and tracks it with CamShift (Bradski 1998), then projects it
into depth space (Sec. III-A, V). Per frame, :func:`track`:

1. checks the frame at the boundary (:func:`check_frame`: shapes, dtypes, units -> ``ValueError``);
2. back-projects the colour model onto the colour image (:func:`back_project`, uint8 0..255);
3. runs ``cv2.CamShift`` from the previous track window; when there is no window, or the tracked
   mass falls below ``min_area_px``, re-detects by a global search of the back projection (the
   largest connected blob above ``bp_thresh``) and runs CamShift from there;
4. target mask = back projection >= ``bp_thresh`` inside CamShift's rotated rectangle (grown by
   ``box_margin``), measured by ``target.target_from_mask`` (jitted) like every other detector.

The returned ``TargetObs`` holds NumPy arrays (``plan_step`` takes them as they are).
"""

from __future__ import annotations

import dataclasses

import cv2
import jax
import numpy as np

from ariojax.camera import color_shape
from ariojax.kinematics import ReachCheck
from ariojax.params import CameraParams
from ariojax.perception.color import ColorRange, in_color_range
from ariojax.perception.target import target_from_mask
from ariojax.planner.types import TargetObs, empty_target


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


_range_mask = jax.jit(in_color_range)
_measure = jax.jit(target_from_mask, static_argnames=("fit_theta",))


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


def back_project(model: ColorModel, bgr: np.ndarray) -> np.ndarray:
    """Colour image (Hc, Wc, 3) uint8 BGR -> back projection (Hc, Wc) uint8 0..255 (an HSV box: 0 / 255
    by ``color.in_color_range``)."""
    hsv = cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV)
    if model.hsv_range is not None:
        return np.asarray(_range_mask(hsv, model.hsv_range)).astype(np.uint8) * np.uint8(255)
    bp = cv2.calcBackProject([hsv], [0, 1], model.hist, [0, 180, 0, 256], 1)
    gate = cv2.inRange(hsv, (0, model.s_min, model.v_min), (180, 255, 255))
    return bp & gate


# ----------------------------------------------------------------------------- boundary checks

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
    """CamShift from window -> (new window, colour mask bool) or None when the mass is too low."""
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
    mask = (bp >= cfg.bp_thresh) & (region > 0)
    if mask.sum() < min_mass_px:
        return None
    return win, mask


def warm_up(state: TrackerState, camera: CameraParams) -> None:
    """Compile the JAX parts of :func:`track` for the camera's image sizes (before the robot moves)."""
    back_project(state.model, np.zeros(color_shape(camera) + (3,), np.uint8))
    depth = np.zeros((camera.height, camera.width), np.float32)
    jax.block_until_ready(_measure(np.zeros(color_shape(camera), bool), depth, camera, state.config.min_area_px))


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
        return dataclasses.replace(state, window=None), jax.device_get(empty_target(camera))
    win, mask_c = res
    state = dataclasses.replace(state, window=tuple(int(x) for x in win))
    return state, jax.device_get(_measure(mask_c, depth, camera, cfg.min_area_px, reach))
