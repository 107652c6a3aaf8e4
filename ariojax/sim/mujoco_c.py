"""The simulated world in MuJoCo's C simulator: one scene in ``mujoco.MjData``, stepped one substep at a time.

The world and scene are the MJX rollout's (``ariojax.sim.scene``): ``scene_mj_model`` writes the scene
into a copy of the world's MjModel. Each physics substep (``MujocoSim.substep``) runs the simulator step
of ``ariojax.sim.step``, the one the MJX rollout runs, around ``mujoco.mj_step`` at the model timestep
(0.01 s): mocap poses from the scripted paths (the target carried once attached), the controls of the
given command (wheel speeds as forward speed and yaw rate along the heading, ``ariojax.sim.actuation``),
then the grasp update from the poses at the start of the step. The kinematics in ``MjData`` follow the
rollout's: those ``mj_step`` leaves (of the step's start time, as ``mjx.step``), refreshed at a camera
frame (as at a planner tick) and by the readers of poses. :attr:`MujocoSim.grasped` latches the
rollout's success (attached and lifted).

Wrist camera (``MujocoSim.render``) by ``mujoco.mj_multiRay`` (no OpenGL): one ray per colour pixel of a
camera whose colour image is ``color_scale`` times the depth resolution, registered by CameraParams
(depth pixel (u, v) = colour pixel (s u, s v) at scale s): the colour rays at those pixels are the
depth rays, so depth is those rays' z-depth (distances in units of a direction with unit optical z);
the colour of a pixel is its hit geom's flat colour (``ariojax.sim.render.geom_colors``, background
``BACKGROUND_RGB``). The robot's geom group 2 and transparent (parked) geoms are not seen.
``MujocoSim.measure`` applies the scene's sensor model (``ariojax.sim.sensor.sense_depth``).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from ariojax import viz
from ariojax.params import CameraParams
from ariojax.camera import color_shape
from ariojax.sim import actuation, step
from ariojax.sim.render import BACKGROUND_RGB, Frame, geom_colors
from ariojax.sim.scene import CAMERA_GEOMGROUP, Scene, World, scene_mj_model
from ariojax.sim.sensor import sense_depth
from ariojax.sim.step import GripFrame

_OPT_FLIP = np.array([1.0, -1.0, -1.0])


def color_rays(camera: CameraParams) -> np.ndarray:
    """Optical-frame ray directions (Hc, Wc, 3), unit z, of the colour pixels registered to the depth camera."""
    hc, wc = color_shape(camera)
    vc, uc = np.meshgrid(np.arange(hc, dtype=np.float64), np.arange(wc, dtype=np.float64), indexing="ij")
    u = (uc - float(camera.color_offset_u)) / float(camera.color_scale)
    v = (vc - float(camera.color_offset_v)) / float(camera.color_scale)
    return np.stack([(u - float(camera.cx)) / float(camera.fx), (v - float(camera.cy)) / float(camera.fy),
                     np.ones_like(u)], axis=-1)


def depth_pixel_index(camera: CameraParams) -> tuple[np.ndarray, np.ndarray]:
    """(row, col) indices into the colour image of each depth pixel's registered colour pixel."""
    s = float(camera.color_scale)
    rows = np.rint(np.arange(camera.height) * s + float(camera.color_offset_v)).astype(np.int64)
    cols = np.rint(np.arange(camera.width) * s + float(camera.color_offset_u)).astype(np.int64)
    hc, wc = color_shape(camera)
    if rows.max() >= hc or cols.max() >= wc or rows.min() < 0 or cols.min() < 0:
        raise ValueError("camera: colour registration maps depth pixels outside the colour image")
    return rows, cols


class MujocoSim:
    """ARIO and one scene in MuJoCo C (module docstring): ``m``, ``d`` the MjModel / MjData."""

    def __init__(self, world: World, scene: Scene, camera: CameraParams, seed: int = 0):
        self.world, self.scene, self.camera = world, scene, camera
        self.m = scene_mj_model(world, scene)   # this simulator's own model: scenes do not leak between them
        self.d = mujoco.MjData(self.m)
        self.sm = step.step_model(world)
        self._poses, self._before, self._after, self._twist = _step_fns(world)
        self._sense = _jitted_sense()
        m, d = self.m, self.d
        d.qpos[:] = np.asarray(step.initial_qpos(self.sm, m.qpos0, scene))
        d.qvel[:] = 0.0
        d.ctrl[:] = np.asarray(step.initial_ctrl(self.sm))
        self.grasp = step.initial_grasp()
        self.grasped = False               # latched success (attached and lifted)
        self.t_grasp: float | None = None  # when it latched
        self._key = jax.random.PRNGKey(seed)
        self._rays = color_rays(camera).reshape(-1, 3)
        self._rows, self._cols = depth_pixel_index(camera)
        self._colors = np.asarray(geom_colors(m))[:, :3]
        self._geomgroup = np.asarray(CAMERA_GEOMGROUP, np.uint8)
        self.set_mocap()
        mujoco.mj_forward(m, d)
        self._warm_up()

    def _warm_up(self) -> None:
        """Compile the jitted step functions now (not in a first control cycle)."""
        poses, _ = self._before(self.scene, self.grasp, np.float32(0.0), self.grip_frame(), np.zeros(6, np.float32),
                                np.float32(0.0), np.float32(0.0), np.bool_(False), np.float32(0.0))
        self._after(self.grasp, self.scene, self.grip_frame(), poses, np.float32(0.0), np.bool_(False))
        jax.block_until_ready(self._sense(np.zeros((self.camera.height, self.camera.width), np.float32), self._key,
                                          self.scene.sensor))
        jax.block_until_ready(self._twist(np.zeros(2, np.float32)))

    # ------------------------------------------------------------------ state
    @property
    def time(self) -> float:
        """Simulated time, s."""
        return float(self.d.time)

    @property
    def timestep(self) -> float:
        return float(self.m.opt.timestep)

    @property
    def attached(self) -> bool:
        """The target is attached to the gripper."""
        return bool(self.grasp.attached)

    def joints(self) -> np.ndarray:
        """q (6,) float64 = [base yaw, 5 arm joints]."""
        return np.asarray(self.d.qpos[self.sm.chain_qpos], np.float64).copy()

    def base_pose(self) -> tuple[float, float, float]:
        """(x, y, yaw) of the base, m and rad."""
        x, y = (float(v) for v in self.d.qpos[self.sm.base_xy_qpos])
        return x, y, float(self.d.qpos[self.sm.chain_qpos[0]])

    def grip_frame(self) -> GripFrame:
        """The gripper body's pose at the data's current kinematics."""
        gb = self.world.grip_body
        return GripFrame(pos=np.asarray(self.d.xpos[gb]), rot=np.asarray(self.d.xmat[gb]).reshape(3, 3),
                         quat=np.asarray(self.d.xquat[gb]))

    def target_position(self) -> np.ndarray:
        """The target's world position (3,)."""
        return np.asarray(self.d.mocap_pos[self.world.target_mocap]).copy()

    def grip_position(self) -> np.ndarray:
        """The gripper centre E in the world (3,), now."""
        mujoco.mj_kinematics(self.m, self.d)
        return np.asarray(self.d.site_xpos[self.world.index.grip_site]).copy()

    def ground_truth(self) -> dict:
        """Simulator truth: target and gripper centre (world), base pose, attached, grasped, time."""
        return {"target": self.target_position(), "grip": self.grip_position(), "base": list(self.base_pose()),
                "attached": self.attached, "grasped": self.grasped, "sim_time": self.time}

    def scene_objects(self) -> list:
        """Table, target and active obstacles as they are now (``ariojax.viz.SceneObject``)."""
        mujoco.mj_kinematics(self.m, self.d)
        return viz.scene_objects(self.m, self.d, self.world)

    def twist(self, wheels) -> tuple[float, float]:
        """Wheel speeds (2,) rad/s (left, right) -> (forward speed m/s, yaw rate rad/s), as the rollout's."""
        v, w = self._twist(np.asarray(wheels, np.float32).reshape(2))
        return float(v), float(w)

    # ------------------------------------------------------------------ physics
    def set_mocap(self):
        """Mocap poses at the current time (``step.mocap_poses``); -> the MocapPoses."""
        poses = self._poses(self.scene, self.grasp, np.float32(self.d.time), self.grip_frame())
        self.d.mocap_pos[:] = np.asarray(poses.pos)
        self.d.mocap_quat[:] = np.asarray(poses.quat)
        return poses

    def substep(self, qdot, v: float, w: float, close: bool) -> None:
        """One physics step executing the command (qdot (6,) rad/s, forward speed v, yaw rate w, gripper)."""
        d = self.d
        poses, ctrl = self._before(self.scene, self.grasp, np.float32(d.time), self.grip_frame(),
                                   np.asarray(qdot, np.float32), np.float32(v), np.float32(w), np.bool_(close),
                                   np.float32(d.qpos[self.sm.chain_qpos[0]]))
        d.mocap_pos[:] = np.asarray(poses.pos)
        d.mocap_quat[:] = np.asarray(poses.quat)
        d.ctrl[:] = np.asarray(ctrl)
        opening = float(np.min(d.qpos[self.sm.finger_qpos]))   # jaw opening at time t
        mujoco.mj_step(self.m, d)
        # after mj_step the kinematics in d are those at time t (as after mjx.step): the grasp test's poses
        self.grasp, success = self._after(self.grasp, self.scene, self.grip_frame(), poses, np.float32(opening),
                                          np.bool_(close))
        if bool(success) and not self.grasped:
            self.grasped, self.t_grasp = True, float(d.time)

    # ------------------------------------------------------------------ camera
    def render(self) -> Frame:
        """The wrist camera now: true depth (H, W) m (0 = no hit), seg (H, W) geom ids (-1 = none), rgb
        (Hc, Wc, 3) uint8 at the colour resolution."""
        self.set_mocap()
        mujoco.mj_kinematics(self.m, self.d)
        mujoco.mj_camlight(self.m, self.d)
        cam = self.world.index.wrist_cam
        origin = np.asarray(self.d.cam_xpos[cam], np.float64).copy()
        r_opt = np.asarray(self.d.cam_xmat[cam]).reshape(3, 3) * _OPT_FLIP[None, :]
        dirs = np.ascontiguousarray(self._rays @ r_opt.T)
        n = len(dirs)
        gid = np.zeros(n, np.int32)
        dist = np.zeros(n, np.float64)
        mujoco.mj_multiRay(self.m, self.d, origin, dirs.reshape(-1), self._geomgroup, 1, -1, gid, dist, None, n,
                           mujoco.mjMAXVAL)
        hc, wc = color_shape(self.camera)
        gid, dist = gid.reshape(hc, wc), dist.reshape(hc, wc)
        rgb = np.where((gid >= 0)[..., None], np.rint(np.clip(self._colors[np.maximum(gid, 0)], 0, 1) * 255.0),
                       np.asarray(BACKGROUND_RGB, np.float64)).astype(np.uint8)
        gid_d, dist_d = gid[np.ix_(self._rows, self._cols)], dist[np.ix_(self._rows, self._cols)]
        depth = np.where(gid_d >= 0, dist_d, 0.0).astype(np.float32)
        return Frame(depth=depth, seg=np.where(gid_d >= 0, gid_d, -1).astype(np.int32), rgb=rgb)

    def measure(self, depth) -> np.ndarray:
        """The scene's sensor model on a true depth image (H, W) -> measured depth (H, W) float32."""
        meas, self._key = self._sense(np.asarray(depth, np.float32), self._key, self.scene.sensor)
        return np.asarray(meas, np.float32)


@functools.lru_cache(maxsize=None)
def _jitted_sense():
    """(true depth, key, sensor) -> (measured depth, next key): ``sense_depth`` with the key split inside,
    jitted once per process (simulators share the compilation)."""
    def sense(depth, key, sensor):
        key, k = jax.random.split(key)
        return sense_depth(depth, k, sensor), key
    return jax.jit(sense)


@functools.lru_cache(maxsize=8)
def _step_fns(world: World):
    """The jitted ``ariojax.sim.step`` functions of one world (scenes are arguments), compiled once per world.

    poses(scene, grasp, t, grip) -> MocapPoses; before(scene, grasp, t, grip, qdot, v, w, close, yaw) ->
    (MocapPoses, ctrl) ahead of ``mj_step``; after(grasp, scene, grip, poses, opening, close) -> (grasp,
    success) after it; twist(wheels) -> (v, w)."""
    sm = step.step_model(world)
    robot = world.robot

    @jax.jit
    def poses(scene, gs, t, grip):
        return step.mocap_poses(sm, scene, t, gs, grip)

    @jax.jit
    def before(scene, gs, t, grip, qdot, v, w, close, yaw):
        p = step.mocap_poses(sm, scene, t, gs, grip)
        return p, step.substep_controls(sm, scene, gs, grip, p, qdot, v, w, close, yaw)

    @jax.jit
    def after(gs, scene, grip, poses, opening, close):
        gs = step.grasp_step(gs, sm, scene, grip, poses, opening, close)
        return gs, step.grasp_success(gs, poses.target_pos, scene.lift_height)

    return poses, before, after, jax.jit(lambda wheels: actuation.wheels_to_twist(wheels, robot))
