"""The shared small math of the NumPy code (float64): quaternions, rotations, clipping (one copy each).

Used by the NumPy references (``ariojax.reference``: the planner's test oracles, which must not import
the JAX code) and by the host side (``ariojax.robot``'s model loader, the simulator's host helpers).
Plain NumPy, no JAX; the JAX counterparts are in :mod:`ariojax.jmath`, written apart, so the references
check the JAX code against an independent implementation.

Conventions as in :mod:`ariojax.jmath`: quaternions wxyz, Hamilton product; rotation vectors
w = angle * unit axis, angle in [0, pi]; matrices rotate column vectors (body -> parent frame).
"""

from __future__ import annotations

import math

import numpy as np


def clip_norm(v, limit) -> np.ndarray:
    """v shortened to norm ``limit`` if longer (direction kept); a new array."""
    v = np.asarray(v, np.float64)
    n = np.linalg.norm(v)
    return v * (limit / n) if n > limit else v.copy()


# ----------------------------------------------------------------------------- quaternions (wxyz)

def quat_mul(a, b) -> np.ndarray:
    """Hamilton product a * b."""
    aw, ax, ay, az = np.asarray(a, np.float64)
    bw, bx, by, bz = np.asarray(b, np.float64)
    return np.array([aw * bw - ax * bx - ay * by - az * bz,
                     aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw])


def quat_to_mat(q) -> np.ndarray:
    """wxyz quaternion (normalised first) -> rotation matrix."""
    w, x, y, z = np.asarray(q, np.float64) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def quat_from_rotvec(w) -> np.ndarray:
    """Unit quaternion [w, x, y, z] of a rotation vector (3,)."""
    w = np.asarray(w, dtype=np.float64)
    angle = np.linalg.norm(w)
    if angle < 1e-12:
        return np.concatenate([[1.0], 0.5 * w])
    return np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * w / angle])


def rotvec_from_quat(q) -> np.ndarray:
    """Rotation vector (3,) of a unit quaternion, angle in [0, pi]."""
    q = np.asarray(q, dtype=np.float64)
    if q[0] < 0:
        q = -q
    s = np.linalg.norm(q[1:])
    if s < 1e-12:
        return 2.0 * q[1:] / q[0]
    return 2.0 * np.arctan2(s, q[0]) * q[1:] / s


def rpy_to_quat(rpy) -> np.ndarray:
    """wxyz quaternion of R = Rz(yaw) Ry(pitch) Rx(roll) (fixed axes x, y, z)."""
    r, p, y = (0.5 * float(a) for a in rpy)
    qx = np.array([math.cos(r), math.sin(r), 0.0, 0.0])
    qy = np.array([math.cos(p), 0.0, math.sin(p), 0.0])
    qz = np.array([math.cos(y), 0.0, 0.0, math.sin(y)])
    return quat_mul(qz, quat_mul(qy, qx))


# ----------------------------------------------------------------------------- rotation matrices

def axis_angle(axis, angle: float) -> np.ndarray:
    """Rotation by ``angle`` about unit ``axis`` (Rodrigues)."""
    a = np.asarray(axis, np.float64) / np.linalg.norm(axis)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def mat_from_rotvec(w) -> np.ndarray:
    """Rotation vector (3,) -> rotation matrix."""
    w = np.asarray(w, np.float64)
    angle = float(np.linalg.norm(w))
    return np.eye(3) if angle < 1e-15 else axis_angle(w / angle, angle)


def rotvec_from_mat(r) -> np.ndarray:
    """Rotation matrix -> rotation vector (angle in [0, pi])."""
    r = np.asarray(r, np.float64)
    cos = np.clip((np.trace(r) - 1) / 2, -1.0, 1.0)
    angle = np.arccos(cos)
    vee = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]]) / 2
    if angle < 1e-6:
        return vee
    if np.pi - angle < 1e-4:
        m = (r + np.eye(3)) / 2
        k = int(np.argmax(np.diag(m)))
        axis = m[:, k] / np.sqrt(max(m[k, k], 1e-12))
        axis = axis / np.linalg.norm(axis)
        if np.dot(axis, vee) < 0:
            axis = -axis
        return angle * axis
    return angle * vee / np.sin(angle)


def rotation_error(r_goal, r_now) -> np.ndarray:
    """Rotation vector (3,) of R_goal R_now^T: the B0 rotation from R_now to R_goal."""
    return rotvec_from_mat(np.asarray(r_goal, np.float64) @ np.asarray(r_now, np.float64).T)
