"""Session-wide compiled rollouts for the sim tests (MJX on CPU compiles slowly: compile once).

One world (capsule target, two box obstacle slots, a table), one camera (40x30) and one
RolloutConfig (2.5 s) serve every rollout test: ``rollout_one`` = jit(rollout), ``rollout_batch`` =
jit(vmap(rollout)) over scenes and keys.
"""

import jax
import pytest

from ariojax.robot import load_camera_params
from ariojax.sim.rollout import RolloutConfig, make_rollout
from ariojax.sim.scene import build_world

from sim_setup import HEIGHT, HORIZON_S, SPEC, WIDTH


@pytest.fixture(scope="session")
def sim_world():
    return build_world(SPEC)


@pytest.fixture(scope="session")
def sim_camera():
    return load_camera_params(width=WIDTH, height=HEIGHT, color_scale=1.0)


@pytest.fixture(scope="session")
def sim_config():
    return RolloutConfig(horizon_s=HORIZON_S)


@pytest.fixture(scope="session")
def rollout_fn(sim_world, sim_camera, sim_config):
    return make_rollout(sim_world, sim_camera, sim_config)


@pytest.fixture(scope="session")
def rollout_one(rollout_fn):
    return jax.jit(rollout_fn)


@pytest.fixture(scope="session")
def rollout_batch(rollout_fn):
    return jax.jit(jax.vmap(rollout_fn, in_axes=(0, None, 0)))
