"""Parameter search spaces as data: per-PlannerParams ranges (linear or log), choices and ties, from TOML.

A space file names PlannerParams fields under ``[space]``::

    [space]
    gamma  = {range = [1.0, 16.0], log = true}   # continuous; log = true samples log-uniformly
    d_e    = {range = [0.06, 0.20], points = 4}  # points = grid points of this dimension
    c_ax   = {choice = [0.06, 0.08, 0.10]}       # one of the listed values
    c_ay   = {same_as = "c_ax"}                  # tied: always equal to c_ax (not a dimension)

    [grid]
    points = 3                                   # default grid points of a range

Every error names the file, the key and the value: unknown field names, static (shape-fixing) fields,
``dt_plan`` (it fixes the simulator's substep count, so it cannot vary inside one batched call),
empty ranges (lo >= hi), values outside the field's documented ``[lo, hi]`` (``ariojax.params``), a log
range that is not positive, and ties to a field that is not a dimension.

The grid is the full factorial of the dimensions (each range at its own ``points``, linear or
geometric; each choice at its values), in row-major order of the file's dimension order.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from pathlib import Path
from typing import Any, Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from ariojax.params import read_toml
from ariojax.params import PlannerParams, replace

DEFAULT_POINTS = 3
NOT_SEARCHABLE = {"dt_plan": "it fixes the simulator's substep count (one compiled rollout per dt_plan)"}


@dataclasses.dataclass(frozen=True)
class Dim:
    """One searched field: ``kind`` "range" (lo, hi, log, points) or "choice" (values)."""

    name: str
    kind: str
    lo: float
    hi: float
    log: bool = False
    values: tuple[float, ...] = ()
    points: int = DEFAULT_POINTS

    def grid(self) -> np.ndarray:
        """This dimension's grid points (points,) float64, rounded to 12 significant digits (clean TOML)."""
        if self.kind == "choice":
            return np.asarray(self.values, float)
        g = np.geomspace(self.lo, self.hi, self.points) if self.log else np.linspace(self.lo, self.hi, self.points)
        return np.array([float(f"{v:.12g}") for v in g])


@dataclasses.dataclass(frozen=True)
class SearchSpace:
    """Searched dimensions (in file order), ties {field: source field}, and the file it came from."""

    dims: tuple[Dim, ...]
    ties: tuple[tuple[str, str], ...] = ()
    source: str = "<space>"

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(d.name for d in self.dims)

    @property
    def grid_size(self) -> int:
        return int(np.prod([len(d.grid()) for d in self.dims])) if self.dims else 0


def tunable_fields() -> dict[str, Mapping[str, Any]]:
    """PlannerParams leaves that may be searched, with their metadata (lo, hi, doc)."""
    return {f.name: f.metadata for f in dataclasses.fields(PlannerParams)
            if not f.metadata.get("static") and f.name not in NOT_SEARCHABLE}


def _err(source: str, key: str, msg: str) -> ValueError:
    return ValueError(f"{source}: {key}: {msg}")


def _num(source: str, key: str, v) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)):
        raise _err(source, key, f"expected a finite number, got {v!r}")
    return float(v)


def _in_bounds(source: str, key: str, v: float, meta: Mapping[str, Any], what: str) -> None:
    lo, hi = meta["lo"], meta["hi"]
    if not lo <= v <= hi:
        raise _err(source, key, f"{what} {v!r} is outside the field's documented range [{lo}, {hi}]")


def parse_dim(source: str, name: str, spec, default_points: int = DEFAULT_POINTS) -> Dim | str:
    """One entry of ``[space]``: a Dim, or the source field's name for ``{same_as = ...}``."""
    key = f"space.{name}"
    fields = tunable_fields()
    if name not in fields:
        static = {f.name for f in dataclasses.fields(PlannerParams) if f.metadata.get("static")}
        if name in static:
            raise _err(source, key, "a static field (it fixes array shapes) cannot be searched in a batched call")
        if name in NOT_SEARCHABLE:
            raise _err(source, key, f"cannot be searched: {NOT_SEARCHABLE[name]}")
        raise _err(source, key, f"unknown PlannerParams field {name!r} (searchable: {', '.join(sorted(fields))})")
    if not isinstance(spec, Mapping):
        raise _err(source, key, f"expected a table like {{range = [lo, hi]}}, {{choice = [...]}} or "
                                f"{{same_as = \"field\"}}, got {spec!r}")
    kinds = [k for k in ("range", "choice", "same_as") if k in spec]
    if len(kinds) != 1:
        raise _err(source, key, f"give exactly one of range, choice, same_as; got {dict(spec)!r}")
    kind = kinds[0]
    allowed = {"range": {"range", "log", "points"}, "choice": {"choice"}, "same_as": {"same_as"}}[kind]
    extra = sorted(set(spec) - allowed)
    if extra:
        raise _err(source, f"{key}.{extra[0]}", f"unknown key for a {kind} (allowed: {', '.join(sorted(allowed))})")
    meta = fields[name]
    if kind == "same_as":
        other = spec["same_as"]
        if not isinstance(other, str):
            raise _err(source, f"{key}.same_as", f"expected a field name, got {other!r}")
        return other
    if kind == "choice":
        vals = spec["choice"]
        if not isinstance(vals, list) or not vals:
            raise _err(source, f"{key}.choice", f"needs a non-empty list of numbers, got {vals!r}")
        nums = tuple(_num(source, f"{key}.choice", v) for v in vals)
        if len(set(nums)) != len(nums):
            raise _err(source, f"{key}.choice", f"repeated values in {list(nums)}")
        for v in nums:
            _in_bounds(source, f"{key}.choice", v, meta, "value")
        return Dim(name, "choice", min(nums), max(nums), values=nums, points=len(nums))
    rng = spec["range"]
    if not isinstance(rng, list) or len(rng) != 2:
        raise _err(source, f"{key}.range", f"needs [lo, hi], got {rng!r}")
    lo, hi = (_num(source, f"{key}.range", v) for v in rng)
    if not lo < hi:
        raise _err(source, f"{key}.range", f"range [{lo}, {hi}] is empty (needs lo < hi; for one value use "
                                           f"choice = [{lo}] or set it in --params)")
    _in_bounds(source, f"{key}.range", lo, meta, "lower bound")
    _in_bounds(source, f"{key}.range", hi, meta, "upper bound")
    log = spec.get("log", False)
    if not isinstance(log, bool):
        raise _err(source, f"{key}.log", f"expected true or false, got {log!r}")
    if log and lo <= 0:
        raise _err(source, f"{key}.range", f"a log range needs lo > 0, got [{lo}, {hi}]")
    points = spec.get("points", default_points)
    if isinstance(points, bool) or not isinstance(points, int) or points < 2:
        raise _err(source, f"{key}.points", f"expected an integer >= 2, got {points!r}")
    return Dim(name, "range", lo, hi, log=log, points=points)


def space_from_mapping(data: Mapping[str, Any], source: str = "<space>") -> SearchSpace:
    """Validate and parse a space mapping (the contents of a space TOML file)."""
    if not isinstance(data, Mapping):
        raise _err(source, "<top level>", f"expected a table, got {data!r}")
    extra = sorted(set(data) - {"space", "grid"})
    if extra:
        raise _err(source, extra[0], "unknown table (allowed: [space], [grid])")
    grid = data.get("grid", {})
    if not isinstance(grid, Mapping) or set(grid) - {"points"}:
        raise _err(source, "grid", f"expected a table with only 'points', got {grid!r}")
    points = grid.get("points", DEFAULT_POINTS)
    if isinstance(points, bool) or not isinstance(points, int) or points < 2:
        raise _err(source, "grid.points", f"expected an integer >= 2, got {points!r}")
    space = data.get("space")
    if not isinstance(space, Mapping) or not space:
        raise _err(source, "space", "missing or empty: name at least one PlannerParams field to search")
    dims, ties = [], []
    for name, spec in space.items():
        d = parse_dim(source, name, spec, points)
        if isinstance(d, str):
            ties.append((name, d))
        else:
            dims.append(d)
    names = {d.name for d in dims}
    for name, other in ties:
        if other not in names:
            raise _err(source, f"space.{name}.same_as", f"{other!r} is not a searched range or choice "
                                                        f"(searched: {', '.join(sorted(names)) or 'none'})")
        d = next(x for x in dims if x.name == other)
        meta = tunable_fields()[name]
        _in_bounds(source, f"space.{name}.same_as", d.lo, meta, f"{other}'s lower bound")
        _in_bounds(source, f"space.{name}.same_as", d.hi, meta, f"{other}'s upper bound")
    if not dims:
        raise _err(source, "space", "no range or choice to search (only ties)")
    return SearchSpace(tuple(dims), tuple(ties), source)


def load_space(path: str | Path) -> SearchSpace:
    """Parse a search-space TOML file; ``ValueError`` naming the file, key and value on any problem."""
    path = Path(path)
    data = read_toml(path, "search-space")
    return space_from_mapping(data, str(path))


def grid_points(space: SearchSpace) -> list[dict[str, float]]:
    """The full factorial of the space's dimensions, row-major in dimension order."""
    axes = [d.grid() for d in space.dims]
    return [{d.name: float(v) for d, v in zip(space.dims, combo)} for combo in itertools.product(*axes)]


def check_values(space: SearchSpace, values: Mapping[str, float]) -> None:
    """A trial's values: exactly the space's dimensions, each inside its range or among its choices."""
    if set(values) != set(space.names):
        raise ValueError(f"{space.source}: trial values {sorted(values)} do not match the space {sorted(space.names)}")
    for d in space.dims:
        v = float(values[d.name])
        ok = (v in d.values) if d.kind == "choice" else (d.lo - 1e-12 * abs(d.lo) <= v <= d.hi + 1e-12 * abs(d.hi))
        if not ok:
            raise ValueError(f"{space.source}: space.{d.name}: trial value {v!r} is outside the space")


def apply(space: SearchSpace, base: PlannerParams, values: Mapping[str, float]) -> PlannerParams:
    """``base`` with a trial's values (and the ties) set; host floats."""
    check_values(space, values)
    changes = {k: float(v) for k, v in values.items()}
    changes.update({name: changes[other] for name, other in space.ties})
    return replace(base, **changes)


def stack_params(params: Sequence[PlannerParams]) -> PlannerParams:
    """K parameter sets -> one PlannerParams whose leaves have shape (K,) float32 (static fields shared)."""
    statics = {(p.cc_iters, p.cc_grid) for p in params}
    if len(statics) != 1:
        raise ValueError(f"parameter sets differ in static fields (cc_iters, cc_grid): {sorted(statics)}")
    return jax.tree.map(lambda *xs: jnp.asarray(np.asarray(xs, np.float32)), *params)
