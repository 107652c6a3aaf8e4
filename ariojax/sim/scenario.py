"""A fixed-valued scenario TOML -> (SceneSpec, Scene, RolloutConfig, camera size), with clear errors.

(A scenario *family* with ranges and ``sample(family, key, n)`` comes later; this reads one scene.)
Every unknown key, wrong type or non-finite number raises ValueError naming the file, the key and
the value. Units: m, s, rad; sizes in MuJoCo's geom convention (box half extents; capsule [radius,
half length] along its local z; sphere [radius]). Schema (all tables optional except [target]):

    [episode]   horizon_s = 20.0, dt_plan = 0.25, width = 80, height = 60, seed = 0,
                max_delay_ticks = 2, record_every = 1
    [robot]     base = [x, y, yaw], q_arm = [5 joints] (default: the model's home pose)
    [table]     size = [hx, hy, hz], pos = [x, y, z], rgba = [r, g, b, a]
    [target]    shape = "capsule" | "box" | "sphere", size, pos, rgba, rpy = [r, p, y] or quat = [w, x, y, z]
    [target.path] / [[obstacles]] ... [obstacles.path]:
                kind = "static" | "line" | "arc" | "sinusoid" | "waypoints", t0, speed, yaw_rate,
                p1 (line), centre, axis, arc_angle (arc), amp, freq, phase (sinusoid),
                waypoints = [[x, y, z], ...] (waypoints); the path starts at the body's pos
                (for a sinusoid pos is the centre of the oscillation)
    [[obstacles]] shape, size, pos, rgba, rpy/quat, path (as the target)
    [sensor]    noise_k, drop_p, d_min, d_max, delay_ticks, uv_noise_px, miss_p
    [timing]    cmd_latency (s; negative = PlannerParams.alpha)
    [success]   lift_height (m)
    [planner]   PlannerParams overrides (as ``--params`` files)
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path as FsPath
from typing import Any, Mapping

import numpy as np

from ariojax.npmath import rpy_to_quat
from ariojax.params import read_toml
from ariojax.params import PlannerParams, RobotParams, params_from_mapping
from ariojax.sim.paths import PathKind, make_path
from ariojax.sim.rollout import RolloutConfig
from ariojax.sim.scene import SHAPES, Body, Scene, SceneSpec, make_body, make_scene, make_sensor

_TOP = {"episode", "robot", "table", "target", "obstacles", "sensor", "timing", "success", "planner"}
_EPISODE = {"horizon_s": float, "dt_plan": float, "width": int, "height": int, "seed": int,
            "max_delay_ticks": int, "record_every": int}
_ROBOT = {"base": (float, 3), "q_arm": (float, 5)}
_BODY = {"shape": str, "size": (float, None), "pos": (float, 3), "rgba": (float, 4), "rpy": (float, 3),
         "quat": (float, 4), "path": dict}
_TABLE = {"size": (float, 3), "pos": (float, 3), "rgba": (float, 4)}
_PATH = {"kind": str, "t0": float, "speed": float, "yaw_rate": float, "p1": (float, 3), "centre": (float, 3),
         "axis": (float, 3), "arc_angle": float, "amp": (float, 3), "freq": float, "phase": float,
         "waypoints": (float, (None, 3))}
_SENSOR = {"noise_k": float, "drop_p": float, "d_min": float, "d_max": float, "delay_ticks": int,
           "uv_noise_px": float, "miss_p": float}
_TIMING = {"cmd_latency": float}
_SUCCESS = {"lift_height": float}


@dataclasses.dataclass(frozen=True)
class Scenario:
    """A parsed scenario: spec, scene (unbatched), config, params, width/height, seed, source."""

    spec: SceneSpec
    scene: Scene
    config: RolloutConfig
    params: PlannerParams
    width: int
    height: int
    seed: int
    source: str


def _err(src, key, msg):
    return ValueError(f"{src}: {key}: {msg}")


def _number(src, key, v, kind):
    if kind is int:
        if isinstance(v, bool) or not isinstance(v, int):
            raise _err(src, key, f"must be an integer, got {v!r}")
        return v
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise _err(src, key, f"must be a number, got {v!r}")
    if not math.isfinite(float(v)):
        raise _err(src, key, f"must be finite, got {v!r}")
    return float(v)


def _value(src, key, v, spec):
    """Check one value against a type spec: type, (float, n), (float, None), (float, (None, 3)), dict."""
    if spec is dict:
        if not isinstance(v, Mapping):
            raise _err(src, key, f"must be a table, got {v!r}")
        return v
    if spec is str:
        if not isinstance(v, str):
            raise _err(src, key, f"must be a string, got {v!r}")
        return v
    if spec in (int, float):
        return _number(src, key, v, spec)
    kind, n = spec
    if not isinstance(v, list):
        raise _err(src, key, f"must be a list of numbers, got {v!r}")
    if isinstance(n, tuple):
        return [_value(src, f"{key}[{i}]", x, (kind, n[1])) for i, x in enumerate(v)]
    if n is not None and len(v) != n:
        raise _err(src, key, f"must have {n} numbers, got {v!r}")
    return [_number(src, f"{key}[{i}]", x, kind) for i, x in enumerate(v)]


def _table(src, name, data, schema) -> dict:
    if not isinstance(data, Mapping):
        raise _err(src, name, f"must be a table, got {data!r}")
    out = {}
    for k, v in data.items():
        if k not in schema:
            raise _err(src, f"{name}.{k}", f"unknown key (value {v!r}; known: {', '.join(sorted(schema))})")
        out[k] = _value(src, f"{name}.{k}", v, schema[k])
    return out


def _path(src, name, data, pos, quat, n_wp):
    d = _table(src, name, data, _PATH)
    kinds = {k.name.lower(): k for k in PathKind}
    kind_name = d.get("kind", "static")
    if kind_name not in kinds:
        raise _err(src, f"{name}.kind", f"unknown path kind {kind_name!r} (known: {', '.join(kinds)})")
    wp = d.get("waypoints", [])
    if len(wp) > n_wp:
        raise _err(src, f"{name}.waypoints", f"{len(wp)} waypoints exceed the capacity {n_wp}")
    kw = {k: v for k, v in d.items() if k not in ("kind", "waypoints")}
    return make_path(kinds[kind_name], pos, n_max_waypoints=n_wp, waypoints=wp, quat0=quat, **kw)


def _body(src, name, data, n_wp, default_shape=None) -> tuple[str, Body]:
    d = _table(src, name, data, _BODY)
    shape = d.get("shape", default_shape)
    if shape is None:
        raise _err(src, f"{name}.shape", "missing (one of box, capsule, sphere)")
    if shape not in SHAPES:
        raise _err(src, f"{name}.shape", f"unknown shape {shape!r} (known: {', '.join(sorted(SHAPES))})")
    if "size" not in d or "pos" not in d:
        raise _err(src, name, "needs 'size' and 'pos'")
    n_size = {"box": 3, "capsule": 2, "sphere": 1}[shape]
    if len(d["size"]) != n_size:
        raise _err(src, f"{name}.size", f"a {shape} takes {n_size} numbers, got {d['size']!r}")
    if any(x <= 0 for x in d["size"]):
        raise _err(src, f"{name}.size", f"must be positive, got {d['size']!r}")
    if "rpy" in d and "quat" in d:
        raise _err(src, name, "give either 'rpy' or 'quat', not both")
    quat = np.asarray(d["quat"], float) if "quat" in d else rpy_to_quat(d.get("rpy", [0.0, 0.0, 0.0]))
    if np.linalg.norm(quat) < 1e-9:
        raise _err(src, f"{name}.quat", f"must be non-zero, got {d['quat']!r}")
    quat = quat / np.linalg.norm(quat)
    path = _path(src, f"{name}.path", d.get("path", {}), d["pos"], quat, n_wp)
    rgba = d.get("rgba", [0.5, 0.5, 0.5, 1.0])
    return shape, make_body(shape, d["size"], rgba=rgba, path=path, n_waypoints=n_wp)


def parse_scenario(data: Mapping[str, Any], robot: RobotParams, source: str = "<scenario>",
                   n_waypoints: int = 4) -> Scenario:
    """Scenario from a parsed TOML mapping (module docstring)."""
    src = source
    for k in data:
        if k not in _TOP:
            raise _err(src, k, f"unknown table (known: {', '.join(sorted(_TOP))})")
    if "target" not in data:
        raise _err(src, "target", "missing: a scenario needs a [target]")
    ep = _table(src, "episode", data.get("episode", {}), _EPISODE)
    rb = _table(src, "robot", data.get("robot", {}), _ROBOT)
    t_shape, target = _body(src, "target", data["target"], n_waypoints)
    table = None
    if "table" in data:
        tb = _table(src, "table", data["table"], _TABLE)
        if "size" not in tb or "pos" not in tb:
            raise _err(src, "table", "needs 'size' and 'pos'")
        table = make_body("box", tb["size"], rgba=tb.get("rgba", [0.6, 0.45, 0.3, 1.0]), pos=tb["pos"],
                          n_waypoints=n_waypoints)
    obs_data = data.get("obstacles", [])
    if not isinstance(obs_data, list):
        raise _err(src, "obstacles", f"must be an array of tables ([[obstacles]]), got {obs_data!r}")
    shapes, obstacles = [], []
    for i, od in enumerate(obs_data):
        s, b = _body(src, f"obstacles[{i}]", od, n_waypoints)
        shapes.append(s)
        obstacles.append(b)
    sensor = make_sensor(**_table(src, "sensor", data.get("sensor", {}), _SENSOR))
    timing = _table(src, "timing", data.get("timing", {}), _TIMING)
    success = _table(src, "success", data.get("success", {}), _SUCCESS)
    params = params_from_mapping(data.get("planner", {}), f"{src} [planner]")

    spec = SceneSpec(target_shape=t_shape, obstacle_shapes=tuple(shapes), n_waypoints=n_waypoints)
    scene = make_scene(spec, robot, target=target, table=table, obstacles=obstacles,
                       base=rb.get("base", [0.0, 0.0, 0.0]), q_arm=rb.get("q_arm"), sensor=sensor,
                       cmd_latency=timing.get("cmd_latency", -1.0), lift_height=success.get("lift_height", 0.05))
    width, height = ep.get("width", 80), ep.get("height", 60)
    for key, v in (("width", width), ("height", height), ("max_delay_ticks", ep.get("max_delay_ticks", 2)),
                   ("record_every", ep.get("record_every", 1))):
        if v < (0 if key == "max_delay_ticks" else 1):
            raise _err(src, f"episode.{key}", f"must be positive, got {v!r}")
    if ep.get("horizon_s", 20.0) <= 0:
        raise _err(src, "episode.horizon_s", f"must be positive, got {ep['horizon_s']!r}")
    dt_plan = ep.get("dt_plan", float(params.dt_plan))
    if abs(dt_plan - float(params.dt_plan)) > 1e-9:
        params = dataclasses.replace(params, dt_plan=dt_plan)
    config = RolloutConfig(horizon_s=ep.get("horizon_s", 20.0), dt_plan=dt_plan,
                           max_delay_ticks=max(ep.get("max_delay_ticks", 2), int(sensor.delay_ticks)),
                           record_every=ep.get("record_every", 1))
    return Scenario(spec=spec, scene=scene, config=config, params=params, width=width, height=height,
                    seed=ep.get("seed", 0), source=src)


def load_scenario(path: str | FsPath, robot: RobotParams, n_waypoints: int = 4) -> Scenario:
    """Read and parse a scenario TOML file; ValueError names the file."""
    path = FsPath(path)
    data = read_toml(path, "scenario")
    return parse_scenario(data, robot, str(path), n_waypoints)
