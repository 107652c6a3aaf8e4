"""ARIO forward kinematics and the gripper Jacobian in JAX (pure functions over RobotParams).

Chain (RobotParams docstring): q = [base yaw, shoulder yaw, shoulder pitch, elbow pitch, wrist
pitch, wrist roll]; body i sits at ``body_pos[i]``/``body_quat[i]`` in body i-1 (body -1 = B0) and
turns by q_i about ``joint_axis[i]`` at its origin. The grip site E and the camera (OpenCV optical
frame: x right, y down, z forward) are fixed in the last body. Everything is expressed in B0.
Single-configuration functions; ``jax.vmap`` them over batches of q and/or RobotParams.
Every division and norm is guarded: no NaN in values or gradients (incl. rotations of angle 0, pi).
"""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp

from ariojax.params import RobotParams, pytree_dataclass

_SMALL_ANGLE2 = 1e-6   # theta^2 below which so3_exp uses its Taylor series
_SMALL_SIN2 = 1e-8     # sin^2(theta) below which so3_log (theta < pi/2 branch) uses its series
_NEAR_PI_COS = -0.7    # cos(theta) below which so3_log takes the axis from the symmetric part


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


def hat(w) -> jnp.ndarray:
    """Skew matrix [w]_x (3, 3) of w (3,), so that hat(w) @ v = w x v."""
    w = jnp.asarray(w)
    z = jnp.zeros_like(w[0])
    return jnp.stack([jnp.stack([z, -w[2], w[1]]),
                      jnp.stack([w[2], z, -w[0]]),
                      jnp.stack([-w[1], w[0], z])])


def so3_exp(w) -> jnp.ndarray:
    """Rotation matrix (3, 3) of the rotation vector w (3,) (Rodrigues; series near 0)."""
    w = jnp.asarray(w)
    th2 = jnp.sum(w * w)
    small = th2 < _SMALL_ANGLE2
    th = jnp.sqrt(jnp.where(small, 1.0, th2))
    a = jnp.where(small, 1.0 - th2 / 6.0, jnp.sin(th) / th)            # sin(th)/th
    half = 0.5 * th
    b = jnp.where(small, 0.5 - th2 / 24.0, 0.5 * (jnp.sin(half) / half) ** 2)  # (1-cos th)/th^2
    k = hat(w)
    return jnp.eye(3, dtype=w.dtype) + a * k + b * (k @ k)


def so3_log(r) -> jnp.ndarray:
    """Rotation vector (3,) of the rotation matrix r (3, 3), angle in [0, pi] (stable at 0 and pi)."""
    r = jnp.asarray(r)
    v = 0.5 * jnp.stack([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])  # sin(th) a
    c = jnp.clip(0.5 * (jnp.trace(r) - 1.0), -1.0, 1.0)                               # cos(th)
    s2 = jnp.sum(v * v)
    pos = s2 > 0
    s = jnp.where(pos, jnp.sqrt(jnp.where(pos, s2, 1.0)), 0.0)
    th = jnp.arctan2(s, c)
    # regular branch: w = th / sin(th) * v (series 1 + s^2/6 for small angles)
    small = s2 < _SMALL_SIN2
    w_reg = jnp.where(small, 1.0 + s2 / 6.0, th / jnp.where(small, 1.0, s)) * v
    # near pi: (R + R^T)/2 - cos(th) I = (1 - cos th) a a^T; take its largest column
    b = 0.5 * (r + r.T) - c * jnp.eye(3, dtype=r.dtype)
    d = jnp.diagonal(b)
    k = jnp.argmax(d)
    col = b[:, k]
    den = (1.0 - c) * d[k]
    a = col / jnp.sqrt(jnp.where(den > 0, den, 1.0))
    na2 = jnp.sum(a * a)
    a = a / jnp.sqrt(jnp.where(na2 > 0, na2, 1.0))
    a = jnp.where(jnp.dot(a, v) < 0, -a, a)
    w_pi = th * a
    return jnp.where(c < _NEAR_PI_COS, w_pi, w_reg)


def quat_to_mat(quat) -> jnp.ndarray:
    """Rotation matrix (3, 3) of a wxyz quaternion (4,) (normalised; zero gives the identity)."""
    quat = jnp.asarray(quat)
    n2 = jnp.sum(quat * quat)
    ok = n2 > 0
    q = jnp.where(ok, quat / jnp.sqrt(jnp.where(ok, n2, 1.0)),
                  jnp.array([1.0, 0.0, 0.0, 0.0], quat.dtype))
    w, x, y, z = q[0], q[1], q[2], q[3]
    return jnp.stack([
        jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)]),
        jnp.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)]),
        jnp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)])])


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
