"""The planner's contract (docs/architecture.md, "The contract"): observation, command, step info and state.

All are frozen dataclass pytrees with fixed shapes, so ``jax.vmap`` and ``lax.scan`` work over any
leading batch axis. Shapes below are for one robot; H, W are the depth image size.
"""

from __future__ import annotations

import dataclasses
import enum
from typing import Any

import jax.numpy as jnp

from ariojax.params import CameraParams, RobotParams, pytree_dataclass


class Mode(enum.IntEnum):
    """Motion phases (Sec. III-C)."""

    SEARCH = 0          # target not found: follow P_ext (eq 9)
    APPROACH = 1        # attraction + repulsion (eq 10)
    ESCAPE = 2          # local-minimum escape (eqs 7, 8; Table I)
    GRASP_APPROACH = 3  # |D(T, E)| < d_g: blind approach to the fixed grasp point
    GRASPED = 4         # gripper closed: execute P_ext (lift and retreat)


class EscapeAction(enum.IntEnum):
    """Table I actions (never down)."""

    NONE = 0
    ROTATE = 1
    UP = 2
    LEFT = 3
    RIGHT = 4


@pytree_dataclass
class TargetObs:
    """The perceived target.

    found () bool; uv (2,) pixel centre in the depth image; d () depth in m; wh (2,) size in px;
    phi () in-plane angle about the camera z axis, rad; theta () tilt of the target's surface about
    the camera y axis, rad (from a plane fit); mask (H, W) bool target pixels.
    """

    found: Any
    uv: Any
    d: Any
    wh: Any
    phi: Any
    theta: Any
    mask: Any


@pytree_dataclass
class Observation:
    """One frame's input to ``plan_step``.

    depth (H, W) float32 m (invalid = 0 or non-finite); target a TargetObs; q (6,) joint positions
    [base yaw, 5 arm joints]; t () seconds; p_ext (6,) external gripper pose command in B0
    [x, y, z, rx, ry, rz] (position and rotation vector); has_p_ext () bool (False: use home pose).
    """

    depth: Any
    target: TargetObs
    q: Any
    t: Any
    p_ext: Any
    has_p_ext: Any


@pytree_dataclass
class Command:
    """``plan_step`` output.

    qdot (6,) [base yaw rate, 5 arm joint rates] rad/s; wheels (2,) (left, right) rad/s;
    v_base (2,) base velocity in B0 xy, m/s; gripper () bool (True = close); mode () int32 (Mode).
    """

    qdot: Any
    wheels: Any
    v_base: Any
    gripper: Any
    mode: Any


@pytree_dataclass
class StepInfo:
    """Everything a sweep logs per planner step.

    v_att (6,) attractive velocity in B0; v_rep (3,) V_repf in B0; v_p (6,) potential vector;
    d_min () |o - e| of eq (6)'s closest obstacle point of C (closest by ``rep_closest_q``'s metric; the
    remembered points included), m (NO_OBSTACLE_DIST when none); n_obstacle_px () int32 the obstacle points
    of C (pixels and remembered points); escape_action () int32 (EscapeAction); local_minimum () bool;
    phi_gap () rad; w_gap () m; manipulability (); sanitized () bool (a non-finite value was
    replaced on the way in or out).
    """

    v_att: Any
    v_rep: Any
    v_p: Any
    d_min: Any
    n_obstacle_px: Any
    escape_action: Any
    local_minimum: Any
    phi_gap: Any
    w_gap: Any
    manipulability: Any
    sanitized: Any


@pytree_dataclass
class AttractiveState:
    """Memory of eq (2)'s finite differences.

    s_att (6,) previous S_att in B0; e_r (6,) previous gripper pose [p (3,), rotation vector (3,)]
    in B0; t () time of that step; valid () bool (a previous found-target step exists); t_v (6,) the
    kept target velocity (``attractive.kept_velocity``) and t_v_t () the time of its last measurement;
    x_f (3,) the kept target position in B0; f_on () bool the kept estimate is running; seen () bool the
    target has been measured at least once (x_f holds its last estimate since).
    """

    s_att: Any
    e_r: Any
    t: Any
    valid: Any
    t_v: Any = dataclasses.field(default_factory=lambda: jnp.zeros(6, jnp.float32))
    t_v_t: Any = dataclasses.field(default_factory=lambda: jnp.zeros((), jnp.float32))
    x_f: Any = dataclasses.field(default_factory=lambda: jnp.zeros(3, jnp.float32))
    f_on: Any = dataclasses.field(default_factory=lambda: jnp.asarray(False))
    seen: Any = dataclasses.field(default_factory=lambda: jnp.asarray(False))


@pytree_dataclass
class PivotState:
    """Memory of the pivot step: v_rep_r (3,) previous V_rep_r in B0; t (); valid () bool."""

    v_rep_r: Any
    t: Any
    valid: Any


@pytree_dataclass
class PlannerState:
    """Everything ``plan_step`` carries between frames.

    att AttractiveState; pivot PivotState; mode () int32; escape_action () int32;
    escape_until () s; grasp_point (3,) fixed grasp point in B0; step () int32;
    escape_v_p (6,) the held escape action's potential vector in B0 (eqs 7, 8), replayed until
    escape_until; lifted () bool (GRASPED: the default lift point was reached, now going home);
    v_prev (6,) the previous step's V_p in B0 (the command still in flight, for the latency predictor);
    mode_t () the time the current mode was entered, s; v_base_prev (2,) the previous step's base velocity
    command in B0 xy; path_p (P, 3) E's recorded approach path in B0 (path_n () int32 waypoints; shifted by
    the base's commanded motion; path_r (P, 3) E's orientation there, rotation vectors), path_i () int32 the
    retreat's current waypoint (-1: none); hold_r (3,)
    the gripper orientation (rotation vector, B0) a ROTATE escape turns to and holds while hold_on () bool,
    until E passes the plane through pass_p (3,) normal to pass_u (3,); grasp_r (3,) the orientation the
    grasp approach turns to (rotation vector, B0); mem the obstacle memory (``memory.ObstacleMemory``);
    gap_n (3,) the normal (B0) of the last gap a ROTATE escape turned onto (zeros: none); blocked_t () the
    last time the corridor to the target was blocked, s; esc_goal (3,) the point (B0) an UP / LEFT / RIGHT
    escape moves E to.
    Build it with ``ariojax.planner.step.init_state``.
    """

    att: AttractiveState
    pivot: PivotState
    mode: Any
    escape_action: Any
    escape_until: Any
    grasp_point: Any
    step: Any
    escape_v_p: Any = dataclasses.field(default_factory=lambda: jnp.zeros(6, jnp.float32))
    lifted: Any = dataclasses.field(default_factory=lambda: jnp.asarray(False))
    v_prev: Any = dataclasses.field(default_factory=lambda: jnp.zeros(6, jnp.float32))
    mode_t: Any = dataclasses.field(default_factory=lambda: jnp.zeros((), jnp.float32))
    v_base_prev: Any = dataclasses.field(default_factory=lambda: jnp.zeros(2, jnp.float32))
    path_p: Any = dataclasses.field(default_factory=lambda: jnp.zeros((PATH_SLOTS, 3), jnp.float32))
    path_r: Any = dataclasses.field(default_factory=lambda: jnp.zeros((PATH_SLOTS, 3), jnp.float32))
    path_n: Any = dataclasses.field(default_factory=lambda: jnp.zeros((), jnp.int32))
    path_i: Any = dataclasses.field(default_factory=lambda: jnp.asarray(-1, jnp.int32))
    hold_r: Any = dataclasses.field(default_factory=lambda: jnp.zeros(3, jnp.float32))
    hold_on: Any = dataclasses.field(default_factory=lambda: jnp.asarray(False))
    pass_p: Any = dataclasses.field(default_factory=lambda: jnp.zeros(3, jnp.float32))
    pass_u: Any = dataclasses.field(default_factory=lambda: jnp.zeros(3, jnp.float32))
    grasp_r: Any = dataclasses.field(default_factory=lambda: jnp.zeros(3, jnp.float32))
    mem: Any = dataclasses.field(default_factory=lambda: _empty_memory())
    gap_n: Any = dataclasses.field(default_factory=lambda: jnp.zeros(3, jnp.float32))
    blocked_t: Any = dataclasses.field(default_factory=lambda: jnp.asarray(-1e3, jnp.float32))
    esc_goal: Any = dataclasses.field(default_factory=lambda: jnp.zeros(3, jnp.float32))


PATH_SLOTS = 24           # waypoints of the recorded approach path (PlannerState.path_p)
NO_OBSTACLE_DIST = 100.0  # d_min reported when C \ T holds no obstacle point, m


def empty_target(camera: CameraParams) -> TargetObs:
    """A 'not found' TargetObs of the camera's shape."""
    return TargetObs(found=jnp.asarray(False), uv=jnp.array([camera.cx, camera.cy], jnp.float32),
                     d=jnp.asarray(0.0, jnp.float32), wh=jnp.zeros(2, jnp.float32),
                     phi=jnp.asarray(0.0, jnp.float32), theta=jnp.asarray(0.0, jnp.float32),
                     mask=jnp.zeros((camera.height, camera.width), bool))


def make_observation(depth, target: TargetObs, q, t, p_ext=None) -> Observation:
    """Observation with ``has_p_ext`` set from whether ``p_ext`` is given."""
    has = p_ext is not None
    p = jnp.zeros(6, jnp.float32) if p_ext is None else jnp.asarray(p_ext, jnp.float32)
    return Observation(depth=jnp.asarray(depth, jnp.float32), target=target,
                       q=jnp.asarray(q, jnp.float32), t=jnp.asarray(t, jnp.float32), p_ext=p,
                       has_p_ext=jnp.asarray(has))


def _empty_memory():
    from ariojax.planner.memory import empty_memory   # (memory imports this module's neighbours)
    return empty_memory()
