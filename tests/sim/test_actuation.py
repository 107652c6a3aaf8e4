"""Command latency/hold and differential drive (ariojax/sim/actuation.py), hand-derived values."""

import jax.numpy as jnp
import numpy as np
import pytest

from ariojax.planner.control import wheel_speeds
from ariojax.planner.types import Command
from ariojax.robot import load_robot_params
from ariojax.sim.actuation import controls, empty_queue, executing, push, wheels_to_twist

ROBOT = load_robot_params()


def _cmd(rate, close=False, v=0.0, w=0.0):
    return Command(qdot=jnp.full(6, rate, jnp.float32), wheels=wheel_speeds(v, w, ROBOT),
                   v_base=jnp.zeros(2), gripper=jnp.asarray(close), mode=jnp.asarray(1))


def test_wheels_to_twist_inverts_the_planners_wheel_speeds():
    for v, w in [(0.2, 0.0), (0.0, 0.5), (0.1, -0.3)]:
        vv, ww = wheels_to_twist(wheel_speeds(v, w, ROBOT), ROBOT)
        assert float(vv) == pytest.approx(v, abs=1e-6) and float(ww) == pytest.approx(w, abs=1e-6)


def test_latency_hold_and_replacement():
    q = empty_queue(4)
    q = push(q, _cmd(0.1), 0.25, ROBOT)           # computed at t = 0, latency 0.25
    q = push(q, _cmd(0.2, close=True), 0.50, ROBOT)
    ex = lambda t: executing(q, t, 0.3)  # noqa: E731
    assert float(ex(0.2)[0][1]) == 0.0 and not bool(ex(0.2)[3])      # nothing started: still
    assert float(ex(0.3)[0][1]) == pytest.approx(0.1)                 # first command
    assert float(ex(0.52)[0][1]) == pytest.approx(0.2) and bool(ex(0.52)[3])   # replaced at its start
    assert float(ex(0.79)[0][1]) == pytest.approx(0.2)
    assert float(ex(0.81)[0][1]) == 0.0 and bool(ex(0.81)[3])         # expired: stop, gripper stays closed


def test_queue_wraps_around():
    q = empty_queue(2)
    for i in range(5):
        q = push(q, _cmd(float(i)), 0.25 * i, ROBOT)
    assert float(executing(q, 1.0, 0.3)[0][1]) == pytest.approx(4.0)
    assert float(executing(q, 0.8, 0.3)[0][1]) == pytest.approx(3.0)


def test_controls_drive_along_the_heading():
    chain = np.arange(6)
    ctrl = controls(jnp.arange(6.0), 0.2, 0.4, 0.04, np.pi / 2, 10, chain + 2, np.array([0, 1]), np.array([8, 9]))
    # ctrl layout here: [base x, base y, yaw, 5 arm, fingers]
    np.testing.assert_allclose(ctrl, [0.0, 0.2, 0.4, 1, 2, 3, 4, 5, 0.04, 0.04], atol=1e-6)
