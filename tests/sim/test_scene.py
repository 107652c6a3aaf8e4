"""The scene model: SceneSpec checks and the optional MJX contact caps (max_geom_pairs, max_contact_points);
what the caps keep and the check of what they drop: tests/sim/test_contact_caps.py."""

import jax
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from ariojax.sim.scene import SceneSpec, build_world


@pytest.mark.parametrize("field", ["max_geom_pairs", "max_contact_points"])
@pytest.mark.parametrize("bad", [-1, 1.5, True, "8"])
def test_contact_caps_must_be_non_negative_integers(field, bad):
    with pytest.raises(ValueError, match=f"SceneSpec.{field}"):
        SceneSpec(**{field: bad})


def test_contact_caps_become_the_numerics_mjx_reads():
    from mujoco.mjx._src import collision_driver

    full, capped = build_world(SceneSpec()), build_world(SceneSpec(max_geom_pairs=3, max_contact_points=16))
    for name, value in (("max_geom_pairs", 3.0), ("max_contact_points", 16.0)):
        i = mujoco.mj_name2id(capped.mj_model, mujoco.mjtObj.mjOBJ_NUMERIC, name)
        assert i >= 0 and capped.mj_model.numeric_data[capped.mj_model.numeric_adr[i]] == value
        assert mujoco.mj_name2id(full.mj_model, mujoco.mjtObj.mjOBJ_NUMERIC, name) == -1
    # MJX sizes the contact arrays from them: 16 solver rows' worth of contacts instead of every candidate's
    assert len(collision_driver.make_condim(capped.mj_model)) == 16 == capped.data0._impl.contact.dist.shape[0]
    assert full.data0._impl.contact.dist.shape[0] > 16
