"""plan_step as one call of a robot's control loop: the configuration bound, inputs and outputs packed.

Why: on XLA's CPU backend every array that a jitted call takes or hands back has a fixed cost (a
buffer, a PjRt handle, a Python object). ``plan_step`` returns 30 arrays, and handing them back one by
one costs more than the repulsive pass (the timings: docs/benchmarks.md).
``single_step(params, robot, camera)`` returns ``step(state, obs) -> (state, Command,
StepInfo)`` with the values of ``jax.jit(plan_step)``; inside its one jitted call

- the state and the observation's small leaves arrive as one array per dtype (the depth image and the
  target mask as they are), and are split again by static slices;
- everything returned leaves as one array per dtype, which the host splits into NumPy views (a slice
  costs a fraction of a microsecond);
- the configuration (params, robot, camera) is bound as compile-time constants, as a robot session
  holds it fixed (XLA folds it into the code).

The returned trees have NumPy leaves (read-only views); the state can be fed straight back, and the
state ``step`` returned last is not packed again. Batched users (the simulator, the sweeps, tune) vmap
``plan_step`` itself; this module is for single calls.

Boundary checks (``ValueError`` naming the field): the depth image and the mask must have the camera's
shape; every small leaf must have the shape of ``init_state`` / of the observation contract
(``Observation``); values are cast to the compiled dtypes (float32, int32, bool).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from ariojax.params import CameraParams, PlannerParams, RobotParams
from ariojax.planner.step import init_state, plan_step
from ariojax.planner.types import Observation, empty_target, make_observation


@dataclasses.dataclass(frozen=True)
class Layout:
    """Where each leaf of a pytree lives in its packed form: one flat array per dtype.

    treedef: the tree's structure; names (n,) the leaves' paths ('att.s_att'); dtypes (g,) the groups'
    NumPy dtypes in packing order; slots (n,) (group, start, stop, shape) per leaf (None: skipped);
    sizes (g,) the length of each packed array; shapes (n,) the leaves' shapes (a skipped leaf's too:
    it is passed on its own, and checked).
    """
    treedef: Any
    names: tuple[str, ...]
    dtypes: tuple[np.dtype, ...]
    slots: tuple[tuple[int, int, int, tuple[int, ...]], ...]
    sizes: tuple[int, ...]
    shapes: tuple[tuple[int, ...], ...]


def _path_name(path) -> str:
    return ".".join(str(getattr(k, "name", getattr(k, "key", getattr(k, "idx", k)))) for k in path)


def layout_of(tree, skip: tuple[str, ...] = ()) -> Layout:
    """The Layout of a pytree of arrays (or ShapeDtypeStructs); groups in order of first appearance;
    the leaves named in ``skip`` get no slot (their slot entry is None)."""
    flat, treedef = jax.tree_util.tree_flatten_with_path(tree)
    dtypes: list[np.dtype] = []
    sizes: list[int] = []
    names, slots = [], []
    for path, leaf in flat:
        names.append(_path_name(path))
        if names[-1] in skip:
            slots.append(None)
            continue
        dt = np.dtype(leaf.dtype)
        if dt not in dtypes:
            dtypes.append(dt)
            sizes.append(0)
        g = dtypes.index(dt)
        shape = tuple(int(n) for n in np.shape(leaf))
        size = int(np.prod(shape, dtype=np.int64))
        slots.append((g, sizes[g], sizes[g] + size, shape))
        sizes[g] += size
    shapes = tuple(_shape(leaf) if slot is None else slot[3] for (_, leaf), slot in zip(flat, slots))
    return Layout(treedef, tuple(names), tuple(dtypes), tuple(slots), tuple(sizes), shapes)


def _shape(x) -> tuple[int, ...]:
    shape = getattr(x, "shape", None)          # arrays and NumPy scalars: an attribute, the fast path
    return np.shape(x) if shape is None else tuple(shape)


def pack_np(tree, layout: Layout, what: str = "tree") -> tuple[np.ndarray, ...]:
    """Host side: the tree's leaves (but ``skip``) cast into one array per dtype group; a leaf of the
    wrong shape is a ValueError naming it (``what.name``)."""
    try:
        leaves = layout.treedef.flatten_up_to(tree)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{what}: not of the structure {layout.treedef} ({e})") from None
    shapes = tuple([_shape(x) for x in leaves])
    if shapes != layout.shapes:
        for name, got, want in zip(layout.names, shapes, layout.shapes):
            if got != want:
                raise ValueError(f"{what}.{name}: expected shape {want}, got {got}")
    out = tuple(np.empty(n, dt) for n, dt in zip(layout.sizes, layout.dtypes))
    for leaf, slot in zip(leaves, layout.slots):
        if slot is not None:
            out[slot[0]][slot[1]:slot[2]] = np.ravel(leaf) if len(slot[3]) > 1 else leaf
    return out


def pack_jnp(tree, layout: Layout) -> tuple[jnp.ndarray, ...]:
    """Inside jit: the same packing (shapes as the layout's, checked at trace time)."""
    parts: list[list[jnp.ndarray]] = [[] for _ in layout.dtypes]
    for leaf, slot in zip(layout.treedef.flatten_up_to(tree), layout.slots):
        if slot is not None:
            parts[slot[0]].append(jnp.ravel(jnp.asarray(leaf, layout.dtypes[slot[0]])))
    return tuple(jnp.concatenate(p) if p else jnp.zeros(0, dt) for p, dt in zip(parts, layout.dtypes))


def unpack(arrays, layout: Layout, skipped=()):
    """The tree back from its packed arrays (NumPy: views, scalars for () leaves; inside jit: static
    slices); ``skipped``: the values of the ``skip`` leaves, in order."""
    extra = iter(skipped)
    leaves = []
    for slot in layout.slots:
        if slot is None:
            leaves.append(next(extra))
            continue
        g, a, b, shape = slot
        x = arrays[g]
        leaves.append(x[a] if not shape else x[a:b] if len(shape) == 1 else x[a:b].reshape(shape))
    return layout.treedef.unflatten(leaves)


_IMAGES = ("depth", "target.mask")   # observation leaves passed on their own, not packed


def _example_obs(camera: CameraParams) -> Observation:
    """An observation of the camera's shapes and the contract's dtypes (its values do not matter)."""
    return make_observation(jnp.zeros((camera.height, camera.width)), empty_target(camera), jnp.zeros(6), 0.0)


def single_step(params: PlannerParams, robot: RobotParams, camera: CameraParams) -> Callable:
    """``step(state, obs) -> (PlannerState, Command, StepInfo)``, NumPy leaves, the values of
    ``jax.jit(plan_step)(state, obs, params, robot, camera)``; compiled on its first call (``step.jitted``
    is the jitted packed function, ``step.jitted._cache_size()`` its compiled variants)."""
    state_layout = layout_of(init_state(robot))
    obs_layout = layout_of(_example_obs(camera), skip=_IMAGES)
    out_layout = layout_of(jax.eval_shape(
        lambda s, o: plan_step(s, o, params, robot, camera), init_state(robot), _example_obs(camera)))

    def packed(state_arrays, depth, mask, obs_arrays):
        obs = unpack(obs_arrays, obs_layout, (depth, mask))
        return pack_jnp(plan_step(unpack(state_arrays, state_layout), obs, params, robot, camera), out_layout)

    jitted = jax.jit(packed)
    cut = _state_cut(out_layout, state_layout)
    last: list = [(None, None)]   # (the state returned last, its packed arrays): one slot, swapped whole

    def step(state, obs: Observation):
        o_arrays = pack_np(obs, obs_layout, "obs")          # checks every shape, the images' too
        prev_state, prev_arrays = last[0]
        s_arrays = prev_arrays if state is prev_state else pack_np(state, state_layout, "state")
        depth, mask = np.asarray(obs.depth, np.float32), np.asarray(obs.target.mask, bool)
        host = tuple(np.asarray(a) for a in jitted(s_arrays, depth, mask, o_arrays))
        new_state, command, info = unpack(host, out_layout)
        last[0] = (new_state, tuple(host[g][:n] for g, n in cut) if cut is not None
                   else pack_np(new_state, state_layout, "state"))
        return new_state, command, info

    step.jitted = jitted
    return step


def _state_cut(out_layout: Layout, state_layout: Layout):
    """((output group, length) per state group) when the state's leaves lead the output's dtype groups
    in the state's own order and offsets (they do: the state is the first element of plan_step's
    result), so the returned state's packed arrays are prefixes of the outputs; else None."""
    n = len(state_layout.slots)
    same = all(out_layout.dtypes[o[0]] == state_layout.dtypes[s[0]] and o[1:] == s[1:]
               for o, s in zip(out_layout.slots[:n], state_layout.slots))
    if not same:
        return None
    return tuple((out_layout.dtypes.index(dt), size) for dt, size in zip(state_layout.dtypes, state_layout.sizes))
