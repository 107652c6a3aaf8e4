"""Shared planner-test fixtures."""

import jax
import numpy as np
import pytest

from ariojax.reference.step import forward_kinematics
from ariojax.robot import load_robot_params


@pytest.fixture(scope="session")
def home():
    """(RobotParams as NumPy, the reference kinematics at the home pose)."""
    robot = jax.tree.map(np.asarray, load_robot_params())
    return robot, forward_kinematics(robot.q_home, robot)
