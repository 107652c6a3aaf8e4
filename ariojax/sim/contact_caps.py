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
- geom pairs: a skipped pair had a bounding-sphere gap no smaller than every kept pair's. A pair whose
  spheres do not overlap (gap >= margin) cannot touch, so nothing active was skipped while at most k
  pairs of the group overlap. ``cap_check`` counts the overlapping pairs (with MJX's formula and the
  scene's own ``geom_rbound``) and flags a step where more than k do;
- contact points: the K kept contacts are the K least distances. If one of them is inactive, every
  dropped one is inactive too; the step is flagged when all K kept contacts are active.

A flag means "may differ", not "differs": the flagged episodes are the ones to rerun uncapped
(``Metrics.contact_cap_substeps``).
"""

from __future__ import annotations

from typing import Callable

import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco.mjx._src import collision_driver as _cd

OVERLAP_EPS = 1e-5   # m: a sphere gap below this counts as overlap (float32 rounding of the gap)


def _numeric(m: mujoco.MjModel, name: str) -> int:
    i = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_NUMERIC, name)
    return int(m.numeric_data[m.numeric_adr[i]]) if i >= 0 else -1


def capped_groups(m: mujoco.MjModel, k: int) -> list[np.ndarray]:
    """The (n, 2) geom-id arrays of the collision groups that max_geom_pairs k culls (MJX's grouping)."""
    out = []
    for key, pairs in _cd._geom_groups(m).items():
        if len(pairs) > k and not set(key.types) & _cd._GEOM_NO_BROADPHASE:
            out.append(np.asarray([(g1, g2) for g1, g2, _ in pairs], np.int32))
    return out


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

    def check(model, d):
        hit = jnp.asarray(False)
        for g in groups:
            gap = (jnp.linalg.norm(d.geom_xpos[g[:, 1]] - d.geom_xpos[g[:, 0]], axis=-1)
                   - (model.geom_rbound[g[:, 0]] + model.geom_rbound[g[:, 1]]))
            margin = model.geom_margin[g[:, 0]] + model.geom_margin[g[:, 1]]
            hit = hit | (jnp.sum(gap < margin + OVERLAP_EPS) > k)
        if point_cap:
            c = d._impl.contact
            hit = hit | jnp.all(c.dist < c.includemargin)
        return hit

    return check


def has_caps(m: mujoco.MjModel) -> bool:
    """Whether the model carries either MJX contact cap."""
    return _numeric(m, "max_geom_pairs") > -1 or _numeric(m, "max_contact_points") > -1
