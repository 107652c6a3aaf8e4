"""From planner commands to actuator controls: latency, execution window, differential drive.

Timing (the paper: re-plan about every 0.25 s, execute each motion about every 0.3 s, after the
latency alpha). A command computed at planner tick t_i is queued with start time t_i + latency and
is executed (held constant) on [start, start + dt_exec). At any instant the executing command is the
most recent one whose start has passed; once its window has expired and no newer one has started,
the joints and wheels stop (zero velocity). Whenever dt_exec > dt_plan (the defaults: 0.1 s and
0.12 s; the paper's reading: 0.25 s and 0.3 s) a new command arrives before the old one expires, so
each command is in fact executed for dt_plan and then replaced. The gripper keeps the state of the most recent started command (open before the first).

Actuators (``scenarios/ario.xml``): velocity servos track the rates and the base; the base turns the
wheel speeds into forward speed v = r (left + right) / 2 and yaw rate w = r (right - left) / b
(differential drive), driven as v_base_x = v cos(yaw), v_base_y = v sin(yaw) along the current
heading and v_base_yaw = w, so the base stays non-holonomic. The servos' ctrlrange clips to the
model's speed limits. Finger position servos: open = the jaws' full opening, closed = 0 (or the
attached target's half width).
"""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp

from ariojax.params import RobotParams, pytree_dataclass
from ariojax.planner.types import Command


@pytree_dataclass
class CommandQueue:
    """Pending and executing commands, a ring of Q slots.

    qdot (Q, 6) [base yaw, 5 arm] rad/s; v (Q,) forward speed m/s; w (Q,) yaw rate rad/s; close (Q,)
    bool gripper; t_start (Q,) s; valid (Q,) bool; head () int32 (next slot to write).
    """

    qdot: Any
    v: Any
    w: Any
    close: Any
    t_start: Any
    valid: Any
    head: Any


def empty_queue(n_slots: int) -> CommandQueue:
    """A queue of ``n_slots`` invalid slots."""
    z = jnp.zeros(n_slots, jnp.float32)
    return CommandQueue(qdot=jnp.zeros((n_slots, 6), jnp.float32), v=z, w=z, close=jnp.zeros(n_slots, bool),
                        t_start=z, valid=jnp.zeros(n_slots, bool), head=jnp.asarray(0, jnp.int32))


def wheels_to_twist(wheels, robot: RobotParams) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Differential drive inverse: (left, right) rad/s -> (v m/s, w rad/s)."""
    r = robot.wheel_radius
    b = jnp.maximum(robot.track, 1e-6)
    return 0.5 * r * (wheels[0] + wheels[1]), r * (wheels[1] - wheels[0]) / b


def push(queue: CommandQueue, cmd: Command, t_start, robot: RobotParams) -> CommandQueue:
    """Queue ``cmd`` to start at ``t_start`` (overwrites the oldest slot)."""
    v, w = wheels_to_twist(jnp.asarray(cmd.wheels, jnp.float32), robot)
    i = queue.head
    n = queue.valid.shape[0]
    return CommandQueue(qdot=queue.qdot.at[i].set(jnp.asarray(cmd.qdot, jnp.float32)), v=queue.v.at[i].set(v),
                        w=queue.w.at[i].set(w), close=queue.close.at[i].set(jnp.asarray(cmd.gripper, bool)),
                        t_start=queue.t_start.at[i].set(t_start), valid=queue.valid.at[i].set(True),
                        head=(i + 1) % n)


def executing(queue: CommandQueue, t, dt_exec) -> tuple[jnp.ndarray, jnp.ndarray, jnp.ndarray, jnp.ndarray]:
    """(qdot (6,), v (), w (), close ()) executed at time t (module docstring)."""
    started = queue.valid & (queue.t_start <= t)
    key = jnp.where(started, queue.t_start, -jnp.inf)
    i = jnp.argmax(key)
    any_started = jnp.any(started)
    moving = any_started & (t < queue.t_start[i] + dt_exec)
    gate = moving.astype(jnp.float32)
    return queue.qdot[i] * gate, queue.v[i] * gate, queue.w[i] * gate, any_started & queue.close[i]


def controls(qdot, v, w, finger_target, yaw, n_ctrl: int, chain_act, base_xy_act, finger_act) -> jnp.ndarray:
    """The ctrl vector (n_ctrl,): base x/y along the heading, base yaw = w, arm rates, finger positions."""
    ctrl = jnp.zeros(n_ctrl, jnp.float32)
    ctrl = ctrl.at[base_xy_act].set(jnp.stack([v * jnp.cos(yaw), v * jnp.sin(yaw)]))
    ctrl = ctrl.at[chain_act[0]].set(w)
    ctrl = ctrl.at[chain_act[1:]].set(qdot[1:])
    return ctrl.at[finger_act].set(finger_target)
