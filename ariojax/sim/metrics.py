"""Per-episode metrics of a closed-loop rollout, and the per-substep measurements behind them.

Definitions (accumulated over every physics substep unless said otherwise):
- success: the target is attached (``ariojax.sim.grasp``) and lifted >= Scene.lift_height above its
  height at attachment; t_grasp = the first time that holds (s), -1 if never.
- clean_success: success with no contact of the robot (gripper or arm) with an obstacle or the table
  before it, i.e. before the lift was complete. contact_before_grasp / contact_after_grasp: any such
  contact before / after that moment (an episode without success has only "before" contacts).
- gripper_contact: any MJX contact with penetration (dist < 0) between a gripper geom (gripper_* /
  finger_*) and an active obstacle; robot_contact: the same for every other robot geom (reported
  apart); table_contact: any robot geom against the table. t_first_contact: first gripper or robot
  contact with an obstacle (s), -1 if none. These come from MJX's own contact data (the
  robot-vs-world pairs it builds for the physics anyway), so they cost nothing extra.
- min_clearance: the minimum over time of the exact signed distance from the gripper centre E
  (site grip_center) to the nearest active obstacle surface (analytic box/capsule/sphere SDF);
  min_gripper_clearance: the same from the gripper geoms' surfaces, through surface samples
  (``geometry.surface_samples``: exact up to about half the sample spacing, never below the true
  distance). NO_OBSTACLE_DIST when no obstacle is active.
- escapes_triggered: planner ticks entering ESCAPE; escapes_resolved: ticks leaving ESCAPE for
  APPROACH, GRASP_APPROACH or GRASPED (an escape that ends in SEARCH, i.e. with the target lost,
  is not resolved).
- path_length: length of the gripper centre's path in the world (sum of substep displacements), m.
- final_mode: the planner's last mode; frames_found: ticks whose (delayed) observation had the target;
  sanitized: any planner step reported a sanitized input or output.
- contact_cap_substeps: physics substeps where an MJX contact cap (``SceneSpec.max_geom_pairs``,
  ``max_contact_points``) may have dropped an active contact (``ariojax.sim.contact_caps``); 0 means
  the episode is the uncapped model's up to floating-point summation order. Always 0 without caps.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from ariojax.jmath import safe_norm
from ariojax.params import pytree_dataclass, replace
from ariojax.planner.types import NO_OBSTACLE_DIST, Mode
from ariojax.sim.geometry import sdf_world


@pytree_dataclass
class Metrics:
    """One episode's results (module docstring); scalars, bools and int32."""

    success: Any
    clean_success: Any
    t_grasp: Any
    attached: Any
    ever_attached: Any
    gripper_contact: Any
    robot_contact: Any
    table_contact: Any
    t_first_contact: Any
    min_clearance: Any
    min_gripper_clearance: Any
    escapes_triggered: Any
    escapes_resolved: Any
    path_length: Any
    final_mode: Any
    frames_found: Any
    sanitized: Any
    contact_cap_substeps: Any
    contact_before_grasp: Any
    contact_after_grasp: Any


def initial_metrics() -> Metrics:
    """Metrics before the first step."""
    f = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
    no = jnp.asarray(False)
    zero = jnp.asarray(0, jnp.int32)
    return Metrics(success=no, clean_success=no, t_grasp=f(-1.0), attached=no, ever_attached=no, gripper_contact=no,
                   robot_contact=no, table_contact=no, t_first_contact=f(-1.0),
                   min_clearance=f(NO_OBSTACLE_DIST), min_gripper_clearance=f(NO_OBSTACLE_DIST),
                   escapes_triggered=zero, escapes_resolved=zero, path_length=f(0.0),
                   final_mode=jnp.asarray(Mode.SEARCH, jnp.int32), frames_found=zero, sanitized=no,
                   contact_cap_substeps=zero, contact_before_grasp=no, contact_after_grasp=no)


def pair_mask(geom1, geom2, group_a, group_b) -> jnp.ndarray:
    """Contact rows joining a geom of group_a with one of group_b (either order); (ncon,) bool."""
    a, b = jnp.asarray(group_a), jnp.asarray(group_b)
    in_a1, in_a2 = jnp.isin(geom1, a), jnp.isin(geom2, a)
    in_b1, in_b2 = jnp.isin(geom1, b), jnp.isin(geom2, b)
    return (in_a1 & in_b2) | (in_a2 & in_b1)


def contact_flags(contact, gripper_geoms, rest_geoms, robot_geoms, obstacle_geoms, table_geom):
    """(gripper-obstacle, rest-of-robot-obstacle, robot-table) penetrating contacts, each () bool."""
    if contact.dist.shape[0] == 0:
        no = jnp.asarray(False)
        return no, no, no
    pen = contact.dist < 0.0
    g1, g2 = contact.geom1, contact.geom2
    grip = jnp.any(pen & pair_mask(g1, g2, gripper_geoms, obstacle_geoms)) if len(obstacle_geoms) else jnp.asarray(False)
    rest = jnp.any(pen & pair_mask(g1, g2, rest_geoms, obstacle_geoms)) if len(obstacle_geoms) else jnp.asarray(False)
    table = jnp.any(pen & pair_mask(g1, g2, robot_geoms, [table_geom]))
    return grip, rest, table


def obstacle_sdf(shapes, sizes, pos, rot, active, points) -> jnp.ndarray:
    """min over active obstacles of the SDF at points (P, 3) -> (P,) (NO_OBSTACLE_DIST when none)."""
    best = jnp.full(points.shape[:1], NO_OBSTACLE_DIST, jnp.float32)
    for i, shape in enumerate(shapes):
        d = sdf_world(shape, sizes[i], pos[i], rot[i], points)
        best = jnp.minimum(best, jnp.where(active[i], d, NO_OBSTACLE_DIST))
    return best


def clearances(grip_point, sample_points, sample_radii, shapes, sizes, pos, rot, active):
    """(clearance of E (), clearance of the gripper samples ()) to the active obstacles."""
    pts = jnp.concatenate([grip_point[None], sample_points], axis=0)
    d = obstacle_sdf(shapes, sizes, pos, rot, active, pts)
    gripper = jnp.min(jnp.where(d[1:] < NO_OBSTACLE_DIST, d[1:] - sample_radii, NO_OBSTACLE_DIST))
    return d[0], gripper


def update_substep(m: Metrics, t, grip_step, contacts, clear_e, clear_g, attached, success,
                   cap_hit=False) -> Metrics:
    """Fold one physics substep into the metrics (t: time after the step; cap_hit: a contact cap may
    have dropped an active contact in it)."""
    grip, rest, table = contacts
    hit = grip | rest
    first = (m.t_first_contact < 0) & hit
    new_success = ~m.success & success
    touch = hit | table
    before = m.contact_before_grasp | (touch & ~m.success)      # (the step that completes the lift counts as before)
    return replace(
        m, success=m.success | success, t_grasp=jnp.where(new_success, t, m.t_grasp), attached=attached,
        clean_success=m.clean_success | (new_success & ~before),
        contact_before_grasp=before, contact_after_grasp=m.contact_after_grasp | (touch & m.success),
        ever_attached=m.ever_attached | attached, gripper_contact=m.gripper_contact | grip,
        robot_contact=m.robot_contact | rest, table_contact=m.table_contact | table,
        t_first_contact=jnp.where(first, t, m.t_first_contact),
        min_clearance=jnp.minimum(m.min_clearance, clear_e),
        min_gripper_clearance=jnp.minimum(m.min_gripper_clearance, clear_g),
        path_length=m.path_length + safe_norm(grip_step),
        contact_cap_substeps=m.contact_cap_substeps + jnp.asarray(cap_hit, jnp.int32))


def update_tick(m: Metrics, prev_mode, mode, found, sanitized) -> Metrics:
    """Fold one planner tick into the metrics."""
    esc = Mode.ESCAPE
    entered = (mode == esc) & (prev_mode != esc)
    resolved = (prev_mode == esc) & ((mode == Mode.APPROACH) | (mode == Mode.GRASP_APPROACH)
                                     | (mode == Mode.GRASPED))
    return replace(
        m, escapes_triggered=m.escapes_triggered + entered.astype(jnp.int32),
        escapes_resolved=m.escapes_resolved + resolved.astype(jnp.int32),
        final_mode=jnp.asarray(mode, jnp.int32), frames_found=m.frames_found + jnp.asarray(found, jnp.int32),
        sanitized=m.sanitized | jnp.asarray(sanitized, bool))


def metrics_to_dict(m: Metrics) -> dict:
    """Host: a JSON-ready dict (Python scalars; final_mode also by name)."""
    out = {}
    for k, v in vars(m).items():
        x = jax.device_get(v)
        out[k] = bool(x) if getattr(x, "dtype", None) == bool else (int(x) if "int" in str(getattr(x, "dtype", "")) else float(x))
    out["final_mode_name"] = Mode(out["final_mode"]).name
    return out
