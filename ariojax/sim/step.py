"""One physics substep's scripted world and grasp logic, shared by the MJX rollout and the MuJoCo C simulator.

The MJX rollout (``ariojax.sim.rollout``) calls these functions inside its jitted scan; the C simulator
(``ariojax.sim.mujoco_c``) jits them once per world and calls them on host arrays around ``mj_step``.
They are written once, in jax.numpy: the scripted paths, the grasp region and the controls they use
are JAX already, and both engines then run the same float32 arithmetic. A substep at time t:

1. ``mocap_poses``: every mocap body's pose at t: table and obstacles on their scripted paths (inactive
   ones parked), the target on its path until attached, then carried rigidly by the gripper, and held
   where it was released once the gripper opens;
2. ``substep_controls``: the ctrl vector of the executing command, with ``finger_target`` for the jaws;
3. physics (``mjx.step`` or ``mujoco.mj_step``);
4. ``grasp_step``: from the gripper pose after the step, the grasp update (``update_grasp``).

Grasp rules (``update_grasp``): while the gripper is commanded closed, the first substep with the target
in the grasp region (``ariojax.sim.grasp``) attaches it at its current pose relative to the gripper;
it stays attached while the command stays closed; opening releases it where it is (mocap bodies do
not fall). The finger servos close to 0, or only to the attached target's half width (they cannot
pass through it). ``grasp_success``: attached and lifted >= the scene's lift height above its height
at attachment.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ariojax.jmath import quat_to_mat
from ariojax.params import pytree_dataclass
from ariojax.sim import actuation, grasp
from ariojax.sim.geometry import support_halfwidth
from ariojax.sim.paths import Path, path_position, path_quat
from ariojax.sim.scene import TABLE_PARK, Scene, World, park_position


@dataclasses.dataclass(frozen=True, eq=False)
class StepModel:
    """Host constants of a substep: nmocap and the mocap ids table_mocap, target_mocap, obstacle_mocap (N,);
    park (N, 3) inactive obstacles' positions; target_shape; region (grasp.GraspRegion); qpos ids
    base_xy_qpos (2,), chain_qpos (6,), finger_qpos (2,); nu and actuator ids base_xy_act (2,),
    chain_act (6,), finger_act (2,)."""

    nmocap: int
    table_mocap: int
    target_mocap: int
    obstacle_mocap: np.ndarray
    park: np.ndarray
    target_shape: str
    region: grasp.GraspRegion
    base_xy_qpos: np.ndarray
    chain_qpos: np.ndarray
    finger_qpos: np.ndarray
    nu: int
    base_xy_act: np.ndarray
    chain_act: np.ndarray
    finger_act: np.ndarray


@functools.lru_cache(maxsize=8)
def step_model(world: World) -> StepModel:
    """The StepModel of a World (host; the grasp region read from its finger geoms), once per world."""
    m, idx = world.mj_model, world.index
    fingers = [g for g in idx.gripper_geoms if m.geom(int(g)).name.startswith("finger_")]
    n_obs = world.spec.n_obstacles
    park = np.stack([park_position(i) for i in range(n_obs)]) if n_obs else np.zeros((0, 3))
    return StepModel(nmocap=int(m.nmocap), table_mocap=world.table_mocap, target_mocap=world.target_mocap,
                     obstacle_mocap=world.obstacle_mocap, park=park, target_shape=world.spec.target_shape,
                     region=grasp.grasp_region(m, world.grip_body, fingers, idx.finger_qpos),
                     base_xy_qpos=idx.base_xy_qpos, chain_qpos=idx.chain_qpos, finger_qpos=idx.finger_qpos,
                     nu=int(m.nu), base_xy_act=idx.base_xy_act, chain_act=idx.chain_act, finger_act=idx.finger_act)


@pytree_dataclass
class GraspState:
    """Target attachment: attached, released () bool; rel_pos (3,), rel_quat (4,) pose in the gripper
    frame; hold_pos (3,), hold_quat (4,) pose where it was released; z_attach () height at attachment."""

    attached: Any
    released: Any
    rel_pos: Any
    rel_quat: Any
    hold_pos: Any
    hold_quat: Any
    z_attach: Any


@pytree_dataclass
class GripFrame:
    """The gripper body's world pose: pos (3,), rot (3, 3) body -> world, quat (4,) wxyz."""

    pos: Any
    rot: Any
    quat: Any


@pytree_dataclass
class MocapPoses:
    """pos (nmocap, 3), quat (nmocap, 4) of every mocap body; the target's target_pos (3,), target_quat (4,)
    and target_rot (3, 3)."""

    pos: Any
    quat: Any
    target_pos: Any
    target_quat: Any
    target_rot: Any


def initial_grasp() -> GraspState:
    """Nothing attached, nothing released."""
    unit = jnp.array([1.0, 0.0, 0.0, 0.0], jnp.float32)
    return GraspState(attached=jnp.asarray(False), released=jnp.asarray(False), rel_pos=jnp.zeros(3, jnp.float32),
                      rel_quat=unit, hold_pos=jnp.zeros(3, jnp.float32), hold_quat=unit,
                      z_attach=jnp.asarray(0.0, jnp.float32))


def rest_grip() -> GripFrame:
    """A gripper frame at the origin (for poses where nothing is attached yet)."""
    return GripFrame(pos=jnp.zeros(3, jnp.float32), rot=jnp.eye(3, dtype=jnp.float32),
                     quat=jnp.array([1.0, 0.0, 0.0, 0.0], jnp.float32))


def initial_qpos(sm: StepModel, qpos0, scene: Scene) -> jnp.ndarray:
    """Joints at t = 0 (nq,): the model's qpos0 with the scene's base pose and arm joints, fingers open."""
    qpos = jnp.asarray(qpos0, jnp.float32)
    qpos = qpos.at[sm.base_xy_qpos].set(scene.base[:2]).at[sm.chain_qpos[0]].set(scene.base[2])
    return qpos.at[sm.chain_qpos[1:]].set(scene.q_arm).at[sm.finger_qpos].set(sm.region.open_max)


def initial_ctrl(sm: StepModel) -> jnp.ndarray:
    """Controls at t = 0 (nu,): servos at rest, fingers open."""
    return jnp.zeros(sm.nu, jnp.float32).at[sm.finger_act].set(sm.region.open_max)


def target_pose(path: Path, t, gs: GraspState, grip: GripFrame) -> tuple[jnp.ndarray, jnp.ndarray]:
    """The target's (pos (3,), quat (4,)) at t: carried while attached, held once released, else its path's."""
    tp, tq = path_position(path, t), path_quat(path, t)
    cp, cq = grasp.carried_pose(grip.pos, grip.rot, grip.quat, gs.rel_pos, gs.rel_quat)
    tp = jnp.where(gs.attached, cp, jnp.where(gs.released, gs.hold_pos, tp))
    tq = jnp.where(gs.attached, cq, jnp.where(gs.released, gs.hold_quat, tq))
    return tp, tq


def mocap_poses(sm: StepModel, scene: Scene, t, gs: GraspState, grip: GripFrame) -> MocapPoses:
    """Every mocap body's pose at time t (module docstring, 1); inactive table and obstacles parked."""
    tp, tq = target_pose(scene.target.path, t, gs, grip)
    pos = jnp.zeros((sm.nmocap, 3), jnp.float32)
    quat = jnp.zeros((sm.nmocap, 4), jnp.float32).at[:, 0].set(1.0)
    table_pos = jnp.where(scene.table.active, path_position(scene.table.path, t), jnp.array(TABLE_PARK, jnp.float32))
    pos = pos.at[sm.table_mocap].set(table_pos).at[sm.target_mocap].set(tp)
    quat = quat.at[sm.table_mocap].set(path_quat(scene.table.path, t)).at[sm.target_mocap].set(tq)
    if len(sm.obstacle_mocap):
        op = jax.vmap(path_position, in_axes=(0, None))(scene.obstacles.path, t)
        oq = jax.vmap(path_quat, in_axes=(0, None))(scene.obstacles.path, t)
        op = jnp.where(scene.obstacles.active[:, None], op, jnp.asarray(sm.park, jnp.float32))
        pos = pos.at[sm.obstacle_mocap].set(op)
        quat = quat.at[sm.obstacle_mocap].set(oq)
    return MocapPoses(pos=pos, quat=quat, target_pos=tp, target_quat=tq, target_rot=quat_to_mat(tq))


def finger_target(close, attached, half_width, open_max) -> jnp.ndarray:
    """Finger servo position (): open_max when open; closed: the attached target's half width (in
    [0, open_max]), else 0."""
    return jnp.where(close, jnp.where(attached, jnp.clip(half_width, 0.0, open_max), 0.0), open_max)


def substep_controls(sm: StepModel, scene: Scene, gs: GraspState, grip: GripFrame, poses: MocapPoses,
                     qdot, v, w, close, yaw) -> jnp.ndarray:
    """The ctrl vector (nu,) of the executing command (qdot (6,), v, w, close) at base heading ``yaw``."""
    half = support_halfwidth(sm.target_shape, scene.target.size, poses.target_rot, grip.rot[:, 1])
    finger = finger_target(close, gs.attached, half, sm.region.open_max)
    return actuation.controls(qdot, v, w, finger, yaw, sm.nu, sm.chain_act, sm.base_xy_act, sm.finger_act)


def update_grasp(gs: GraspState, close, inside, rel_pos, rel_quat, t_pos, t_quat) -> GraspState:
    """The grasp rules (module docstring): ``inside`` () the target in the grasp region, (rel_pos, rel_quat)
    its pose in the gripper frame now, (t_pos, t_quat) its world pose now."""
    attach = close & ~gs.attached & inside
    release = gs.attached & ~close
    return GraspState(attached=(gs.attached | attach) & close, released=(gs.released & ~attach) | release,
                      rel_pos=jnp.where(attach, rel_pos, gs.rel_pos),
                      rel_quat=jnp.where(attach, rel_quat, gs.rel_quat),
                      hold_pos=jnp.where(release, t_pos, gs.hold_pos),
                      hold_quat=jnp.where(release, t_quat, gs.hold_quat),
                      z_attach=jnp.where(attach, t_pos[2], gs.z_attach))


def grasp_step(gs: GraspState, sm: StepModel, scene: Scene, grip: GripFrame, poses: MocapPoses, opening,
               close) -> GraspState:
    """The grasp update after a physics step: ``grip`` the gripper pose, ``opening`` () the jaw opening
    (the smaller finger qpos) at the start of the step, ``poses`` the step's mocap poses."""
    inside = grasp.in_grasp_region(sm.region, grip.pos, grip.rot, sm.target_shape, scene.target.size,
                                   poses.target_pos, poses.target_rot, opening)
    rp, rq = grasp.relative_pose(grip.pos, grip.rot, grip.quat, poses.target_pos, poses.target_quat)
    return update_grasp(gs, close, inside, rp, rq, poses.target_pos, poses.target_quat)


def grasp_success(gs: GraspState, t_pos, lift_height) -> jnp.ndarray:
    """() bool: attached and lifted >= lift_height above the height at attachment."""
    return gs.attached & (t_pos[2] - gs.z_attach >= lift_height)
