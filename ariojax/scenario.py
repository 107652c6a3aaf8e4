"""The scenario schema: family TOML files with validation, and ``sample(family, key, n) -> Scene``.

A family file describes a distribution of scenes (docs/architecture.md, "Scenario families"). Every numeric field is a fixed
value or a distribution:

    x = 0.7                      # fixed
    x = {range = [0.6, 0.8]}     # uniform in [lo, hi]
    x = {choice = [0.6, 0.7]}    # one of the values, uniformly
    n = {randint = [0, 12]}      # integer in [lo, hi], inclusive (counts, ticks)

Vectors are lists whose items are any of those. A file whose fields are all fixed is a single
scene (``ariojax run`` samples it once). Positions are world-frame metres with the robot starting
at the origin looking along +x; an obstacle's ``pos`` is an offset from the target's sampled start
when ``relative_to = "target"``.

Tables: ``[family]`` (name, description, horizon_s), ``[robot]`` (base [x, y, yaw], q_arm "home" or
5 values), ``[table]``, ``[target]``, ``[[obstacles]]``, ``[clutter]`` (count and ranges for random
primitives), ``[p_ext]`` (pose [x, y, z, rx, ry, rz] in B0) and the tables of the declared scene
scalars (``ariojax.sim.scene.scalar_fields``: ``[sensor]``, ``[timing]`` cmd_latency, ``[success]``
lift_height), whose keys, defaults and ranges come from those declarations. A body's
``motion`` table has ``kind`` (static | line | arc | sinusoid | waypoints) and the path fields of
``ariojax.sim.paths`` (``delta`` = p1 - p0 for a line, ``centre_offset`` = centre - p0 for an arc,
``waypoint_offsets`` relative to p0). Every error names the file, the key and the value.

Sampling is pure JAX and deterministic per key: scene ``i`` of a family uses
``fold_in(key, start + i)``, and each field its own stream ``fold_in(k_i, crc32(field path))``, so a
chunked sweep samples exactly the scenes of an unchunked one, and adding a field to a family leaves
the other fields' samples unchanged.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import zlib
from pathlib import Path as FsPath
from typing import Any, Mapping

import jax
import jax.numpy as jnp
import numpy as np

from ariojax.jmath import rpy_to_quat
from ariojax.params import RobotParams, read_toml, resolve_shipped, scenario_dir
from ariojax.sim import scene as sim_scene
from ariojax.sim.paths import Path, PathKind
from ariojax.sim.scene import SHAPES, Body, Scene, SceneSpec, park_position

_SIZE_LEN = {"box": 3, "capsule": 2, "sphere": 1}
_MOTION_KINDS = {"static": PathKind.STATIC, "line": PathKind.LINE, "arc": PathKind.ARC,
                 "sinusoid": PathKind.SINUSOID, "waypoints": PathKind.WAYPOINTS}
_CLUTTER_TRIES = 8


# ----------------------------------------------------------------------------- distributions

@dataclasses.dataclass(frozen=True)
class Dist:
    """One scalar field: kind fixed | range | choice | randint, with its numbers."""

    kind: str
    values: tuple[float, ...]

    @property
    def lo(self) -> float:
        return min(self.values)

    @property
    def hi(self) -> float:
        return max(self.values)


def _fixed(x: float) -> Dist:
    return Dist("fixed", (float(x),))


class _Ctx:
    """Where we are in the file, for error messages."""

    def __init__(self, source: str):
        self.source = source

    def err(self, key: str, msg: str) -> ValueError:
        return ValueError(f"{self.source}: {key}: {msg}")


def _number(ctx: _Ctx, key: str, v) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ctx.err(key, f"expected a number, got {v!r}")
    if not math.isfinite(float(v)):
        raise ctx.err(key, f"must be finite, got {v!r}")
    return float(v)


def parse_dist(ctx: _Ctx, key: str, v, lo: float = -math.inf, hi: float = math.inf,
               integer: bool = False) -> Dist:
    """A scalar field: number, {range}, {choice} or {randint}; checked against [lo, hi]."""
    if isinstance(v, Mapping):
        if len(v) != 1 or next(iter(v)) not in ("range", "choice", "randint"):
            raise ctx.err(key, f"a distribution is one of {{range = [lo, hi]}}, {{choice = [...]}}, "
                               f"{{randint = [lo, hi]}}; got {dict(v)!r}")
        kind, vals = next(iter(v.items()))
        if not isinstance(vals, list) or not vals:
            raise ctx.err(key, f"{kind} needs a non-empty list, got {vals!r}")
        nums = tuple(_number(ctx, f"{key}.{kind}", x) for x in vals)
        if kind in ("range", "randint"):
            if len(nums) != 2:
                raise ctx.err(key, f"{kind} needs [lo, hi], got {vals!r}")
            if nums[0] > nums[1]:
                raise ctx.err(key, f"{kind} {list(nums)} is empty (lo > hi)")
            if kind == "randint" and not all(float(x).is_integer() for x in nums):
                raise ctx.err(key, f"randint bounds must be integers, got {vals!r}")
        d = Dist(kind, nums)
    else:
        d = _fixed(_number(ctx, key, v))
    if integer and not all(float(x).is_integer() for x in d.values):
        raise ctx.err(key, f"must be an integer, got {v!r}")
    if d.lo < lo or d.hi > hi:
        raise ctx.err(key, f"{v!r} is outside the allowed range [{lo}, {hi}]")
    return d


def parse_vec(ctx: _Ctx, key: str, v, n: int | None = None, **kw) -> tuple[Dist, ...]:
    """A vector field: a list of scalar fields (length n when given)."""
    if not isinstance(v, list):
        raise ctx.err(key, f"expected a list, got {v!r}")
    if n is not None and len(v) != n:
        raise ctx.err(key, f"expected {n} values, got {len(v)} ({v!r})")
    return tuple(parse_dist(ctx, f"{key}[{i}]", x, **kw) for i, x in enumerate(v))


def _check_keys(ctx: _Ctx, table: str, data: Mapping, allowed: set[str]) -> None:
    if not isinstance(data, Mapping):
        raise ctx.err(table, f"expected a table, got {data!r}")
    unknown = sorted(set(data) - allowed)
    if unknown:
        raise ctx.err(f"{table}.{unknown[0]}", f"unknown key (value {data[unknown[0]]!r}; allowed: "
                                               f"{', '.join(sorted(allowed))})")


# ----------------------------------------------------------------------------- family spec

@dataclasses.dataclass(frozen=True)
class MotionSpec:
    """A body's scripted path: kind and its fields (each a Dist or a tuple of Dists)."""

    kind: Dist                       # a choice over PathKind codes
    fields: tuple[tuple[str, Any], ...]


@dataclasses.dataclass(frozen=True)
class BodySpec:
    """A scene object's distribution (table, target or one obstacle)."""

    shape: str
    size: tuple[Dist, ...]
    rgba: tuple[Dist, ...]
    pos: tuple[Dist, ...]
    rpy: tuple[Dist, ...]            # roll, pitch, yaw of the body's start orientation, rad
    motion: MotionSpec
    relative_to_target: bool = False
    active: Dist = dataclasses.field(default_factory=lambda: _fixed(1.0))


@dataclasses.dataclass(frozen=True)
class ClutterSpec:
    """Random primitives: count, slots (shapes cycled), size and region ranges, keep-out radius."""

    count: Dist
    shapes: tuple[str, ...]
    size: tuple[Dist, ...]
    region: tuple[Dist, ...]
    keep_out: float
    rgba: tuple[Dist, ...]


@dataclasses.dataclass(frozen=True)
class Family:
    """A parsed family file (host object; hashable, so it can key compiled functions)."""

    name: str
    source: str
    description: str
    horizon_s: float
    base: tuple[Dist, ...]
    q_arm: tuple[Dist, ...] | None      # None = the robot's home keyframe
    table: BodySpec | None
    target: BodySpec
    obstacles: tuple[BodySpec, ...]
    clutter: ClutterSpec | None
    scalars: tuple[tuple[str, Dist], ...]   # (family-file key, Dist) of every declared scene scalar
    p_ext: tuple[Dist, ...] | None
    n_waypoints: int

    @property
    def scene_spec(self) -> SceneSpec:
        """The static model structure every scene of this family shares."""
        shapes = tuple(o.shape for o in self.obstacles)
        if self.clutter is not None:
            shapes += self.clutter.shapes
        return SceneSpec(target_shape=self.target.shape, obstacle_shapes=shapes, n_waypoints=self.n_waypoints)

    @property
    def is_fixed(self) -> bool:
        """True when nothing in the family is random (a single scenario)."""
        return "'range'" not in repr(self) and "'choice'" not in repr(self) and "'randint'" not in repr(self)


_MOTION_FIELDS = {  # name: (vector length or None for scalar, default)
    "t0": (None, 0.0), "speed": (None, 0.0), "delta": (3, (0.0, 0.0, 0.0)),
    "centre_offset": (3, (0.0, 0.0, 0.0)), "axis": (3, (0.0, 0.0, 1.0)), "arc_angle": (None, 2 * math.pi),
    "amp": (3, (0.0, 0.0, 0.0)), "freq": (None, 0.0), "phase": (None, 0.0), "yaw_rate": (None, 0.0),
}


def _parse_motion(ctx: _Ctx, key: str, data, n_waypoints: int) -> tuple[MotionSpec, int]:
    if data is None:
        return MotionSpec(_fixed(PathKind.STATIC), ()), 0
    _check_keys(ctx, key, data, {"kind", "waypoint_offsets"} | set(_MOTION_FIELDS))
    kind = data.get("kind", "static")
    kinds = kind if isinstance(kind, list) else [kind]
    for k in kinds:
        if k not in _MOTION_KINDS:
            raise ctx.err(f"{key}.kind", f"unknown motion {k!r} (known: {', '.join(_MOTION_KINDS)})")
    kind_d = Dist("choice" if len(kinds) > 1 else "fixed", tuple(float(_MOTION_KINDS[k]) for k in kinds))
    fields = []
    for name, (n, default) in _MOTION_FIELDS.items():
        if name in data:
            v = (parse_vec(ctx, f"{key}.{name}", data[name], n) if n else
                 parse_dist(ctx, f"{key}.{name}", data[name],
                            lo=0.0 if name in ("speed", "t0", "freq") else -math.inf))
            fields.append((name, v))
    n_wp = 0
    if "waypoint_offsets" in data:
        wps = data["waypoint_offsets"]
        if not isinstance(wps, list) or not wps:
            raise ctx.err(f"{key}.waypoint_offsets", f"expected a non-empty list of [x, y, z], got {wps!r}")
        pts = tuple(parse_vec(ctx, f"{key}.waypoint_offsets[{i}]", w, 3) for i, w in enumerate(wps))
        fields.append(("waypoint_offsets", pts))
        n_wp = len(pts)
    if PathKind.WAYPOINTS in [_MOTION_KINDS[k] for k in kinds] and n_wp == 0:
        raise ctx.err(f"{key}.waypoint_offsets", "a waypoints motion needs waypoint_offsets")
    return MotionSpec(kind_d, tuple(fields)), n_wp


def _parse_size(ctx: _Ctx, key: str, shape: str, v) -> tuple[Dist, ...]:
    size = parse_vec(ctx, key, v, _SIZE_LEN[shape], lo=0.0, hi=5.0)
    for i, d in enumerate(size):
        if d.lo <= 0.0:
            raise ctx.err(f"{key}[{i}]", f"a {shape}'s size must be positive, got {d.values}")
    return size


def _parse_body(ctx: _Ctx, key: str, data, allow_relative: bool) -> tuple[BodySpec, int]:
    allowed = {"shape", "size", "rgba", "pos", "yaw", "rpy", "motion", "active"} | ({"relative_to"} if allow_relative else set())
    _check_keys(ctx, key, data, allowed)
    for req in ("shape", "size", "pos"):
        if req not in data:
            raise ctx.err(f"{key}.{req}", "missing (required)")
    shape = data["shape"]
    if shape not in SHAPES:
        raise ctx.err(f"{key}.shape", f"unknown shape {shape!r} (known: {', '.join(sorted(SHAPES))}; "
                                      "cylinders are invisible to mjx.ray)")
    size = _parse_size(ctx, f"{key}.size", shape, data["size"])
    rgba = parse_vec(ctx, f"{key}.rgba", data.get("rgba", [0.5, 0.5, 0.5, 1.0]), 4, lo=0.0, hi=1.0)
    pos = parse_vec(ctx, f"{key}.pos", data["pos"], 3, lo=-20.0, hi=20.0)
    if "yaw" in data and "rpy" in data:
        raise ctx.err(f"{key}.yaw", "give either yaw or rpy, not both")
    rpy = parse_vec(ctx, f"{key}.rpy", data.get("rpy", [0.0, 0.0, data.get("yaw", 0.0)]), 3)
    active = parse_dist(ctx, f"{key}.active", data.get("active", 1.0), lo=0.0, hi=1.0)
    rel = data.get("relative_to")
    if rel not in (None, "target", "world"):
        raise ctx.err(f"{key}.relative_to", f"expected \"target\" or \"world\", got {rel!r}")
    motion, n_wp = _parse_motion(ctx, f"{key}.motion", data.get("motion"), 0)
    return BodySpec(shape, size, rgba, pos, rpy, motion, rel == "target", active), n_wp


def _parse_clutter(ctx: _Ctx, data) -> ClutterSpec:
    key = "clutter"
    _check_keys(ctx, key, data, {"count", "max", "shapes", "size", "region", "keep_out", "rgba"})
    max_n = data.get("max", 12)
    if isinstance(max_n, bool) or not isinstance(max_n, int) or not 0 < max_n <= 32:
        raise ctx.err("clutter.max", f"must be an integer in [1, 32], got {max_n!r}")
    count = parse_dist(ctx, "clutter.count", data.get("count", {"randint": [0, max_n]}), lo=0, hi=max_n,
                       integer=True)
    shapes = data.get("shapes", ["box", "capsule", "sphere"])
    if not isinstance(shapes, list) or not shapes or any(s not in SHAPES for s in shapes):
        raise ctx.err("clutter.shapes", f"expected a list of shapes from {sorted(SHAPES)}, got {shapes!r}")
    size = parse_vec(ctx, "clutter.size", data.get("size", [{"range": [0.02, 0.05]}] * 3), 3, lo=0.0, hi=2.0)
    if any(d.lo <= 0 for d in size):
        raise ctx.err("clutter.size", "sizes must be positive")
    if "region" not in data:
        raise ctx.err("clutter.region", "missing (required): [x, y, z] ranges where primitives are placed")
    region = parse_vec(ctx, "clutter.region", data["region"], 3, lo=-20.0, hi=20.0)
    keep_out = _number(ctx, "clutter.keep_out", data.get("keep_out", 0.08))
    if keep_out < 0:
        raise ctx.err("clutter.keep_out", f"must be >= 0, got {keep_out}")
    rgba = parse_vec(ctx, "clutter.rgba", data.get("rgba", [0.3, 0.5, 0.8, 1.0]), 4, lo=0.0, hi=1.0)
    slot_shapes = tuple(shapes[i % len(shapes)] for i in range(max_n))
    return ClutterSpec(count, slot_shapes, size, region, keep_out, rgba)


def scalar_tables() -> dict[str, tuple[sim_scene.Scalar, ...]]:
    """The family-file tables of the declared scene scalars (``ariojax.sim.scene.scalar_fields``), each with its fields."""
    out: dict[str, tuple[sim_scene.Scalar, ...]] = {}
    for f in sim_scene.scalar_fields():
        out[f.table] = out.get(f.table, ()) + (f,)
    return out


def _parse_scalars(ctx: _Ctx, data: Mapping) -> tuple[tuple[str, Dist], ...]:
    """Every declared scene scalar's Dist (its default where the file leaves it out), checked against its range."""
    out = []
    for table, fields in scalar_tables().items():
        t = data.get(table, {})
        _check_keys(ctx, table, t, {f.name for f in fields})
        out += [(f.key, parse_dist(ctx, f.key, t.get(f.name, f.default), lo=f.lo, hi=f.hi, integer=f.integer))
                for f in fields]
    s = dict(out)
    if s["sensor.d_min"].hi >= s["sensor.d_max"].lo:
        raise ctx.err("sensor.d_min", f"d_min {s['sensor.d_min'].values} must stay below d_max "
                                      f"{s['sensor.d_max'].values}")
    return tuple(out)


def family_from_mapping(data: Mapping[str, Any], source: str = "<family>") -> Family:
    """Validate and parse a family mapping (the contents of a TOML file)."""
    ctx = _Ctx(source)
    _check_keys(ctx, "<top level>", data, {"family", "robot", "table", "target", "obstacles", "clutter", "p_ext",
                                           *scalar_tables()})
    fam = data.get("family", {})
    _check_keys(ctx, "family", fam, {"name", "description", "horizon_s"})
    name = fam.get("name", FsPath(source).stem)
    if not isinstance(name, str) or not name:
        raise ctx.err("family.name", f"expected a non-empty string, got {name!r}")
    horizon = _number(ctx, "family.horizon_s", fam.get("horizon_s", 20.0))
    if not 0.25 <= horizon <= 600:
        raise ctx.err("family.horizon_s", f"must be in [0.25, 600] s, got {horizon}")

    rob = data.get("robot", {})
    _check_keys(ctx, "robot", rob, {"base", "q_arm"})
    base = parse_vec(ctx, "robot.base", rob.get("base", [0.0, 0.0, 0.0]), 3, lo=-20.0, hi=20.0)
    q_arm = rob.get("q_arm", "home")
    q_arm = None if q_arm == "home" else parse_vec(ctx, "robot.q_arm", q_arm, 5, lo=-math.pi, hi=math.pi)

    if "target" not in data:
        raise ctx.err("target", "missing (required)")
    target, n_wp = _parse_body(ctx, "target", data["target"], allow_relative=False)
    table = None
    if "table" in data:
        table, _ = _parse_body(ctx, "table", {"shape": "box", **data["table"]}, allow_relative=False)
        if table.motion.kind.values != (float(PathKind.STATIC),):
            raise ctx.err("table.motion", "the table is static")
    obstacles = []
    obs_data = data.get("obstacles", [])
    if not isinstance(obs_data, list):
        raise ctx.err("obstacles", f"expected an array of tables ([[obstacles]]), got {obs_data!r}")
    for i, o in enumerate(obs_data):
        spec, k = _parse_body(ctx, f"obstacles[{i}]", o, allow_relative=True)
        obstacles.append(spec)
        n_wp = max(n_wp, k)
    clutter = _parse_clutter(ctx, data["clutter"]) if "clutter" in data else None

    scalars = _parse_scalars(ctx, data)
    p_ext = None
    if "p_ext" in data:
        pe = data["p_ext"]
        _check_keys(ctx, "p_ext", pe, {"pose"})
        p_ext = parse_vec(ctx, "p_ext.pose", pe.get("pose"), 6, lo=-20.0, hi=20.0)

    n_obs = len(obstacles) + (len(clutter.shapes) if clutter else 0)
    if n_obs > 48:
        raise ctx.err("obstacles", f"{n_obs} obstacle slots is more than the 48 supported")
    return Family(name=name, source=source, description=str(fam.get("description", "")), horizon_s=horizon,
                  base=base, q_arm=q_arm, table=table, target=target, obstacles=tuple(obstacles),
                  clutter=clutter, scalars=scalars, p_ext=p_ext,
                  n_waypoints=max(n_wp, 1))


def load_family(path: str | FsPath) -> Family:
    """Parse a family TOML file; ``ValueError`` naming the file, key and value on any problem."""
    path = FsPath(path)
    data = read_toml(path, "family")
    return family_from_mapping(data, str(path))


def load_families(paths, what: str = "sweep") -> list[Family]:
    """``load_family`` of each path; one run (``what``) needs unique family names."""
    families = [load_family(p) for p in paths]
    names = [f.name for f in families]
    if len(set(names)) != len(names):
        raise ValueError(f"family names must be unique in one {what}, got {names}")
    return families


def resolve_family_path(name: str | FsPath) -> FsPath:
    """A family file path, or the name of a shipped family (``gap`` -> scenarios/gap.toml)."""
    return resolve_shipped(name, scenario_dir(), "family", "family")


# ----------------------------------------------------------------------------- sampling (JAX)

def _key_for(key, path: str):
    return jax.random.fold_in(key, zlib.crc32(path.encode()) & 0x7FFFFFFF)


def draw(key, path: str, d: Dist) -> jnp.ndarray:
    """One float32 sample of a scalar field (its own stream ``path``)."""
    if d.kind == "fixed":
        return jnp.float32(d.values[0])
    k = _key_for(key, path)
    if d.kind == "range":
        return jax.random.uniform(k, (), jnp.float32, d.values[0], d.values[1])
    if d.kind == "randint":
        return jax.random.randint(k, (), int(d.values[0]), int(d.values[1]) + 1).astype(jnp.float32)
    vals = jnp.asarray(d.values, jnp.float32)
    return vals[jax.random.randint(k, (), 0, len(d.values))]


def draw_vec(key, path: str, ds: tuple[Dist, ...]) -> jnp.ndarray:
    return jnp.stack([draw(key, f"{path}[{i}]", d) for i, d in enumerate(ds)]) if ds else jnp.zeros(0)


def draw_vecs(key, paths: list[str], ds: tuple[Dist, ...]) -> jnp.ndarray:
    """``stack([draw_vec(key, p, ds) for p in paths])`` (len(paths), len(ds)), the same numbers, with
    the uniform fields drawn by one vectorised fold_in + uniform (a smaller program to compile)."""
    cols = []
    for i, d in enumerate(ds):
        if d.kind == "range":
            crcs = np.array([zlib.crc32(f"{p}[{i}]".encode()) & 0x7FFFFFFF for p in paths], np.uint32)
            keys = jax.vmap(lambda c: jax.random.fold_in(key, c))(jnp.asarray(crcs))
            lo, hi = float(d.values[0]), float(d.values[1])
            cols.append(jax.vmap(lambda k: jax.random.uniform(k, (), jnp.float32, lo, hi))(keys))
        else:
            cols.append(jnp.stack([draw(key, f"{p}[{i}]", d) for p in paths]))
    return jnp.stack(cols, axis=-1) if ds else jnp.zeros((len(paths), 0))


def _size3(shape: str, size: jnp.ndarray) -> jnp.ndarray:
    return jnp.concatenate([size, jnp.zeros(3 - size.shape[0], jnp.float32)])


def _motion_path(key, path: str, m: MotionSpec, p0, rpy, n_wp: int) -> Path:
    f = dict(m.fields)

    def get(name):
        n, default = _MOTION_FIELDS[name]
        if name not in f:
            return jnp.asarray(default, jnp.float32)
        return draw_vec(key, f"{path}.{name}", f[name]) if n else draw(key, f"{path}.{name}", f[name])

    wps = f.get("waypoint_offsets", ())
    if wps:
        pts = jnp.stack([p0 + draw_vec(key, f"{path}.waypoint_offsets[{i}]", w) for i, w in enumerate(wps)])
        pts = jnp.concatenate([pts, jnp.repeat(pts[-1:], n_wp - len(wps), axis=0)], axis=0)
    else:
        pts = jnp.repeat(p0[None], n_wp, axis=0)
    return Path(kind=draw(key, f"{path}.kind", m.kind).astype(jnp.int32), t0=get("t0"), speed=get("speed"),
                p0=p0, p1=p0 + get("delta"), centre=p0 + get("centre_offset"), axis=get("axis"),
                arc_angle=get("arc_angle"), amp=get("amp"), freq=get("freq"), phase=get("phase"),
                waypoints=pts, n_waypoints=jnp.int32(len(wps)), yaw_rate=get("yaw_rate"), quat0=rpy_to_quat(rpy))


def _body(key, path: str, b: BodySpec, n_wp: int, offset=None) -> Body:
    p0 = draw_vec(key, f"{path}.pos", b.pos)
    if offset is not None:
        p0 = p0 + offset
    rpy = draw_vec(key, f"{path}.rpy", b.rpy)
    return Body(path=_motion_path(key, f"{path}.motion", b.motion, p0, rpy, n_wp),
                size=_size3(b.shape, draw_vec(key, f"{path}.size", b.size)),
                rgba=draw_vec(key, f"{path}.rgba", b.rgba), active=draw(key, f"{path}.active", b.active) > 0.5)


def _static_body(shape: str, size, rgba, pos, active, n_wp: int) -> Body:
    pos = jnp.asarray(pos, jnp.float32)
    z3 = jnp.zeros(3, jnp.float32)
    path = Path(kind=jnp.int32(PathKind.STATIC), t0=jnp.float32(0), speed=jnp.float32(0), p0=pos, p1=pos,
                centre=pos, axis=jnp.array([0, 0, 1], jnp.float32), arc_angle=jnp.float32(0), amp=z3,
                freq=jnp.float32(0), phase=jnp.float32(0), waypoints=jnp.repeat(pos[None], n_wp, axis=0),
                n_waypoints=jnp.int32(0), yaw_rate=jnp.float32(0), quat0=jnp.array([1, 0, 0, 0], jnp.float32))
    return Body(path=path, size=jnp.asarray(size, jnp.float32), rgba=jnp.asarray(rgba, jnp.float32),
                active=jnp.asarray(active))


def _park_if_inactive(b: Body, slot: int, n_wp: int) -> Body:
    """An inactive body waits at its slot's parking place on a static path."""
    parked = _static_body("box", b.size, b.rgba, park_position(slot), False, n_wp)
    return jax.tree.map(lambda x, y: jnp.where(b.active, x, y), b, parked)


def _clutter_bodies(key, c: ClutterSpec, target_p0, n_wp: int) -> list[Body]:
    """Clutter slots: the first ``count`` active, each placed by up to 8 tries outside the keep-out."""
    count = draw(key, "clutter.count", c.count)
    bodies = []
    for j, shape in enumerate(c.shapes):
        size = draw_vec(key, f"clutter[{j}].size", c.size)
        size = _size3(shape, size[:_SIZE_LEN[shape]])
        radius = jnp.max(size) if shape != "capsule" else size[0] + size[1]
        tries = draw_vecs(key, [f"clutter[{j}].pos.try{t}" for t in range(_CLUTTER_TRIES)], c.region)
        clear = jnp.linalg.norm(tries[:, :2] - target_p0[:2], axis=-1) > c.keep_out + radius
        pick = jnp.argmax(clear)
        ok = jnp.any(clear)
        active = (j < count) & ok
        pos = tries[pick]
        bodies.append(_static_body(shape, size, draw_vec(key, f"clutter[{j}].rgba", c.rgba), pos, active, n_wp))
    return bodies


def slot_layout(family: Family, spec: SceneSpec) -> list[int]:
    """Slot of ``spec`` that each of the family's obstacles (explicit, then clutter) occupies."""
    shapes = list(family.scene_spec.obstacle_shapes)
    free = list(range(spec.n_obstacles))
    layout = []
    for i, shape in enumerate(shapes):
        slot = next((j for j in free if spec.obstacle_shapes[j] == shape), None)
        if slot is None:
            raise ValueError(f"{family.source}: obstacle {i} ({shape}) has no free {shape} slot in "
                             f"the model's layout {spec.obstacle_shapes}")
        free.remove(slot)
        layout.append(slot)
    return layout


def merged_spec(families) -> SceneSpec:
    """One model layout that holds every family's obstacles (so one compile serves them all)."""
    families = list(families)
    targets = {f.target.shape for f in families}
    if len(targets) != 1:
        raise ValueError(f"families {[f.name for f in families]} use different target shapes {sorted(targets)}; "
                         "sweep them in separate runs")
    counts: dict[str, int] = {}
    for f in families:
        for shape in set(f.scene_spec.obstacle_shapes):
            counts[shape] = max(counts.get(shape, 0), f.scene_spec.obstacle_shapes.count(shape))
    shapes = tuple(s for s in sorted(counts) for _ in range(counts[s]))
    return SceneSpec(target_shape=targets.pop(), obstacle_shapes=shapes,
                     n_waypoints=max(f.n_waypoints for f in families))


def sample_one(family: Family, key, robot: RobotParams, spec: SceneSpec | None = None) -> Scene:
    """One scene of the family for ``key`` (pure JAX; vmap over keys for a batch), laid out for ``spec``."""
    spec = family.scene_spec if spec is None else spec
    n_wp = spec.n_waypoints
    if family.n_waypoints > n_wp:
        raise ValueError(f"{family.source}: needs {family.n_waypoints} waypoints, the layout holds {n_wp}")
    layout = slot_layout(family, spec)
    target = _body(key, "target", family.target, n_wp)
    t_p0 = target.path.p0
    bodies = [_park_if_inactive(_body(key, f"obstacles[{i}]", o, n_wp,
                                      offset=t_p0 if o.relative_to_target else None), layout[i], n_wp)
              for i, o in enumerate(family.obstacles)]
    if family.clutter is not None:
        k0 = len(family.obstacles)
        clutter = _clutter_bodies(key, family.clutter, t_p0, n_wp)
        bodies += [_park_if_inactive(b, layout[k0 + j], n_wp) for j, b in enumerate(clutter)]
    slots = [_static_body(shape, jnp.full(3, 0.05), jnp.ones(4), park_position(j), False, n_wp)
             for j, shape in enumerate(spec.obstacle_shapes)]
    for b, slot in zip(bodies, layout):
        slots[slot] = b
    if slots:
        obs = jax.tree.map(lambda *xs: jnp.stack(xs), *slots)
    else:
        obs = jax.tree.map(lambda x: x[None][:0], _static_body("box", jnp.full(3, 0.05), jnp.ones(4),
                                                               park_position(0), False, n_wp))
    if family.table is not None:
        table = _body(key, "table", family.table, n_wp)
    else:
        table = _static_body("box", [0.3, 0.4, 0.35], [0.5, 0.5, 0.5, 1.0], park_position(20), False, n_wp)
    q_arm = (jnp.asarray(robot.q_home, jnp.float32)[1:] if family.q_arm is None
             else draw_vec(key, "robot.q_arm", family.q_arm))
    scalars = sim_scene.scene_scalars({k: draw(key, k, d) for k, d in family.scalars})
    p_ext = jnp.zeros(6, jnp.float32) if family.p_ext is None else draw_vec(key, "p_ext.pose", family.p_ext)
    return Scene(base=draw_vec(key, "robot.base", family.base), q_arm=q_arm, table=table, target=target,
                 obstacles=obs, **scalars, p_ext=p_ext, has_p_ext=jnp.asarray(family.p_ext is not None))


def scene_keys(key, n: int, start: int = 0) -> jnp.ndarray:
    """Per-scene keys ``fold_in(key, start + i)``, i < n."""
    return jax.vmap(lambda i: jax.random.fold_in(key, i))(jnp.arange(start, start + n, dtype=jnp.uint32))


@functools.lru_cache(maxsize=64)
def _sampler(family: Family, spec: SceneSpec | None):
    """jit(vmap(sample_one)) of one family and spec, built once: the robot and keys are arguments, so
    a sweep's chunks and repeated draws reuse one executable per batch size (``sample`` rounds the size up
    to a multiple of SAMPLE_BLOCK)."""
    return jax.jit(jax.vmap(lambda k, robot: sample_one(family, k, robot, spec), in_axes=(0, None)))


SAMPLE_BLOCK = 64   # draws are compiled for a multiple of this many scenes (n = 1 and n = 64 share one)


def sample(family: Family, key, n: int, robot: RobotParams, start: int = 0,
           spec: SceneSpec | None = None) -> Scene:
    """``n`` scenes (a Scene batched on axis 0), deterministic per key; scene i = index start + i.

    The draw runs for n rounded up to a multiple of SAMPLE_BLOCK (scene i depends on its index alone) and
    keeps the first n, so a family's sizes up to a block share one compiled sampler."""
    m = -(-int(n) // SAMPLE_BLOCK) * SAMPLE_BLOCK
    scenes = _sampler(family, spec)(scene_keys(key, m, start), robot)
    return scenes if m == n else jax.tree.map(lambda x: x[:n], scenes)


def family_key(seed: int, family: Family):
    """The family's base key for a sweep seed (different families draw independent scenes)."""
    return jax.random.fold_in(jax.random.PRNGKey(seed), zlib.crc32(family.name.encode()) & 0x7FFFFFFF)
