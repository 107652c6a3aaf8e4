"""ARIO forward kinematics and the gripper Jacobian in JAX (pure functions over RobotParams).

Chain (RobotParams docstring): q = [base yaw, shoulder yaw, shoulder pitch, elbow pitch, wrist
pitch, wrist roll]; body i sits at ``body_pos[i]``/``body_quat[i]`` in body i-1 (body -1 = B0) and
turns by q_i about ``joint_axis[i]`` at its origin. The grip site E and the camera (OpenCV optical
frame: x right, y down, z forward) are fixed in the last body. Everything is expressed in B0.
Single-configuration functions; ``jax.vmap`` them over batches of q and/or RobotParams.
Every division and norm is guarded: no NaN in values or gradients (incl. rotations of angle 0, pi);
the rotation helpers (``quat_to_mat``, ``so3_exp``, ``so3_log``) are those of :mod:`ariojax.jmath`.
"""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp

from ariojax.jmath import quat_to_mat, so3_exp, so3_log
from ariojax.params import RobotParams, pytree_dataclass


@pytree_dataclass
class Kinematics:
    """Gripper and camera poses in B0: p_grip (3,), r_grip (3, 3), p_cam (3,), r_cam (3, 3); p_joints (6, 3)
    the joint origins (``joint_frames``).

    ``r_cam`` is R_wrist: it rotates camera optical-frame vectors into B0.
    """

    p_grip: Any
    r_grip: Any
    p_cam: Any
    r_cam: Any
    p_joints: Any = None


def joint_frames(q, robot: RobotParams):
    """Joint origins p_j (6, 3) and axes z_j (6, 3) in B0, and the last body's pose (p (3,), R (3, 3))."""
    q = jnp.asarray(q)
    p = jnp.zeros(3, q.dtype)
    rot = jnp.eye(3, dtype=q.dtype)
    ps, zs = [], []
    for i in range(robot.body_pos.shape[0]):
        p = p + rot @ robot.body_pos[i]
        rot = rot @ quat_to_mat(robot.body_quat[i])
        ps.append(p)
        zs.append(rot @ robot.joint_axis[i])
        rot = rot @ so3_exp(robot.joint_axis[i] * q[i])
    return jnp.stack(ps), jnp.stack(zs), p, rot


def forward_kinematics(q, robot: RobotParams) -> Kinematics:
    """Gripper-centre E and optical camera poses in B0 for q (6,)."""
    ps, _, p, rot = joint_frames(q, robot)
    return Kinematics(p_grip=p + rot @ robot.grip_pos, r_grip=rot @ quat_to_mat(robot.grip_quat),
                      p_cam=p + rot @ robot.cam_pos, r_cam=rot @ quat_to_mat(robot.cam_quat), p_joints=ps)


def gripper_pose(q, robot: RobotParams) -> jnp.ndarray:
    """E_R = [p_grip (3,), so3_log(r_grip) (3,)] in B0, (6,)."""
    k = forward_kinematics(q, robot)
    return jnp.concatenate([k.p_grip, so3_log(k.r_grip)])


def jacobian(q, robot: RobotParams) -> jnp.ndarray:
    """Geometric Jacobian (6, 6) of E in B0 (eq 11's J): rows [v (3); omega (3)], columns q.

    Revolute joint j with axis z_j through p_j: v column z_j x (p_E - p_j), omega column z_j.
    """
    ps, zs, p, rot = joint_frames(q, robot)
    p_e = p + rot @ robot.grip_pos
    lin = jnp.cross(zs, p_e[None, :] - ps)
    return jnp.concatenate([lin.T, zs.T], axis=0)


def manipulability(jac) -> jnp.ndarray:
    """Yoshikawa's measure sqrt(det(J J^T)) () (0 at singularities, finite gradient)."""
    jac = jnp.asarray(jac)
    det = jnp.linalg.det(jac @ jac.T)
    ok = det > 0
    return jnp.where(ok, jnp.sqrt(jnp.where(ok, det, 1.0)), 0.0)
