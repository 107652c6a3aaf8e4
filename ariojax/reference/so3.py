"""Rotation helpers of the NumPy references (float64): quaternions, Rodrigues, the rotation vector."""

from __future__ import annotations

import numpy as np


def quat_to_mat(q) -> np.ndarray:
    """wxyz unit quaternion -> rotation matrix."""
    w, x, y, z = np.asarray(q, np.float64) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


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
