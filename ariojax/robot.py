"""Host-side loader of the ARIO model: RobotParams / CameraParams and MuJoCo index helpers.

The single source of ARIO's geometry and limits is the MJCF ``scenarios/ario.xml`` (installed with the
family files as the package ``ariojax.scenarios``, so ``pip install .`` works without the repository;
:func:`model_path`). ``load_robot_params()`` without a path reads it.

What is read from where (see the comments in the MJCF):
- chain: the 6 hinges ``CHAIN_JOINTS``; body i's ``body_pos``/``body_quat`` (with any fixed
  intermediate bodies folded in) and ``jnt_axis``; every hinge must sit at its body origin;
- joint ranges: ``jnt_range`` (unlimited hinges, i.e. base yaw, get +-``UNLIMITED``);
- velocity limits: the ``ctrlrange`` of the velocity servo ``v_<joint>``;
- ``q_home``: keyframe ``home``;
- scalars: ``<custom><numeric>`` wheel_radius, track, v_base_max, gripper_width;
- grip site ``grip_center`` and camera ``wrist_cam`` poses in the last chain body, the camera
  converted to the OpenCV optical convention (MuJoCo's camera frame rotated by pi about x).

This module may import MuJoCo; ``ariojax.kinematics`` (pure JAX) consumes its output.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import jax.numpy as jnp
import mujoco
import numpy as np

from ariojax.npmath import quat_mul, quat_to_mat
from ariojax.params import CameraParams, RobotParams, scenario_dir

CHAIN_JOINTS = ("base_yaw", "shoulder_yaw", "shoulder_pitch", "elbow_pitch", "wrist_pitch",
                "wrist_roll")
BASE_XY_JOINTS = ("base_x", "base_y")
FINGER_JOINTS = ("finger_left", "finger_right")
CHAIN_ACTUATORS = tuple(f"v_{j}" for j in CHAIN_JOINTS)
BASE_XY_ACTUATORS = ("v_base_x", "v_base_y")
FINGER_ACTUATORS = ("p_finger_left", "p_finger_right")
BASE_BODY = "base"
ARM_ROOT_BODY = "shoulder_link"
GRIP_SITE = "grip_center"
WRIST_CAM = "wrist_cam"
HOME_KEY = "home"
SCALARS = ("wheel_radius", "track", "v_base_max", "gripper_width")
GRIPPER_GEOM_PREFIXES = ("gripper_", "finger_")
UNLIMITED = 1e3  # |q| bound reported for an unlimited hinge (base yaw), rad

# MuJoCo camera frame (x right, y up, looks along -z) -> OpenCV optical (x right, y down, z fwd):
# rotate by pi about x.  wxyz quaternion of that rotation:
_Q_MJ_TO_OPTICAL = np.array([0.0, 1.0, 0.0, 0.0])


def model_path() -> Path:
    """Path of the ARIO MJCF, ``scenarios/ario.xml`` (the single source of the model; installed with the package)."""
    return scenario_dir() / "ario.xml"


def load_model(path: str | Path | None = None) -> mujoco.MjModel:
    """Compile the ARIO MJCF at ``path`` (default: :func:`model_path`); ValueError names the file."""
    path = model_path() if path is None else Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: ARIO model file not found")
    try:
        return mujoco.MjModel.from_xml_path(str(path))
    except Exception as e:  # mujoco raises ValueError with the parser's message
        raise ValueError(f"{path}: cannot load the MJCF model: {e}") from None


# ----------------------------------------------------------------------------- small helpers

def _id(model, obj: mujoco.mjtObj, name: str, source: str) -> int:
    i = mujoco.mj_name2id(model, obj, name)
    if i < 0:
        kind = mujoco.mju_type2Str(obj) if hasattr(mujoco, "mju_type2Str") else str(obj)
        raise ValueError(f"{source}: the model has no {kind} named {name!r}")
    return int(i)


def _fold(model, body: int, ancestor: int, source: str) -> tuple[np.ndarray, np.ndarray]:
    """Pose (pos, wxyz quat) of ``body`` in ``ancestor`` through joint-free intermediate bodies."""
    pos, quat = np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0])
    b = body
    while b != ancestor:
        if b == 0:
            raise ValueError(f"{source}: body {model.body(body).name!r} is not a descendant of "
                             f"{model.body(ancestor).name!r}")
        if b != body and model.body_jntnum[b] > 0:
            raise ValueError(f"{source}: intermediate body {model.body(b).name!r} has joints; "
                             "the chain allows only fixed offsets between its joints")
        # child pose in parent: p = body_pos + R(body_quat) p_child, q = body_quat * q_child
        pos = model.body_pos[b] + quat_to_mat(model.body_quat[b]) @ pos
        quat = quat_mul(model.body_quat[b], quat)
        b = int(model.body_parentid[b])
    return pos, quat


def _numeric(model, name: str, source: str) -> float:
    i = _id(model, mujoco.mjtObj.mjOBJ_NUMERIC, name, source)
    adr, size = model.numeric_adr[i], model.numeric_size[i]
    if size < 1:
        raise ValueError(f"{source}: custom numeric {name!r} is empty")
    return float(model.numeric_data[adr])


def _check_hinge(model, j: int, name: str, source: str) -> None:
    if model.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE:
        raise ValueError(f"{source}: joint {name!r} must be a hinge")
    if np.linalg.norm(model.jnt_pos[j]) > 1e-12:
        raise ValueError(f"{source}: hinge {name!r} must sit at its body origin (pos 0), "
                         f"got pos {model.jnt_pos[j].tolist()}")
    b = model.jnt_bodyid[j]
    last = model.body_jntadr[b] + model.body_jntnum[b] - 1
    if j != last:
        raise ValueError(f"{source}: hinge {name!r} must be the last joint of its body")
    for k in range(model.body_jntadr[b], j):  # earlier joints of the body: slides only (base x/y)
        if model.jnt_type[k] != mujoco.mjtJoint.mjJNT_SLIDE:
            raise ValueError(f"{source}: body of {name!r} has a non-slide joint before it")


def _velocity_limit(model, joint: int, name: str, source: str) -> float:
    a = _id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, f"v_{name}", source)
    if model.actuator_trntype[a] != mujoco.mjtTrn.mjTRN_JOINT or model.actuator_trnid[a, 0] != joint:
        raise ValueError(f"{source}: actuator 'v_{name}' must drive joint {name!r}")
    if not model.actuator_ctrllimited[a]:
        raise ValueError(f"{source}: actuator 'v_{name}' needs a ctrlrange (the speed limit)")
    lo, hi = model.actuator_ctrlrange[a]
    lim = min(-lo, hi)
    if not lim > 0:
        raise ValueError(f"{source}: actuator 'v_{name}' ctrlrange {[lo, hi]} must contain 0")
    return float(lim)


# ----------------------------------------------------------------------------- loaders

def robot_params_from_model(model: mujoco.MjModel, source: str = "<model>",
                            dtype=jnp.float32) -> RobotParams:
    """RobotParams from a compiled ARIO model (see the module docstring for what comes from where)."""
    joints = [_id(model, mujoco.mjtObj.mjOBJ_JOINT, n, source) for n in CHAIN_JOINTS]
    for j, n in zip(joints, CHAIN_JOINTS):
        _check_hinge(model, j, n, source)
    bodies = [int(model.jnt_bodyid[j]) for j in joints]
    base = _id(model, mujoco.mjtObj.mjOBJ_BODY, BASE_BODY, source)
    if bodies[0] != base:
        raise ValueError(f"{source}: joint 'base_yaw' must belong to body {BASE_BODY!r}")

    # Body 0 sits at the B0 origin (B0 = base origin after the slides, world axes).
    body_pos = [np.zeros(3)]
    body_quat = [np.asarray(model.body_quat[base], float)]
    for parent, child in zip(bodies[:-1], bodies[1:]):
        p, qt = _fold(model, child, parent, source)
        body_pos.append(p)
        body_quat.append(qt)
    axes = np.stack([model.jnt_axis[j] / np.linalg.norm(model.jnt_axis[j]) for j in joints])

    last = bodies[-1]
    site = _id(model, mujoco.mjtObj.mjOBJ_SITE, GRIP_SITE, source)
    cam = _id(model, mujoco.mjtObj.mjOBJ_CAMERA, WRIST_CAM, source)
    if model.cam_mode[cam] != mujoco.mjtCamLight.mjCAMLIGHT_FIXED:
        raise ValueError(f"{source}: camera {WRIST_CAM!r} must be fixed to its body (mode 'fixed')")
    sp, sq = _fold(model, int(model.site_bodyid[site]), last, source)
    grip_pos = sp + quat_to_mat(sq) @ model.site_pos[site]
    grip_quat = quat_mul(sq, model.site_quat[site])
    cp, cq = _fold(model, int(model.cam_bodyid[cam]), last, source)
    cam_pos = cp + quat_to_mat(cq) @ model.cam_pos[cam]
    cam_quat = quat_mul(quat_mul(cq, model.cam_quat[cam]), _Q_MJ_TO_OPTICAL)
    e_cam = quat_to_mat(cam_quat).T @ (grip_pos - cam_pos)

    q_min = np.where(model.jnt_limited[joints], model.jnt_range[joints, 0], -UNLIMITED)
    q_max = np.where(model.jnt_limited[joints], model.jnt_range[joints, 1], UNLIMITED)
    qdot_max = np.array([_velocity_limit(model, j, n, source) for j, n in zip(joints, CHAIN_JOINTS)])

    key = _id(model, mujoco.mjtObj.mjOBJ_KEY, HOME_KEY, source)
    q_home = model.key_qpos[key][model.jnt_qposadr[joints]]

    # Shoulder (the shoulder-pitch hinge) in B0 at q = 0: compose bodies 0..2.
    p, r = np.zeros(3), np.eye(3)
    for i in range(3):
        p = p + r @ body_pos[i]
        r = r @ quat_to_mat(body_quat[i])
    arm_mount = p

    scalars = {n: _numeric(model, n, source) for n in SCALARS}
    arr = lambda x: jnp.asarray(np.asarray(x, float), dtype)  # noqa: E731
    return RobotParams(
        body_pos=arr(np.stack(body_pos)), body_quat=arr(np.stack(body_quat)), joint_axis=arr(axes),
        grip_pos=arr(grip_pos), grip_quat=arr(grip_quat), cam_pos=arr(cam_pos),
        cam_quat=arr(cam_quat), e_cam=arr(e_cam), q_min=arr(q_min), q_max=arr(q_max),
        qdot_max=arr(qdot_max), q_home=arr(q_home), arm_mount=arr(arm_mount),
        **{n: arr(v) for n, v in scalars.items()})


def load_robot_params(path: str | Path | None = None, dtype=jnp.float32) -> RobotParams:
    """RobotParams from the ARIO MJCF (default: ``scenarios/ario.xml``, :func:`model_path`).

    ``dtype`` of the array leaves (float64 needs ``jax_enable_x64``). A missing or malformed file,
    or a model lacking a required element, raises ValueError naming the file.
    """
    path = model_path() if path is None else Path(path)
    return robot_params_from_model(load_model(path), str(path), dtype)


def camera_params_from_model(model: mujoco.MjModel, width: int = 320, height: int = 240,
                             source: str = "<model>", **overrides) -> CameraParams:
    """Pinhole CameraParams of ``wrist_cam``: fy from fovy, fx = fy (square pixels), centred."""
    if width <= 0 or height <= 0:
        raise ValueError(f"{source}: image size must be positive, got {width}x{height}")
    cam = _id(model, mujoco.mjtObj.mjOBJ_CAMERA, WRIST_CAM, source)
    if np.any(model.cam_sensorsize[cam] > 0):
        raise ValueError(f"{source}: camera {WRIST_CAM!r} uses sensorsize/focal; give it a fovy")
    fovy = math.radians(float(model.cam_fovy[cam]))
    fy = (height / 2.0) / math.tan(fovy / 2.0)
    return CameraParams(width=int(width), height=int(height), fx=fy, fy=fy, cx=(width - 1) / 2.0,
                        cy=(height - 1) / 2.0, **overrides)


def load_camera_params(path: str | Path | None = None, width: int = 320, height: int = 240,
                       **overrides) -> CameraParams:
    """CameraParams of the wrist camera at ``width`` x ``height`` (DS325: ~73 x 58 deg at 4:3).

    ``overrides`` set the other CameraParams fields (d_min, d_max, colour registration).
    """
    path = model_path() if path is None else Path(path)
    return camera_params_from_model(load_model(path), width, height, str(path), **overrides)


# ----------------------------------------------------------------------------- MuJoCo indices

def joint_qpos_adr(model: mujoco.MjModel, names=CHAIN_JOINTS) -> np.ndarray:
    """qpos addresses (int32) of the named 1-dof joints (default: the 6 chain joints, q order)."""
    return np.array([model.jnt_qposadr[_id(model, mujoco.mjtObj.mjOBJ_JOINT, n, "<model>")]
                     for n in names], np.int32)


def joint_dof_adr(model: mujoco.MjModel, names=CHAIN_JOINTS) -> np.ndarray:
    """dof (qvel) addresses (int32) of the named 1-dof joints (default: the 6 chain joints)."""
    return np.array([model.jnt_dofadr[_id(model, mujoco.mjtObj.mjOBJ_JOINT, n, "<model>")]
                     for n in names], np.int32)


def actuator_ids(model: mujoco.MjModel, names=CHAIN_ACTUATORS) -> np.ndarray:
    """Actuator (ctrl) indices (int32) of the named actuators (default: v_<chain joint>)."""
    return np.array([_id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, n, "<model>") for n in names],
                    np.int32)


def _subtree_bodies(model, root: int) -> np.ndarray:
    inside = np.zeros(model.nbody, bool)
    inside[root] = True
    for b in range(root + 1, model.nbody):  # parents precede children in MuJoCo's body order
        inside[b] = inside[model.body_parentid[b]]
    return inside


@dataclasses.dataclass(frozen=True)
class RobotIndex:
    """Where ARIO lives in a compiled MuJoCo model (the robot alone or inside a scene).

    qpos/dof addresses and actuator ids in the orders of CHAIN_JOINTS, BASE_XY_JOINTS,
    FINGER_JOINTS; geom id arrays: robot (every geom below ``base``), arm (below
    ``shoulder_link``), gripper (names starting gripper_/finger_), collision_robot (robot geoms with
    contype != 0); ids of the base body, the grip site and the wrist camera.
    """

    chain_qpos: np.ndarray
    chain_dof: np.ndarray
    chain_act: np.ndarray
    base_xy_qpos: np.ndarray
    base_xy_dof: np.ndarray
    base_xy_act: np.ndarray
    finger_qpos: np.ndarray
    finger_dof: np.ndarray
    finger_act: np.ndarray
    robot_geoms: np.ndarray
    arm_geoms: np.ndarray
    gripper_geoms: np.ndarray
    collision_robot_geoms: np.ndarray
    base_body: int
    grip_site: int
    wrist_cam: int


def robot_index(model: mujoco.MjModel) -> RobotIndex:
    """All the addresses the simulator needs (ValueError when a name is missing)."""
    base = _id(model, mujoco.mjtObj.mjOBJ_BODY, BASE_BODY, "<model>")
    arm = _id(model, mujoco.mjtObj.mjOBJ_BODY, ARM_ROOT_BODY, "<model>")
    in_robot = _subtree_bodies(model, base)[model.geom_bodyid]
    in_arm = _subtree_bodies(model, arm)[model.geom_bodyid]
    names = [model.geom(g).name for g in range(model.ngeom)]
    is_gripper = np.array([n.startswith(GRIPPER_GEOM_PREFIXES) for n in names], bool) & in_robot
    ids = lambda m: np.flatnonzero(m).astype(np.int32)  # noqa: E731
    return RobotIndex(
        chain_qpos=joint_qpos_adr(model), chain_dof=joint_dof_adr(model),
        chain_act=actuator_ids(model),
        base_xy_qpos=joint_qpos_adr(model, BASE_XY_JOINTS),
        base_xy_dof=joint_dof_adr(model, BASE_XY_JOINTS),
        base_xy_act=actuator_ids(model, BASE_XY_ACTUATORS),
        finger_qpos=joint_qpos_adr(model, FINGER_JOINTS),
        finger_dof=joint_dof_adr(model, FINGER_JOINTS),
        finger_act=actuator_ids(model, FINGER_ACTUATORS),
        robot_geoms=ids(in_robot), arm_geoms=ids(in_arm), gripper_geoms=ids(is_gripper),
        collision_robot_geoms=ids(in_robot & (model.geom_contype != 0)),
        base_body=base, grip_site=_id(model, mujoco.mjtObj.mjOBJ_SITE, GRIP_SITE, "<model>"),
        wrist_cam=_id(model, mujoco.mjtObj.mjOBJ_CAMERA, WRIST_CAM, "<model>"))
