"""Folding physics substeps into the episode metrics (ariojax.sim.metrics.update_substep)."""

import jax.numpy as jnp
import numpy as np

from ariojax.planner.types import NO_OBSTACLE_DIST
from ariojax.sim import metrics as mt

NO = jnp.asarray(False)


def _fold(steps):
    m = mt.initial_metrics()
    for t, (contacts, c_e, c_g, cap) in enumerate(steps, start=1):
        m = mt.update_substep(m, 0.01 * t, jnp.array([0.003, 0.004, 0.0]), contacts, c_e, c_g, NO, NO, cap)
    return mt.metrics_to_dict(m)


def test_substeps_fold_contacts_clearances_path_and_cap_flags():
    free = (NO, NO, NO)
    steps = [(free, 0.30, 0.25, False), ((NO, jnp.asarray(True), NO), 0.10, -0.01, True),
             (free, 0.20, 0.15, True), ((NO, NO, jnp.asarray(True)), 0.40, 0.35, False)]
    m = _fold(steps)
    assert m["robot_contact"] and m["table_contact"] and not m["gripper_contact"]
    assert m["t_first_contact"] == np.float32(0.02)   # the table is not an obstacle: first hit is step 2
    assert np.isclose(m["min_clearance"], 0.10) and np.isclose(m["min_gripper_clearance"], -0.01)
    assert np.isclose(m["path_length"], 4 * 0.005)
    assert m["contact_cap_substeps"] == 2


def test_without_cap_flags_nothing_is_counted():
    m = _fold([((NO, NO, NO), NO_OBSTACLE_DIST, NO_OBSTACLE_DIST, False)] * 3)
    assert m["contact_cap_substeps"] == 0 and not m["robot_contact"] and m["t_first_contact"] == -1.0
    assert m["min_clearance"] == NO_OBSTACLE_DIST
