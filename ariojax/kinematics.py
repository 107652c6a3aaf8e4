"""ARIO forward kinematics and the gripper Jacobian in JAX (pure functions over RobotParams).

Chain (RobotParams docstring): q = [base yaw, shoulder yaw, shoulder pitch, elbow pitch, wrist
pitch, wrist roll]; body i sits at ``body_pos[i]``/``body_quat[i]`` in body i-1 (body -1 = B0) and
turns by q_i about ``joint_axis[i]`` at its origin. The grip site E and the camera (OpenCV optical
frame: x right, y down, z forward) are fixed in the last body. Everything is expressed in B0.
Single-configuration functions; ``jax.vmap`` them over batches of q and/or RobotParams. The reach
check (:class:`ReachCheck`) bounds the points the arm can reach from its shoulder.
Every division and norm is guarded: no NaN in values or gradients (incl. rotations of angle 0, pi);
the rotation helpers (``quat_to_mat``, ``so3_exp``, ``so3_log``) are those of :mod:`ariojax.jmath`.
"""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp

from ariojax.jmath import quat_to_mat, safe_norm, so3_exp, so3_log, sumsq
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


# ----------------------------------------------------------------------------- reach

@pytree_dataclass
class ReachCheck:
    """Inputs of the reach test: p_cam (3,), r_cam (3, 3) camera pose in B0 (camera -> B0);
    shoulder (3,) shoulder position in B0; reach () metres."""

    p_cam: Any
    r_cam: Any
    shoulder: Any
    reach: Any


def arm_reach(robot: RobotParams) -> jnp.ndarray:
    """Reach () = sum of the link lengths past the shoulder: sum |body_pos[3:]| + |grip_pos|.

    The shoulder is ``arm_mount``, the shoulder-pitch body's origin (body 2; ``ariojax.robot``), so
    the links are the offsets of bodies 3..5 and of the grip site: by the triangle inequality an
    upper bound on the shoulder-to-gripper distance over all q (reached with the links aligned;
    ARIO at q = 0: 0.67 m). Vmappable over robots.
    """
    links = safe_norm(jnp.asarray(robot.body_pos)[..., 3:, :])
    return jnp.sum(links, axis=-1) + safe_norm(jnp.asarray(robot.grip_pos))


def shoulder_position(base_yaw, robot: RobotParams) -> jnp.ndarray:
    """Shoulder in B0 (3,): ``arm_mount`` turned by the base yaw about B0's z axis."""
    c, s = jnp.cos(base_yaw), jnp.sin(base_yaw)
    m = jnp.asarray(robot.arm_mount)
    return jnp.stack([c * m[0] - s * m[1], s * m[0] + c * m[1], m[2]])


def make_reach_check(p_cam, r_cam, q, robot: RobotParams, reach=None) -> ReachCheck:
    """ReachCheck from a camera pose in B0 (p_cam (3,), r_cam (3, 3)), q (6,) and the robot."""
    reach = arm_reach(robot) if reach is None else reach
    return ReachCheck(p_cam=jnp.asarray(p_cam, jnp.float32), r_cam=jnp.asarray(r_cam, jnp.float32),
                      shoulder=shoulder_position(jnp.asarray(q)[0], robot).astype(jnp.float32),
                      reach=jnp.asarray(reach, jnp.float32))


def reach_check_at(q, robot: RobotParams, reach=None) -> ReachCheck:
    """ReachCheck at joint positions q (6,): the camera pose from :func:`forward_kinematics`."""
    kin = forward_kinematics(jnp.asarray(q, jnp.float32), robot)
    return make_reach_check(kin.p_cam, kin.r_cam, q, robot, reach)


def in_reach(p_c, check: ReachCheck) -> jnp.ndarray:
    """() bool: |p_B0 - shoulder| <= reach for a camera-frame point p_c (3,), p_B0 = p_cam + r_cam p_c."""
    p_b = check.p_cam + check.r_cam @ p_c
    return sumsq(p_b - check.shoulder) <= check.reach ** 2
