"""The loop's perception stages: host CamShift, simulator ground truth, or the recorded target.

A stage is a :class:`Perception`: ``fn(state, frame, camera) -> (state, TargetObs)`` with its
initial ``state``. TargetObs fields come back as NumPy arrays with the dtypes ``plan_step`` is
compiled for (:func:`as_target`), so the jitted step never recompiles.

- :func:`camshift_perception`: ``ariojax.perception.tracker.track`` on the BGR frame (the paper's
  CamShift). No reach check: a target beyond the arm stays "found", so the base drives to it (Exp. I).
- :func:`ground_truth_perception`: the simulator's target segmentation (``Frame.segmentation``)
  measured by ``ariojax.perception.target.target_from_mask`` (jitted), as the batched simulator's
  detector does.
- :func:`logged_perception`: the target recorded in a session log (``ariojax.hw.replay.ReplayDriver``).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable

import jax
import numpy as np

from ariojax.params import CameraParams
from ariojax.perception import tracker
from ariojax.perception.color import ColorRange
from ariojax.perception.target import target_from_mask
from ariojax.planner.types import TargetObs, empty_target
from ariojax.hw.driver import Frame


@dataclasses.dataclass(frozen=True)
class Perception:
    """A perception stage: name, ``fn(state, frame, camera) -> (state, TargetObs)``, initial state, log info,
    and ``warm_up(camera)`` (compile before the robot moves) or None."""

    name: str
    fn: Callable[[Any, Frame, CameraParams], tuple[Any, TargetObs]]
    state: Any = None
    info: dict = dataclasses.field(default_factory=dict)
    warm_up: Callable[[CameraParams], None] | None = None


def as_target(t: TargetObs, camera: CameraParams) -> TargetObs:
    """TargetObs with the exact NumPy dtypes/shapes of the compiled step (found bool, floats float32, mask bool (H, W))."""
    mask = np.asarray(t.mask, bool)
    if mask.shape != (camera.height, camera.width):
        raise ValueError(f"target.mask: expected shape {(camera.height, camera.width)}, got {mask.shape}")
    return TargetObs(found=np.bool_(bool(np.asarray(t.found))), uv=np.asarray(t.uv, np.float32).reshape(2),
                     d=np.float32(np.asarray(t.d)), wh=np.asarray(t.wh, np.float32).reshape(2),
                     phi=np.float32(np.asarray(t.phi)), theta=np.float32(np.asarray(t.theta)), mask=mask)


def not_found(camera: CameraParams) -> TargetObs:
    """A 'not found' target of the camera's shape (``planner.types.empty_target`` as NumPy)."""
    return as_target(jax.device_get(empty_target(camera)), camera)


# ----------------------------------------------------------------------------- CamShift

def camshift_perception(model: tracker.ColorModel,
                        config: tracker.TrackerConfig = tracker.TrackerConfig()) -> Perception:
    """The host CamShift tracker of ``ariojax.perception.tracker`` on the frame's BGR image."""
    def fn(state, frame: Frame, camera: CameraParams):
        state, target = tracker.track(state, frame.color, frame.depth, camera)
        return state, as_target(target, camera)
    info = {"config": dataclasses.asdict(config), "s_min": model.s_min, "v_min": model.v_min,
            "hist": None if model.hist is None else np.asarray(model.hist, np.float32).tolist(),
            "hsv_range": None if model.hsv_range is None else
            {f.name: float(getattr(model.hsv_range, f.name)) for f in dataclasses.fields(model.hsv_range)}}
    state = tracker.make_tracker(model, config)
    return Perception("camshift", fn, state, info, lambda camera: tracker.warm_up(state, camera))


def color_model_from_info(info: dict) -> tuple[tracker.ColorModel, tracker.TrackerConfig]:
    """Inverse of the ``info`` of :func:`camshift_perception` (a logged session's colour model)."""
    rng = None if info.get("hsv_range") is None else ColorRange(**info["hsv_range"])
    hist = None if info.get("hist") is None else np.asarray(info["hist"], np.float32)
    model = tracker.ColorModel(hist=hist, hsv_range=rng, s_min=info["s_min"], v_min=info["v_min"])
    return model, tracker.TrackerConfig(**info["config"])


# ----------------------------------------------------------------------------- ground truth

def ground_truth_perception(min_px: int = 3, fit_theta: bool = True) -> Perception:
    """The simulator's target segmentation (``Frame.segmentation``) -> TargetObs, measured as the batched
    sim's detector measures it (``ariojax.perception.target.target_from_mask``, jitted), so both simulators
    perceive alike."""
    detect = jax.jit(lambda mask, depth, camera: target_from_mask(mask, depth, camera, int(min_px),
                                                                  fit_theta=bool(fit_theta)))

    def fn(state, frame: Frame, camera: CameraParams):
        if frame.segmentation is None:
            raise ValueError("frame.segmentation: ground-truth perception needs a simulator frame with a target mask")
        return state, as_target(jax.device_get(detect(frame.segmentation, frame.depth, camera)), camera)
    def warm_up(camera: CameraParams) -> None:
        z = np.zeros((camera.height, camera.width))
        jax.block_until_ready(detect(z.astype(bool), z.astype(np.float32), camera))
    return Perception("ground_truth", fn, None, {"min_px": int(min_px), "fit_theta": bool(fit_theta)}, warm_up)


# ----------------------------------------------------------------------------- recorded

def logged_perception(target_of: Callable[[], TargetObs]) -> Perception:
    """The recorded target of the current replayed cycle (``target_of`` is ``ReplayDriver.recorded_target``)."""
    def fn(state, frame: Frame, camera: CameraParams):
        return state, as_target(target_of(), camera)
    return Perception("logged", fn, None, {})
