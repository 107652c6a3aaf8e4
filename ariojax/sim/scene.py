"""The simulated world: ARIO plus a table, a target and obstacle slots in one MuJoCo/MJX model.

Structure vs data. A ``SceneSpec`` (static, hashable) fixes the model's structure: the target's shape
and one shape per obstacle slot (box, capsule or sphere; MJX has no cylinder-box collision and
``mjx.ray`` skips cylinders). ``build_world(spec)`` composes ``scenarios/ario.xml`` with those bodies
through ``mujoco.MjSpec`` and calls ``mjx.put_model`` once. Everything else is a ``Scene`` pytree of
per-scene numbers (start pose, object sizes, colours, scripted paths, sensor model, latency) that
batches along a leading axis. One writer, ``scene_geom_rows(world, scene)``, turns the scene into
rows of the model's ``geom_size``/``geom_rbound``/``geom_aabb``/``geom_rgba``, and two thin callers
put them in: ``scene_model`` into the MJX model (``tree_replace``, so under ``jax.vmap`` those fields
become batched and one compiled model serves a whole batch, as MuJoCo Playground's randomize.py does;
``batched_model`` gives the (model, in_axes) pair explicitly), ``scene_mj_model`` into a copy of the
MuJoCo C model (its bounding volumes refitted, for ``mj_multiRay`` and C collision).

Contacts and solver (speed: every contact pair costs, docs/architecture.md "The simulated world"):
robot-vs-world contacts are frictionless (SCENE_CONDIM 1, the scene geoms have priority 1 so their condim wins) and the scene
model's constraint solver runs at most SOLVER_ITERATIONS iterations: the contacts are there to be
detected (metrics) and to keep the robot out of obstacles, not for manipulation (grasping is
geometric). With implicitfast the velocity servos are integrated implicitly, outside the solver.

Contact caps (speed, off by default): ``SceneSpec.max_geom_pairs`` k > 0 adds MJX's ``max_geom_pairs``
numeric (the broad phase keeps the k nearest candidate pairs, by bounding sphere, of each geom-type
pair) and ``SceneSpec.max_contact_points`` K > 0 its ``max_contact_points`` numeric (the K contacts of
least distance go to the solver, instead of one row per candidate contact: 232 in the merged model).
Both are exact while they drop only inactive contacts, and ``ariojax.sim.contact_caps`` checks that
after every step (``Metrics.contact_cap_substeps`` counts the steps where a cap may have dropped an
active one). Measured in docs/benchmarks.md.

The scene bodies are mocap bodies in geom group 0 without material (colour = geom_rgba):
- ``table``: a box, contype 0 / conaffinity 1 (the robot touches it; reported as table contact);
- ``target``: contype 0 / conaffinity 0: no contact at all (grasping is geometric, see
  ``ariojax.sim.grasp``); rays see it;
- ``obstacle_<i>``: contype 0 / conaffinity 1 (robot geoms are contype 1 / conaffinity 0, so only
  robot-vs-world contacts exist). An inactive slot (``Body.active`` False) is parked at
  ``PARK_Z`` below the floor, far from each other slot, and its alpha is 0 so rays skip it.

Sizes use MuJoCo's geom convention: box (hx, hy, hz) half extents, capsule (radius, half length, 0)
along the body's z, sphere (radius, 0, 0). Positions in the world frame (z up), m.
"""

from __future__ import annotations

import copy
import dataclasses
from pathlib import Path as FsPath
from typing import Any, Mapping

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from ariojax import robot as robot_io
from ariojax.params import RobotParams, pytree_dataclass
from ariojax.sim.paths import Path, PathKind, make_path

SHAPES = {"box": mujoco.mjtGeom.mjGEOM_BOX, "capsule": mujoco.mjtGeom.mjGEOM_CAPSULE,
          "sphere": mujoco.mjtGeom.mjGEOM_SPHERE}
PARK_Z = -50.0          # z of a parked (inactive) slot, m
PARK_SPACING = 5.0      # x spacing of parked slots, m
TABLE_PARK = (PARK_SPACING * 20, 0.0, PARK_Z)   # where an inactive table waits, m
SCENE_GROUP = 0         # geom group of the scene bodies (the wrist camera sees groups != 2)
CAMERA_GEOMGROUP = (1, 1, 0, 1, 1, 1)  # mjx.ray group filter: skip the robot's group 2
SCENE_CONDIM = 1        # frictionless robot-vs-world contacts (priority 1: the scene geom's condim wins)
SOLVER_ITERATIONS = 10  # constraint solver iterations of the scene model (MuJoCo's default: 100)
SOLVER_LS_ITERATIONS = 10


@dataclasses.dataclass(frozen=True)
class SceneSpec:
    """Static structure of a scene model: target shape, obstacle slot shapes, waypoint capacity."""

    target_shape: str = "capsule"
    obstacle_shapes: tuple[str, ...] = ("box", "capsule", "sphere", "box")
    n_waypoints: int = 4
    max_geom_pairs: int = 0   # > 0: MJX keeps only the k nearest candidate pairs of each geom-type pair
    max_contact_points: int = 0   # > 0: MJX keeps only the K least-distance contacts (solver rows)

    def __post_init__(self):
        for name, s in [("target_shape", self.target_shape)] + [
                (f"obstacle_shapes[{i}]", s) for i, s in enumerate(self.obstacle_shapes)]:
            if s not in SHAPES:
                raise ValueError(f"SceneSpec.{name}: unknown shape {s!r} (known: {sorted(SHAPES)})")
        if not isinstance(self.n_waypoints, int) or self.n_waypoints < 0:
            raise ValueError(f"SceneSpec.n_waypoints must be a non-negative integer, got {self.n_waypoints!r}")
        for name in ("max_geom_pairs", "max_contact_points"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 0:
                raise ValueError(f"SceneSpec.{name} must be a non-negative integer (0 = no cap), got {v!r}")

    @property
    def n_obstacles(self) -> int:
        return len(self.obstacle_shapes)


@pytree_dataclass
class Body:
    """One scene object: path (Path), size (3,) MuJoCo geom size, rgba (4,), active () bool."""

    path: Path
    size: Any
    rgba: Any
    active: Any


def scene_leaf(default, lo: float, hi: float, doc: str, *, integer: bool = False, column: bool = True,
               table: str | None = None):
    """A per-scene scalar leaf declared once: its family-file default, range [lo, hi] and doc; ``integer``: an
    int32 count; ``column``: an ``s_<name>`` column of the sweep's table; ``table``: its family-file table."""
    return dataclasses.field(metadata=dict(default=default, lo=lo, hi=hi, doc=doc, integer=integer, column=column,
                                           table=table))


@pytree_dataclass
class Sensor:
    """The simulated depth camera and detector (a family file's ``[sensor]`` table)."""

    noise_k: Any = scene_leaf(0.0, 0.0, 1.0, "depth noise sigma = noise_k d^2, 1/m")
    drop_p: Any = scene_leaf(0.0, 0.0, 1.0, "probability a depth pixel reads 0")
    uv_noise_px: Any = scene_leaf(0.0, 0.0, 50.0, "std of the detected target centre, px")
    miss_p: Any = scene_leaf(0.0, 0.0, 1.0, "probability the detector misses a visible target in a frame")
    delay_ticks: Any = scene_leaf(0, 0, 8, "observation latency, planner ticks", integer=True)
    d_min: Any = scene_leaf(0.15, 0.0, 10.0, "nearest valid depth, m (nearer reads 0)", column=False)
    d_max: Any = scene_leaf(1.0, 0.01, 20.0, "farthest valid depth, m (farther reads 0)", column=False)


@pytree_dataclass
class Scene:
    """Per-scene data (batch it along a leading axis).

    base (3,) robot start [x, y, yaw]; q_arm (5,) start arm joints; table, target: Body;
    obstacles: Body with a leading (N,) axis on every leaf (N = SceneSpec.n_obstacles);
    sensor: Sensor; p_ext (6,) external gripper pose for the planner, has_p_ext () bool.
    """

    base: Any
    q_arm: Any
    table: Body
    target: Body
    obstacles: Body
    sensor: Sensor
    cmd_latency: Any = scene_leaf(-1.0, -1.0, 2.0, "s from planning to execution (< 0: PlannerParams.alpha)",
                                  column=False, table="timing")
    lift_height: Any = scene_leaf(0.05, 0.001, 1.0, "lift above the attach height that counts as success, m",
                                  column=False, table="success")
    p_ext: Any
    has_p_ext: Any


@dataclasses.dataclass(frozen=True)
class Scalar:
    """One declared per-scene scalar: family-file key (``sensor.noise_k``), attribute path in a Scene, declaration."""

    key: str
    attrs: tuple[str, ...]
    default: float
    lo: float
    hi: float
    doc: str
    integer: bool
    column: bool

    @property
    def name(self) -> str:
        return self.attrs[-1]

    @property
    def table(self) -> str:
        """Its family-file table."""
        return self.key.split(".")[0]

    def get(self, scene: Scene):
        """The field's value (leaf) in ``scene``."""
        for a in self.attrs:
            scene = getattr(scene, a)
        return scene

    def cast(self, x):
        """``x`` as the field's leaf type (int32 or float32)."""
        return jnp.asarray(x, jnp.int32 if self.integer else jnp.float32)


def _scalar(f: dataclasses.Field, key: str, attrs: tuple[str, ...]) -> Scalar:
    m = f.metadata
    return Scalar(key, attrs, m["default"], m["lo"], m["hi"], m["doc"], m["integer"], m["column"])


def scalar_fields() -> tuple[Scalar, ...]:
    """Every declared per-scene scalar (``scene_leaf``): the Sensor's fields, then the Scene's own."""
    sensor = tuple(_scalar(f, f"sensor.{f.name}", ("sensor", f.name)) for f in dataclasses.fields(Sensor))
    top = tuple(_scalar(f, f"{f.metadata['table']}.{f.name}", (f.name,)) for f in dataclasses.fields(Scene)
                if "lo" in f.metadata)
    return sensor + top


def scene_scalars(values: Mapping[str, Any]) -> dict[str, Any]:
    """Scene keyword arguments (``sensor`` and the Scene's own scalars) from ``values`` by family-file key;
    absent keys take their declared defaults, unknown ones are a ValueError."""
    decls = scalar_fields()
    unknown = sorted(set(values) - {s.key for s in decls})
    if unknown:
        raise ValueError(f"unknown scene scalar(s) {unknown} (known: {', '.join(s.key for s in decls)})")
    leaf = {s.key: s.cast(values.get(s.key, s.default)) for s in decls}
    out = {s.name: leaf[s.key] for s in decls if len(s.attrs) == 1}
    out["sensor"] = Sensor(**{s.name: leaf[s.key] for s in decls if s.attrs[0] == "sensor"})
    return out


@dataclasses.dataclass(frozen=True, eq=False)
class World:
    """A compiled scene model and where everything lives in it (host object, closed over by rollouts).

    mj_model / model (mjx) / data0 (mjx.make_data); robot RobotParams; index (robot.RobotIndex);
    geom ids: table_geom, target_geom, obstacle_geoms (N,); mocap ids: table_mocap, target_mocap,
    obstacle_mocap (N,); grip_body (the wrist-roll link carrying the gripper); shape codes.
    """

    spec: SceneSpec
    mj_model: mujoco.MjModel
    model: Any
    data0: Any
    robot: RobotParams
    index: robot_io.RobotIndex
    table_geom: int
    target_geom: int
    obstacle_geoms: np.ndarray
    table_mocap: int
    target_mocap: int
    obstacle_mocap: np.ndarray
    grip_body: int
    source: str

    @property
    def scene_geoms(self) -> np.ndarray:
        """Geom ids [table, target, obstacles...] (the order of ``scene_geom_rows``)."""
        return np.concatenate([[self.table_geom, self.target_geom], self.obstacle_geoms]).astype(np.int32)

    @property
    def scene_shapes(self) -> tuple[str, ...]:
        return ("box", self.spec.target_shape) + tuple(self.spec.obstacle_shapes)


def _add_body(world_body, name: str, shape: str, contype: int, conaffinity: int, pos) -> None:
    """A mocap body with one geom of the given shape (group 0, no material, explicit contact bits)."""
    b = world_body.add_body(name=name, mocap=True, pos=list(pos))
    b.add_geom(name=f"{name}_geom", type=SHAPES[shape], size=[0.05, 0.05, 0.05], rgba=[0.5, 0.5, 0.5, 1.0],
               contype=contype, conaffinity=conaffinity, group=SCENE_GROUP, material="", condim=SCENE_CONDIM,
               priority=1)


def park_position(slot: int) -> np.ndarray:
    """Where inactive obstacle slot ``slot`` waits (far below the floor, apart from the others)."""
    return np.array([PARK_SPACING * (slot + 1), 0.0, PARK_Z])


def compose_spec(spec: SceneSpec, robot_xml: str | FsPath | None = None) -> mujoco.MjSpec:
    """The ARIO MJCF plus the scene bodies (table, target, obstacle slots), as an MjSpec (host)."""
    path = robot_io.model_path() if robot_xml is None else FsPath(robot_xml)
    if not path.is_file():
        raise ValueError(f"{path}: ARIO model file not found")
    mspec = mujoco.MjSpec.from_file(str(path))
    mspec.option.iterations = SOLVER_ITERATIONS
    mspec.option.ls_iterations = SOLVER_LS_ITERATIONS
    if spec.max_geom_pairs > 0:   # MJX's broad phase reads this custom numeric (mjx.put_model)
        mspec.add_numeric(name="max_geom_pairs", data=[float(spec.max_geom_pairs)])
    if spec.max_contact_points > 0:   # and this one after the narrow phase
        mspec.add_numeric(name="max_contact_points", data=[float(spec.max_contact_points)])
    wb = mspec.worldbody
    _add_body(wb, "table", "box", 0, 1, (0.0, 0.0, PARK_Z))
    _add_body(wb, "target", spec.target_shape, 0, 0, (0.0, 0.0, PARK_Z))
    for i, shape in enumerate(spec.obstacle_shapes):
        _add_body(wb, f"obstacle_{i}", shape, 0, 1, park_position(i))
    return mspec


def build_world(spec: SceneSpec = SceneSpec(), robot_xml: str | FsPath | None = None) -> World:
    """Compose the ARIO MJCF with the scene bodies, compile, ``mjx.put_model`` once (host)."""
    path = robot_io.model_path() if robot_xml is None else FsPath(robot_xml)
    m = compose_spec(spec, path).compile()
    if m.nmat == 0:
        raise ValueError(f"{path}: the model needs at least one material (mjx.ray indexes mat_rgba)")
    gid = lambda n: int(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, n))  # noqa: E731
    bid = lambda n: int(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, n))  # noqa: E731
    mocap = lambda n: int(m.body_mocapid[bid(n)])  # noqa: E731
    n_obs = spec.n_obstacles
    index = robot_io.robot_index(m)
    grip_body = int(m.site_bodyid[index.grip_site])
    model = mjx.put_model(m)
    return World(spec=spec, mj_model=m, model=model, data0=mjx.make_data(model),
                 robot=robot_io.robot_params_from_model(m, str(path)), index=index,
                 table_geom=gid("table_geom"), target_geom=gid("target_geom"),
                 obstacle_geoms=np.array([gid(f"obstacle_{i}_geom") for i in range(n_obs)], np.int32),
                 table_mocap=mocap("table"), target_mocap=mocap("target"),
                 obstacle_mocap=np.array([mocap(f"obstacle_{i}") for i in range(n_obs)], np.int32),
                 grip_body=grip_body, source=str(path))


# ----------------------------------------------------------------------------- geometry helpers

def rbound(shape: str, size) -> jnp.ndarray:
    """Bounding-sphere radius of a geom about its centre (MuJoCo's geom_rbound); size (..., 3) -> (...)."""
    size = jnp.asarray(size)
    if shape == "box":
        return jnp.sqrt(jnp.sum(size * size, axis=-1))
    if shape == "capsule":
        return size[..., 0] + size[..., 1]
    return size[..., 0]


def aabb_half(shape: str, size) -> jnp.ndarray:
    """Local axis-aligned half extents of a geom (MuJoCo's geom_aabb[3:]); size (..., 3) -> (..., 3)."""
    size = jnp.asarray(size)
    if shape == "box":
        return size
    r = size[..., 0]
    if shape == "capsule":
        return jnp.stack([r, r, r + size[..., 1]], axis=-1)
    return jnp.stack([r, r, r], axis=-1)


def scene_bodies(scene: Scene) -> tuple[Body, ...]:
    """(table, target, obstacle_0, ...) as single Bodies, the order of ``World.scene_geoms``."""
    n = scene.obstacles.size.shape[0]
    obs = [jax.tree.map(lambda x, i=i: x[i], scene.obstacles) for i in range(n)]
    return (scene.table, scene.target, *obs)


BATCHED_MODEL_FIELDS = ("geom_size", "geom_rbound", "geom_aabb", "geom_rgba")


def scene_geom_rows(world: World, scene: Scene) -> dict[str, jnp.ndarray]:
    """The scene as model arrays: {field: rows (len(world.scene_geoms), ...)} of BATCHED_MODEL_FIELDS.

    Rows in ``world.scene_geoms`` order: sizes, bounding radii, boxes and colours (inactive objects get
    alpha 0, so rays skip them). ``scene_model`` (MJX) and ``scene_mj_model`` (MuJoCo C) put them in.
    """
    bodies = scene_bodies(scene)
    sizes = jnp.stack([jnp.asarray(b.size, jnp.float32) for b in bodies])
    rb = jnp.stack([rbound(s, b.size) for s, b in zip(world.scene_shapes, bodies)]).astype(jnp.float32)
    half = jnp.stack([aabb_half(s, b.size) for s, b in zip(world.scene_shapes, bodies)]).astype(jnp.float32)
    rgba = jnp.stack([jnp.asarray(b.rgba, jnp.float32).at[3].multiply(jnp.asarray(b.active, jnp.float32))
                      for b in bodies])
    aabb = jnp.concatenate([jnp.zeros((len(bodies), 3), jnp.float32), half], axis=-1)
    return {"geom_size": sizes, "geom_rbound": rb, "geom_aabb": aabb, "geom_rgba": rgba}


def scene_model(world: World, scene: Scene, model=None):
    """The MJX model of one scene: ``scene_geom_rows`` written by ``tree_replace``; ``model`` defaults to
    ``world.model``. Under ``jax.vmap`` over ``scene`` the four written fields come out batched."""
    model = world.model if model is None else model
    ids = world.scene_geoms
    return model.tree_replace({f: jnp.asarray(getattr(model, f)).at[ids].set(v)
                               for f, v in scene_geom_rows(world, scene).items()})


def scene_mj_model(world: World, scene: Scene, rows=None, into: mujoco.MjModel | None = None) -> mujoco.MjModel:
    """Host: the MuJoCo C model of one (unbatched) scene: a copy of ``world.mj_model`` (or ``into``, written
    in place) with ``scene_geom_rows`` (or the given ``rows``) written and the scene bodies' bounding
    volumes refitted (same ids)."""
    m = copy.deepcopy(world.mj_model) if into is None else into
    ids = world.scene_geoms
    for f, v in (scene_geom_rows(world, scene) if rows is None else rows).items():
        getattr(m, f)[ids] = np.asarray(v)
    for g in ids:
        refit_body_bvh(m, int(m.geom_bodyid[g]), int(g))
    return m


def refit_body_bvh(m: mujoco.MjModel, body: int, g: int) -> None:
    """Refit a one-geom body's bounding-volume node to its geom's current size (in place).

    ``mj_multiRay`` (and MuJoCo C's collision midphase) cull with ``bvh_aabb``, fixed at compile time:
    a geom enlarged after compiling would be missed by rays outside its old box.
    """
    if m.body_bvhnum[body] == 0:  # no BVH (a contact-free body such as the target): nothing culls it
        return
    if m.body_bvhnum[body] != 1 or m.body_geomnum[body] != 1:
        raise ValueError(f"body {m.body(body).name!r}: expected one geom and one BVH node to refit")
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, m.geom_quat[g])
    rot = rot.reshape(3, 3)
    centre = m.geom_pos[g] + rot @ m.geom_aabb[g, :3]
    half = np.abs(rot) @ m.geom_aabb[g, 3:]
    m.bvh_aabb[m.body_bvhadr[body]] = np.concatenate([centre, half])


def batched_model(world: World, scenes: Scene):
    """(model with the per-scene fields batched on axis 0, matching in_axes tree) for ``jax.vmap``."""
    model = jax.vmap(lambda s: scene_model(world, s))(scenes)
    in_axes = jax.tree.map(lambda _: None, world.model)
    in_axes = in_axes.tree_replace({f: 0 for f in BATCHED_MODEL_FIELDS})
    return model, in_axes


# ----------------------------------------------------------------------------- constructors

def make_body(shape: str, size, rgba=(0.5, 0.5, 0.5, 1.0), path: Path | None = None, pos=None,
              active: bool = True, n_waypoints: int = 4) -> Body:
    """A Body (host constructor): a static path at ``pos`` unless ``path`` is given."""
    if shape not in SHAPES:
        raise ValueError(f"unknown shape {shape!r} (known: {sorted(SHAPES)})")
    size = np.asarray(size, float).reshape(-1)
    if size.size > 3:
        raise ValueError(f"{shape} size {size.tolist()} has more than 3 numbers")
    size = np.concatenate([size, np.zeros(3 - size.size)])
    if path is None:
        path = make_path(PathKind.STATIC, (0.0, 0.0, 0.0) if pos is None else pos, n_max_waypoints=n_waypoints)
    return Body(path=path, size=jnp.asarray(size, jnp.float32), rgba=jnp.asarray(rgba, jnp.float32),
                active=jnp.asarray(bool(active)))


def make_sensor(**values) -> Sensor:
    """A Sensor with float32/int32 leaves; fields not named take their declared defaults (noise-free DS325
    range, no latency)."""
    return scene_scalars({f"sensor.{k}": v for k, v in values.items()})["sensor"]


def inactive_obstacles(spec: SceneSpec) -> list[Body]:
    """One parked, inactive Body per obstacle slot of ``spec``."""
    return [make_body(s, [0.05, 0.05, 0.05], pos=park_position(i), active=False,
                      n_waypoints=spec.n_waypoints) for i, s in enumerate(spec.obstacle_shapes)]


def make_scene(spec: SceneSpec, robot: RobotParams, *, target: Body, table: Body | None = None,
               obstacles: list[Body | None] | None = None, base=(0.0, 0.0, 0.0), q_arm=None,
               sensor: Sensor | None = None, p_ext=None, **scalars) -> Scene:
    """One Scene (host constructor). ``obstacles``: a Body or None per slot (None = inactive); ``scalars``: the
    Scene's own declared scalars by name (cmd_latency, lift_height; absent: their defaults)."""
    slots = inactive_obstacles(spec)
    for i, b in enumerate(obstacles or []):
        if i >= spec.n_obstacles:
            raise ValueError(f"scene: {len(obstacles)} obstacles but the SceneSpec has {spec.n_obstacles} slots")
        if b is not None:
            slots[i] = b
    if table is None:
        table = make_body("box", [0.3, 0.4, 0.35], pos=TABLE_PARK, active=False,
                          n_waypoints=spec.n_waypoints)
    q_arm = np.asarray(robot.q_home)[1:] if q_arm is None else np.asarray(q_arm, float)
    if slots:
        obs = jax.tree.map(lambda *xs: jnp.stack(xs), *slots)
    else:  # no obstacle slots: an empty (0,) batch keeps the pytree structure
        obs = jax.tree.map(lambda x: x[None][:0], make_body("box", [0.05, 0.05, 0.05],
                                                            n_waypoints=spec.n_waypoints))
    f = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
    keys = {s.name: s.key for s in scalar_fields() if len(s.attrs) == 1}
    kw = scene_scalars({keys.get(k, k): v for k, v in scalars.items()})
    if sensor is not None:
        kw["sensor"] = sensor
    return Scene(base=f(base), q_arm=f(q_arm), table=table, target=target, obstacles=obs, **kw,
                 p_ext=f(np.zeros(6) if p_ext is None else p_ext), has_p_ext=jnp.asarray(p_ext is not None))


def stack_scenes(scenes: list[Scene]) -> Scene:
    """A batched Scene (leading axis = len(scenes)) from single scenes of the same SceneSpec."""
    return jax.tree.map(lambda *xs: jnp.stack(xs), *scenes)


def index_scene(scenes: Scene, i: int) -> Scene:
    """Scene i of a batch."""
    return jax.tree.map(lambda x: x[i], scenes)
