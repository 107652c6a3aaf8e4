"""Geometric grasping: the gripper's grasp region and the target's pose relative to the gripper.

The target is a contact-free mocap body, so grasping is decided geometrically; the attach / hold /
release rules that use this test every physics substep are ``ariojax.sim.step``'s.

Grasp region. In the frame of the gripper body G (the wrist-roll link carrying the jaws; jaw axis =
G's y, the fingers' slide axis), the jaws span x in [x_lo, x_hi] and z in [z_lo, z_hi] (the
fingers' extent, read from the model's finger geoms) and close along y from the current opening o
(each finger's qpos: the inner face's offset from the centre line, 0 = closed). The target is *in the
grasp region* when
  1. it intersects the pinch rectangle {x in [x_lo, x_hi], y = 0, z in [z_lo, z_hi]} (its signed distance
     is <= 0 at one of PINCH_NX x PINCH_NZ sample points of that rectangle), and
  2. its centre lies between the jaws: |c_y| <= o, and
  3. it fits between them: its half extent along the jaw axis (support function) <= o + FIT_TOL.
A gripper that has closed past the target's width without attaching must therefore reopen first.
Once attached, the target's pose relative to G (``relative_pose``) is kept and it follows G rigidly
(``carried_pose``).
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import mujoco
import numpy as np

from ariojax.jmath import quat_conj, quat_mul
from ariojax.sim.geometry import sdf_world, support_halfwidth

PINCH_NX = 8
PINCH_NZ = 3
FIT_TOL = 1e-3  # m


@dataclasses.dataclass(frozen=True, eq=False)
class GraspRegion:
    """Host constants of the jaws in the gripper body frame: x_lo, x_hi, z_lo, z_hi (m), open_max (m),
    pinch (P, 3) sample points of the pinch rectangle."""

    x_lo: float
    x_hi: float
    z_lo: float
    z_hi: float
    open_max: float
    pinch: np.ndarray


def grasp_region(mj_model: mujoco.MjModel, grip_body: int, finger_geoms, finger_qpos) -> GraspRegion:
    """Read the jaws' extent from the finger geoms at the closed configuration (host)."""
    m = mj_model
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    rg, pg = d.xmat[grip_body].reshape(3, 3), d.xpos[grip_body]
    corners = []
    for g in finger_geoms:
        half = m.geom_size[g] if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX else np.full(3, m.geom_rbound[g])
        signs = np.stack(np.meshgrid([-1, 1], [-1, 1], [-1, 1], indexing="ij"), -1).reshape(-1, 3)
        local = signs * half
        world = d.geom_xpos[g] + local @ d.geom_xmat[g].reshape(3, 3).T
        corners.append((world - pg) @ rg)
    c = np.concatenate(corners)
    x_lo, x_hi = float(c[:, 0].min()), float(c[:, 0].max())
    z_lo, z_hi = float(c[:, 2].min()), float(c[:, 2].max())
    jnt = [int(np.flatnonzero(m.jnt_qposadr == a)[0]) for a in finger_qpos]
    open_max = float(min(m.jnt_range[j, 1] for j in jnt))
    xs, zs = np.linspace(x_lo, x_hi, PINCH_NX), np.linspace(z_lo, z_hi, PINCH_NZ)
    pinch = np.stack(np.meshgrid(xs, [0.0], zs, indexing="ij"), -1).reshape(-1, 3)
    return GraspRegion(x_lo=x_lo, x_hi=x_hi, z_lo=z_lo, z_hi=z_hi, open_max=open_max, pinch=pinch)


def in_grasp_region(region: GraspRegion, grip_pos, grip_rot, shape: str, size, t_pos, t_rot, opening) -> jnp.ndarray:
    """Conditions 1-3 of the module docstring; () bool."""
    pinch = grip_pos + jnp.asarray(region.pinch, jnp.float32) @ grip_rot.T
    touches = jnp.any(sdf_world(shape, size, t_pos, t_rot, pinch) <= 0.0)
    c_y = jnp.dot(t_pos - grip_pos, grip_rot[:, 1])
    between = jnp.abs(c_y) <= opening
    fits = support_halfwidth(shape, size, t_rot, grip_rot[:, 1]) <= opening + FIT_TOL
    return touches & between & fits


def relative_pose(grip_pos, grip_rot, grip_quat, t_pos, t_quat) -> tuple[jnp.ndarray, jnp.ndarray]:
    """The target's pose in the gripper frame: (rel_pos (3,), rel_quat (4,))."""
    return grip_rot.T @ (t_pos - grip_pos), quat_mul(quat_conj(grip_quat), t_quat)


def carried_pose(grip_pos, grip_rot, grip_quat, rel_pos, rel_quat) -> tuple[jnp.ndarray, jnp.ndarray]:
    """World pose of a target attached at (rel_pos, rel_quat): (pos (3,), quat (4,))."""
    return grip_pos + grip_rot @ rel_pos, quat_mul(grip_quat, rel_quat)
