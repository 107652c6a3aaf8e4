"""Host-side checks of scenes before anything is compiled: clear ValueErrors naming the scene field.

``validate_scenes(world, scenes)`` accepts one Scene or a batch (leading axis) and checks, per scene:
1. every number is finite (NaN/inf name the field path, e.g. ``scene[3].obstacles[1].path.p0``);
2. ranges: positive sizes of active objects (per shape), rgba in [0, 1] with a visible alpha,
   path kinds/speeds/waypoint counts/axes/quaternions, every declared scalar (sensor, latency, lift
   height: ``scene.scalar_fields``) and the sensor's d_min < d_max,
   the arm's start joints inside their limits;
3. geometry at t = 0, with MuJoCo C (``mj_geomDistance`` on the scene's sizes): the target must not
   be inside an obstacle (penetration > GEOM_TOL), nor sink into the table; the robot must not start
   in collision with an obstacle or the table.
"""

from __future__ import annotations

import copy

import jax
import mujoco
import numpy as np

from ariojax.sim.paths import PathKind
from ariojax.sim.scene import (Body, Scene, World, park_position, scalar_fields, scene_bodies, scene_geom_rows,
                               scene_mj_model)

GEOM_TOL = 1e-3      # m: allowed penetration (a target resting on the table touches it)
DIST_MAX = 10.0


def _np(tree):
    return jax.tree.map(lambda x: np.asarray(jax.device_get(x)), tree)


def _paths(prefix, obj):
    """(field path, numpy leaf) pairs of a dataclass pytree."""
    out = []
    if hasattr(obj, "__dataclass_fields__"):
        for k in obj.__dataclass_fields__:
            out += _paths(f"{prefix}.{k}", getattr(obj, k))
    else:
        out.append((prefix, np.asarray(obj)))
    return out


def check_finite(scene: Scene, name: str) -> None:
    """ValueError naming the first field with a NaN or inf."""
    n_obs = np.asarray(scene.obstacles.size).shape[0]
    parts = [(f"{name}.base", scene.base), (f"{name}.q_arm", scene.q_arm), (f"{name}.table", scene.table),
             (f"{name}.target", scene.target), (f"{name}.sensor", scene.sensor),
             (f"{name}.cmd_latency", scene.cmd_latency), (f"{name}.lift_height", scene.lift_height),
             (f"{name}.p_ext", scene.p_ext)]
    parts += [(f"{name}.obstacles[{i}]", jax.tree.map(lambda x, i=i: np.asarray(x)[i], scene.obstacles))
              for i in range(n_obs)]
    for prefix, obj in parts:
        for path, x in _paths(prefix, obj):
            if np.issubdtype(x.dtype, np.floating) and not np.all(np.isfinite(x)):
                bad = np.argwhere(~np.isfinite(np.atleast_1d(x)))[0].tolist()
                raise ValueError(f"{path} has a non-finite value {float(np.atleast_1d(x)[tuple(bad)])} at index {bad}"
                                 f" (value {x.tolist()})")


def _check_body(b: Body, shape: str, name: str, n_max_wp: int) -> None:
    size, rgba, active = np.asarray(b.size), np.asarray(b.rgba), bool(b.active)
    if active:
        need = {"box": size, "capsule": size[:1], "sphere": size[:1]}[shape]
        if np.any(need <= 0) or np.any(size < 0):
            raise ValueError(f"{name}.size = {size.tolist()} must be positive for a {shape} "
                             "(box: half extents; capsule: radius, half length; sphere: radius)")
        if rgba[3] <= 0:
            raise ValueError(f"{name}.rgba = {rgba.tolist()}: alpha must be > 0 for an active object "
                             "(the camera's rays skip transparent geoms)")
    if np.any(rgba < 0) or np.any(rgba > 1):
        raise ValueError(f"{name}.rgba = {rgba.tolist()} must lie in [0, 1]")
    p = b.path
    kind = int(p.kind)
    if kind not in [k.value for k in PathKind]:
        raise ValueError(f"{name}.path.kind = {kind} is not a PathKind {[k.name for k in PathKind]}")
    if float(p.speed) < 0:
        raise ValueError(f"{name}.path.speed = {float(p.speed)} must be >= 0")
    nw = int(p.n_waypoints)
    if not 0 <= nw <= n_max_wp:
        raise ValueError(f"{name}.path.n_waypoints = {nw} outside [0, {n_max_wp}]")
    if kind == PathKind.WAYPOINTS and nw < 1:
        raise ValueError(f"{name}.path: a waypoints path needs at least one waypoint")
    if kind == PathKind.ARC and np.linalg.norm(np.asarray(p.axis)) < 1e-9:
        raise ValueError(f"{name}.path.axis = {np.asarray(p.axis).tolist()} must be non-zero for an arc")
    if np.linalg.norm(np.asarray(p.quat0)) < 1e-9:
        raise ValueError(f"{name}.path.quat0 = {np.asarray(p.quat0).tolist()} must be a non-zero quaternion")


def check_scalars(scene: Scene, name: str) -> None:
    """Every declared scalar (``scene.scalar_fields``) inside its range, and the sensor's d_min < d_max."""
    for f in scalar_fields():
        x = np.asarray(f.get(scene))
        lo, hi = (f.lo, f.hi) if f.integer else (np.float32(f.lo), np.float32(f.hi))  # (the leaf's precision)
        v = x.item()
        if not lo <= x <= hi:
            raise ValueError(f"{name}.{'.'.join(f.attrs)} = {v} outside [{f.lo}, {f.hi}] ({f.doc})")
    s = scene.sensor
    if not float(s.d_min) < float(s.d_max):
        raise ValueError(f"{name}.sensor: d_min = {float(s.d_min)} must be below d_max = {float(s.d_max)}")


def check_ranges(world: World, scene: Scene, name: str) -> None:
    """Range checks (module docstring, 2)."""
    k = world.spec.n_waypoints
    for b, shape, part in zip(scene_bodies(scene), world.scene_shapes,
                              ["table", "target"] + [f"obstacles[{i}]" for i in range(world.spec.n_obstacles)]):
        _check_body(b, shape, f"{name}.{part}", k)
    if not bool(scene.target.active):
        raise ValueError(f"{name}.target.active must be True (every scene has a target)")
    check_scalars(scene, name)
    q = np.asarray(scene.q_arm)
    lo, hi = np.asarray(world.robot.q_min)[1:], np.asarray(world.robot.q_max)[1:]
    bad = np.flatnonzero((q < lo - 1e-6) | (q > hi + 1e-6))
    if bad.size:
        i = int(bad[0])
        raise ValueError(f"{name}.q_arm[{i}] = {q[i]} outside the joint range [{lo[i]}, {hi[i]}]")


def start_pose(path) -> tuple[np.ndarray, np.ndarray]:
    """NumPy pose (pos (3,), unit quat (4,)) of a path at t = 0 (tau = 0 for every kind)."""
    p0 = np.asarray(path.p0, float)
    if int(path.kind) == PathKind.SINUSOID:
        p0 = p0 + np.asarray(path.amp, float) * np.sin(float(path.phase))
    q = np.asarray(path.quat0, float)
    return p0, q / max(np.linalg.norm(q), 1e-12)


def host_model(world: World, scene: Scene, rows=None, reuse=None) -> tuple[mujoco.MjModel, mujoco.MjData]:
    """A MuJoCo C model/data of the scene at t = 0 (``scene_mj_model``; joints and mocap set); ``rows``: its
    ``scene_geom_rows``; ``reuse``: a (model, data) pair of the world written over instead of new copies."""
    if reuse is None:
        m = scene_mj_model(world, scene, rows)
        d = mujoco.MjData(m)
    else:
        m, d = reuse
        scene_mj_model(world, scene, rows, into=m)
        mujoco.mj_resetData(m, d)
    idx = world.index
    base, q_arm = np.asarray(scene.base, float), np.asarray(scene.q_arm, float)
    d.qpos[idx.base_xy_qpos] = base[:2]
    d.qpos[idx.chain_qpos[0]] = base[2]
    d.qpos[idx.chain_qpos[1:]] = q_arm
    d.qpos[idx.finger_qpos] = m.jnt_range[[int(np.flatnonzero(m.jnt_qposadr == a)[0]) for a in idx.finger_qpos], 1]
    for i, (b, mid) in enumerate(zip(scene_bodies(scene), [world.table_mocap, world.target_mocap,
                                                           *world.obstacle_mocap])):
        active = bool(b.active)
        pos, quat = start_pose(b.path)
        d.mocap_pos[mid] = pos if active else park_position(40 + i)
        d.mocap_quat[mid] = quat
    mujoco.mj_forward(m, d)
    return m, d


def geom_distance(m, d, g1: int, g2: int) -> float:
    """Signed distance between two geoms (MuJoCo's mj_geomDistance, < 0 = penetration)."""
    return float(mujoco.mj_geomDistance(m, d, int(g1), int(g2), DIST_MAX, None))


def check_geometry(world: World, scene: Scene, name: str, rows=None, reuse=None) -> None:
    """Overlap checks at t = 0 (module docstring, 3); ``rows``, ``reuse`` as ``host_model``'s."""
    m, d = host_model(world, scene, rows, reuse)
    active = [bool(a) for a in np.asarray(scene.obstacles.active)]
    tg = world.target_geom
    for i, g in enumerate(world.obstacle_geoms):
        if active[i]:
            dist = geom_distance(m, d, tg, g)
            if dist < -GEOM_TOL:
                raise ValueError(f"{name}.target is inside {name}.obstacles[{i}] at t = 0 "
                                 f"(penetration {-dist:.4f} m): move {name}.target.path.p0 or the obstacle")
    if bool(scene.table.active):
        dist = geom_distance(m, d, tg, world.table_geom)
        if dist < -GEOM_TOL:
            raise ValueError(f"{name}.target sinks into {name}.table at t = 0 (penetration {-dist:.4f} m): "
                             f"raise {name}.target.path.p0")
    others = [(f"{name}.obstacles[{i}]", g) for i, g in enumerate(world.obstacle_geoms) if active[i]]
    if bool(scene.table.active):
        others.append((f"{name}.table", world.table_geom))
    for rg in world.index.collision_robot_geoms:
        for label, g in others:
            dist = geom_distance(m, d, rg, g)
            if dist < -GEOM_TOL:
                raise ValueError(f"{name}.base / {name}.q_arm: the robot starts in collision: robot geom "
                                 f"{m.geom(int(rg)).name!r} penetrates {label} by {-dist:.4f} m")


def validate_scene(world: World, scene: Scene, name: str = "scene", rows=None, reuse=None) -> None:
    """All checks on one (unbatched) scene; ``rows``, ``reuse`` as ``host_model``'s."""
    scene = _np(scene)
    check_finite(scene, name)
    check_ranges(world, scene, name)
    check_geometry(world, scene, name, rows, reuse)


def validate_scenes(world: World, scenes: Scene, name: str = "scene") -> None:
    """All checks on one scene or a batch (leading axis); messages name ``scene[i]`` for batches. A batch's
    model rows are computed at once and one host model is written over scene by scene."""
    scenes = _np(scenes)
    if np.ndim(scenes.lift_height) == 0:
        return validate_scene(world, scenes, name)
    rows = jax.device_get(jax.jit(jax.vmap(lambda s: scene_geom_rows(world, s)))(scenes))
    m = copy.deepcopy(world.mj_model)
    reuse = (m, mujoco.MjData(m))
    for i in range(np.shape(scenes.lift_height)[0]):
        pick = lambda x, i=i: x[i]  # noqa: E731
        validate_scene(world, jax.tree.map(pick, scenes), f"{name}[{i}]", jax.tree.map(pick, rows), reuse)
