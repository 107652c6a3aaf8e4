"""Did an MJX contact cap drop an active contact? (the check that makes the caps safe to use)

MJX offers two caps, both read from custom numerics of the model (``SceneSpec.max_geom_pairs``,
``SceneSpec.max_contact_points``):
- ``max_geom_pairs`` k: for each collision-function group (geom-type pair) with more than k candidate
  pairs, the broad phase keeps the k pairs nearest by bounding sphere and skips the rest;
- ``max_contact_points`` K: after the narrow phase, each condim group keeps its K contacts of least
  distance, so the constraint solver carries K rows instead of one per candidate contact.

A contact is active when ``dist < includemargin`` (MJX's constraint rows: ``pos = dist - includemargin
< 0``); an inactive contact's rows are exactly zero, so dropping it leaves the physics unchanged but for
the order of floating-point sums. So a capped step equals the uncapped one whenever no cap dropped an
active contact, and that can be checked after the step from what the step itself used:
- geom pairs: a pair can touch only if the world-axis boxes around its geoms overlap (its AABBs,
  with the contact margin), so nothing active was skipped while every such pair is among the k that
  MJX kept. ``cap_check`` ranks the group's pairs by MJX's bounding-sphere gap (the same formula, the
  scene's own ``geom_rbound``) and flags a step where an AABB-overlapping pair is not surely among the
  k nearest (ranks within GAP_EPS of the k-th count as not sure);
- contact points: the K kept contacts are the K least distances. If one of them is inactive, every
  dropped one is inactive too; the step is flagged when all K kept contacts are active.

A flag means "may differ", not "differs": the flagged episodes are the ones to rerun uncapped
(``Metrics.contact_cap_substeps``).
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco.mjx._src import collision_driver as _cd

GAP_EPS = 1e-5   # m: bounding-sphere gaps closer than this to the k-th one may rank either way


def _numeric(m: mujoco.MjModel, name: str) -> int:
    i = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_NUMERIC, name)
    return int(m.numeric_data[m.numeric_adr[i]]) if i >= 0 else -1


def capped_groups(m: mujoco.MjModel, k: int) -> list[tuple[tuple[int, int], np.ndarray]]:
    """((type1, type2), (n, 2) geom ids) of each collision group that max_geom_pairs k culls (MJX's
    grouping: one geom-type pair a group)."""
    out = []
    for key, pairs in _cd._geom_groups(m).items():
        if len(pairs) > k and not set(key.types) & _cd._GEOM_NO_BROADPHASE:
            out.append(((int(key.types[0]), int(key.types[1])),
                        np.asarray([(g1, g2) for g1, g2, _ in pairs], np.int32)))
    return out


def aabb_half(geom_type: int, size, xmat) -> jnp.ndarray:
    """World-axis half extents (..., 3) of box / capsule / sphere geoms: size (..., 3), xmat (..., 3, 3)."""
    if geom_type == mujoco.mjtGeom.mjGEOM_BOX:
        return jnp.einsum("...ij,...j->...i", jnp.abs(xmat), size)
    if geom_type == mujoco.mjtGeom.mjGEOM_CAPSULE:
        return jnp.abs(xmat[..., :, 2]) * size[..., 1:2] + size[..., 0:1]
    if geom_type == mujoco.mjtGeom.mjGEOM_SPHERE:
        return jnp.broadcast_to(size[..., 0:1], size.shape)
    raise ValueError(f"cap_check: no bounding box for geom type {geom_type} (box, capsule, sphere only)")


def cap_check(m: mujoco.MjModel) -> Callable:
    """``check(model, d) -> () bool`` for a model with contact caps: True when a cap of the step that
    produced ``d`` may have dropped an active contact (module docstring). ``model``: the (per-scene)
    MJX model the step ran with; ``d``: the Data that step returned (its kinematics and contacts are
    the ones the step's collision used). Without caps the check is the constant False."""
    k = _numeric(m, "max_geom_pairs")
    kcp = _numeric(m, "max_contact_points")
    groups = capped_groups(m, k) if k > -1 else []
    condims = np.unique(_cd.make_condim(m)) if kcp > -1 else np.zeros(0, int)
    if len(condims) > 1:
        raise ValueError("cap_check: max_contact_points with more than one contact condim is not supported "
                         f"(the model's condims: {condims.tolist()})")
    # the point cap acts only when the contacts left after the pair cap outnumber it
    n_pre = 0
    for key, pairs in _cd._geom_groups(m).items():
        n = len(pairs) if k < 0 or set(key.types) & _cd._GEOM_NO_BROADPHASE else min(len(pairs), k)
        n_pre += n * _cd._COLLISION_FUNC[key.types].ncon
    point_cap = -1 < kcp < n_pre

    for (t1, t2), _ in groups:   # fail at build time, not inside jit
        aabb_half(t1, jnp.zeros(3), jnp.eye(3)), aabb_half(t2, jnp.zeros(3), jnp.eye(3))

    def check(model, d):
        hit = jnp.asarray(False)
        for (t1, t2), g in groups:
            a, b = g[:, 0], g[:, 1]
            delta = d.geom_xpos[b] - d.geom_xpos[a]
            gap = jnp.linalg.norm(delta, axis=-1) - (model.geom_rbound[a] + model.geom_rbound[b])
            margin = model.geom_margin[a] + model.geom_margin[b]
            reach = (aabb_half(t1, model.geom_size[a], d.geom_xmat[a])
                     + aabb_half(t2, model.geom_size[b], d.geom_xmat[b]) + margin[:, None] + GAP_EPS)
            can_touch = jnp.all(jnp.abs(delta) <= reach, axis=-1)
            smallest = -jax.lax.top_k(-gap, k + 1)[0]          # the k+1 least gaps, ascending
            kth, next_ = smallest[k - 1], smallest[k]
            kept = (gap < kth - GAP_EPS) | ((gap <= kth + GAP_EPS) & (next_ - kth > 3 * GAP_EPS))
            hit = hit | jnp.any(can_touch & ~kept)
        if point_cap:
            c = d._impl.contact
            hit = hit | jnp.all(c.dist < c.includemargin)
        return hit

    return check


def has_caps(m: mujoco.MjModel) -> bool:
    """Whether the model carries either MJX contact cap."""
    return _numeric(m, "max_geom_pairs") > -1 or _numeric(m, "max_contact_points") > -1
