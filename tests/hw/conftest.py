"""Shared fixtures of the hw loop tests: one robot, one world per scenario, one camera (80x60 depth,
160x120 colour), so plan_step compiles once per test session."""

from pathlib import Path

import pytest

from ariojax.robot import load_camera_params, load_robot_params

REPO = Path(__file__).resolve().parents[2]
W, H = 80, 60


@pytest.fixture(scope="session")
def robot():
    return load_robot_params()


@pytest.fixture(scope="session")
def camera():
    return load_camera_params(width=W, height=H)


@pytest.fixture(scope="session")
def static_scenario(robot):
    from ariojax.hw.session import load_robot_scenario
    return load_robot_scenario(REPO / "scenarios" / "static_target.toml", robot, seed=0)


@pytest.fixture(scope="session")
def moving_scenario(robot):
    from ariojax.hw.session import load_robot_scenario
    return load_robot_scenario(REPO / "scenarios" / "moving_target.toml", robot, seed=0)


@pytest.fixture(scope="session")
def static_world(static_scenario):
    from ariojax.sim.scene import build_world
    return build_world(static_scenario.spec)


@pytest.fixture(scope="session")
def moving_world(moving_scenario):
    from ariojax.sim.scene import build_world
    return build_world(moving_scenario.spec)
