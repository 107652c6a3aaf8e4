"""MujocoDriver: ARIO in MuJoCo's C simulator, behind the RobotDriver protocol.

The world is the sim engineer's: ``ariojax.sim.scene.build_world`` composes ``scenarios/ario.xml``
with the table, target and obstacle mocap bodies (MjSpec, host side), and a ``Scene`` (from a
scenario file or ``make_scene``) gives sizes, colours, start pose, scripted paths and the sensor
model. This module runs it in ``mujoco.MjData`` (not MJX) at the model timestep (0.01 s):

- clock: simulated time. ``realtime=False`` (fast): ``now()`` is the simulation time and physics
  advances only in ``wait_until``, so the loop's computation takes no simulated time.
  ``realtime=True``: ``now()`` is the wall-clock time since its first call (the loop's start, after
  compiling), and the simulation catches up to it (stepping the held command) whenever the loop
  reads or waits, so computation costs real (simulated) time, as on the robot.
- wrist camera by ``mujoco.mj_multiRay`` (no OpenGL): one ray per colour pixel of a camera whose
  colour image is ``color_scale`` (2, as the DS325) times the depth resolution, registered by
  CameraParams (depth pixel (u, v) = colour pixel (2u, 2v)): the colour rays at the even pixels are
  the depth rays, so depth is those rays' z-depth (distances in units of a direction with unit
  optical z); the colour of a pixel is its hit geom's flat colour (``ariojax.sim.render.geom_colors``,
  background ``BACKGROUND_RGB``), as BGR. The robot's geom group 2 and transparent (parked) geoms are
  not seen. The depth then goes through the scenario's sensor model (``ariojax.sim.sensor.sense_depth``:
  noise growing with d^2, dropped pixels, range 0.15-1.0 m -> 0). ``Frame.segmentation`` is the
  ground-truth target mask at depth resolution.
- actuation as in ``ariojax.sim.actuation``: wheel speeds -> forward speed and yaw rate
  (differential drive) -> the base's velocity servos along the current heading; arm velocity servos
  track qdot[1:] (qdot[0], the base yaw rate, is realised by the wheels); finger position servos
  open / closed (or the attached target's half width). Commands are held until the next one.
- deadman (:meth:`MujocoDriver.set_command_timeout`) in simulated time: the physics executes a
  velocity command until ``timeout`` seconds of simulated time after it was sent, then zero (as
  :meth:`MujocoDriver.stop`), so a caller that blocks (or a real-time session whose loop hangs)
  leaves the simulated robot moving for at most the bound (:attr:`MujocoDriver.deadman_trips`
  counts the expiries, :attr:`MujocoDriver.commanded` is what the actuators execute).
- mocap bodies follow the scene's scripted paths (``ariojax.sim.paths``).
- grasping as in the batched sim (``ariojax.sim.grasp``, tested every substep): while the gripper is
  commanded closed, the first substep with the target in the grasp region attaches it; it then
  follows the gripper; opening releases it. :attr:`grasped` = the target was attached and lifted
  >= the scene's ``lift_height`` above its height at attachment (latched, the sim's success).
"""

from __future__ import annotations

import copy
import functools
import time

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from ariojax.jmath import quat_to_mat
from ariojax.params import CameraParams
from ariojax.sim import actuation, grasp
from ariojax.sim.geometry import support_halfwidth
from ariojax.sim.paths import path_position, path_quat
from ariojax.sim.render import BACKGROUND_RGB, geom_colors
from ariojax.sim.rollout import GraspState
from ariojax.sim.scene import CAMERA_GEOMGROUP, Scene, World, aabb_half, park_position, rbound, scene_bodies
from ariojax.sim.sensor import sense_depth
from ariojax.hw.driver import Frame, JointState, Odometry, check_timeout, color_shape

_OPT_FLIP = np.array([1.0, -1.0, -1.0])


def apply_scene(m: mujoco.MjModel, world: World, scene: Scene) -> None:
    """Write one scene's sizes, bounding radii, boxes, BVH nodes and colours into ``m`` (a copy of
    ``world.mj_model``; host twin of ``ariojax.sim.scene.scene_model``; inactive bodies get alpha 0)."""
    for g, shape, body in zip(world.scene_geoms, world.scene_shapes, scene_bodies(scene)):
        size = np.asarray(body.size, np.float64)
        m.geom_size[g] = size
        m.geom_rbound[g] = float(rbound(shape, size))
        m.geom_aabb[g] = np.concatenate([np.zeros(3), np.asarray(aabb_half(shape, size), np.float64)])
        rgba = np.asarray(body.rgba, np.float64).copy()
        rgba[3] *= float(np.asarray(body.active))
        m.geom_rgba[g] = rgba
        _refit_body_bvh(m, int(m.geom_bodyid[g]), g)


def _refit_body_bvh(m: mujoco.MjModel, body: int, g: int) -> None:
    """Refit a one-geom body's bounding-volume node to its geom's new size.

    ``mj_multiRay`` (and MuJoCo C's collision midphase) cull with ``bvh_aabb``, fixed at compile time:
    a geom enlarged after compiling would be missed by rays outside its old box.
    """
    if m.body_bvhnum[body] == 0:  # no BVH (a contact-free body such as the target): nothing culls it
        return
    if m.body_bvhnum[body] != 1 or m.body_geomnum[body] != 1:
        raise ValueError(f"body {m.body(body).name!r}: expected one geom and one BVH node to refit")
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, m.geom_quat[g])
    rot = rot.reshape(3, 3)
    centre = m.geom_pos[g] + rot @ m.geom_aabb[g, :3]
    half = np.abs(rot) @ m.geom_aabb[g, 3:]
    m.bvh_aabb[m.body_bvhadr[body]] = np.concatenate([centre, half])


def color_rays(camera: CameraParams) -> np.ndarray:
    """Optical-frame ray directions (Hc, Wc, 3), unit z, of the colour pixels registered to the depth camera."""
    hc, wc, _ = color_shape(camera)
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
    hc, wc, _ = color_shape(camera)
    if rows.max() >= hc or cols.max() >= wc or rows.min() < 0 or cols.min() < 0:
        raise ValueError("camera: colour registration maps depth pixels outside the colour image")
    return rows, cols


class MujocoDriver:
    """ARIO + a scene in MuJoCo C, stepped in real time or faster (module docstring)."""

    def __init__(self, world: World, scene: Scene, camera: CameraParams, *, realtime: bool = False,
                 seed: int = 0, sleep=time.sleep, wall=time.monotonic):
        self.world, self.scene, self.camera = world, scene, camera
        self.realtime = bool(realtime)
        self._sleep, self._wall = sleep, wall
        m = copy.deepcopy(world.mj_model)  # this driver's own model: scenes do not leak between drivers
        apply_scene(m, world, scene)
        self.m, self.d = m, mujoco.MjData(m)
        idx = world.index
        self.idx = idx
        self.region, self._pre, self._post = _substep_fns(world)
        # initial state: the scene's base pose and arm joints, fingers open, servos at rest (as the sim)
        d = self.d
        d.qpos[:] = m.qpos0
        d.qpos[idx.base_xy_qpos] = np.asarray(scene.base[:2])
        d.qpos[idx.chain_qpos[0]] = float(scene.base[2])
        d.qpos[idx.chain_qpos[1:]] = np.asarray(scene.q_arm)
        d.qpos[idx.finger_qpos] = self.region.open_max
        d.qvel[:] = 0.0
        d.ctrl[:] = 0.0
        d.ctrl[idx.finger_act] = self.region.open_max
        f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
        self._gs = GraspState(attached=jnp.asarray(False), released=jnp.asarray(False), rel_pos=f32(np.zeros(3)),
                              rel_quat=f32([1.0, 0, 0, 0]), hold_pos=f32(np.zeros(3)),
                              hold_quat=f32([1.0, 0, 0, 0]), z_attach=f32(0.0))
        self._qdot = np.zeros(6)
        self._v = self._w = 0.0
        self._timeout: float | None = None   # deadman bound (s of simulated time), None = not armed
        self._t_command = 0.0                 # simulated time of the last velocity command
        self.deadman_trips = 0
        self._close = False
        self._success = False
        self.t_grasp: float | None = None
        self._key = jax.random.PRNGKey(seed)
        self._seq = -1
        self._rays = color_rays(camera).reshape(-1, 3)
        self._rows, self._cols = depth_pixel_index(camera)
        self._colors = np.asarray(geom_colors(m))[:, :3]
        self._geomgroup = np.asarray(CAMERA_GEOMGROUP, np.uint8)
        self._sense = _jitted_sense()
        robot = world.robot
        self._twist = jax.jit(lambda wheels: actuation.wheels_to_twist(wheels, robot))
        self._set_mocap(0.0)
        mujoco.mj_forward(m, d)
        self._warm_up()
        self._wall0: float | None = None  # realtime: the clock starts at the first now() (the loop's start)
        self.steps = 0

    def _warm_up(self) -> None:
        """Compile the jitted helpers now (not in the first control cycle)."""
        g_pos, g_rot, g_quat = self._grip()
        _, tp, tq = self._set_mocap(0.0)
        self._post(self.scene, self._gs, g_pos, g_rot, g_quat, tp, tq, np.float32(0.0), np.bool_(False))
        jax.block_until_ready(self._sense(np.zeros((self.camera.height, self.camera.width), np.float32), self._key,
                                          self.scene.sensor))
        jax.block_until_ready(self._twist(np.zeros(2, np.float32)))

    # ------------------------------------------------------------------ clock
    def now(self) -> float:
        """Simulated time (fast) or wall time since the first call (realtime), s."""
        if not self.realtime:
            return float(self.d.time)
        if self._wall0 is None:
            self._wall0 = self._wall() - float(self.d.time)
        return float(self._wall() - self._wall0)

    def _advance_to(self, t: float) -> None:
        """Physics substeps until the simulated time reaches t (the held command is executed)."""
        dt = float(self.m.opt.timestep)
        while self.d.time < t - 0.5 * dt:
            self._substep()

    def wait_until(self, t: float) -> None:
        if self.realtime:
            ahead = t - self.now()
            if ahead > 0:
                self._sleep(ahead)
        self._advance_to(t)

    def _catch_up(self) -> None:
        if self.realtime:
            self._advance_to(self.now())

    # ------------------------------------------------------------------ physics
    def _grip(self):
        gb = self.world.grip_body
        return (np.asarray(self.d.xpos[gb]), np.asarray(self.d.xmat[gb]).reshape(3, 3),
                np.asarray(self.d.xquat[gb]))

    def _set_mocap(self, t: float):
        g_pos, g_rot, g_quat = self._grip()
        ctrl, mp, mq, tp, tq = self._pre(self.scene, self._gs, np.float32(t), g_pos, g_rot, g_quat, self._qdot.astype(np.float32),
                                         np.float32(self._v), np.float32(self._w), np.bool_(self._close),
                                         np.float32(self.d.qpos[self.idx.chain_qpos[0]]))
        self.d.mocap_pos[:] = np.asarray(mp)
        self.d.mocap_quat[:] = np.asarray(mq)
        return np.asarray(ctrl), tp, tq

    def _substep(self) -> None:
        """One physics step, then the grasp test (the batched sim's substep, in MuJoCo C)."""
        if self._timeout is not None and self.d.time >= self._t_command + self._timeout - 1e-9 and \
                (self._qdot.any() or self._v != 0.0 or self._w != 0.0):   # the deadman expires
            self._qdot = np.zeros(6)
            self._v = self._w = 0.0
            self.deadman_trips += 1
        ctrl, tp, tq = self._set_mocap(float(self.d.time))
        self.d.ctrl[:] = ctrl
        mujoco.mj_step(self.m, self.d)
        mujoco.mj_kinematics(self.m, self.d)  # poses after the step for the grasp test
        g_pos, g_rot, g_quat = self._grip()
        opening = float(np.min(self.d.qpos[self.idx.finger_qpos]))
        self._gs, success = self._post(self.scene, self._gs, g_pos, g_rot, g_quat, tp, tq, np.float32(opening),
                                       np.bool_(self._close))
        if bool(success) and not self._success:  # latched, as the batched sim's success metric
            self._success, self.t_grasp = True, float(self.d.time)
        self.steps += 1

    # ------------------------------------------------------------------ sensors
    def read_frame(self) -> Frame:
        """Render the wrist camera now (colour at color_scale x the depth resolution, depth in m)."""
        self._catch_up()
        self._set_mocap(float(self.d.time))
        mujoco.mj_kinematics(self.m, self.d)
        mujoco.mj_camlight(self.m, self.d)
        cam = self.idx.wrist_cam
        origin = np.asarray(self.d.cam_xpos[cam], np.float64).copy()
        r_opt = np.asarray(self.d.cam_xmat[cam]).reshape(3, 3) * _OPT_FLIP[None, :]
        dirs = np.ascontiguousarray(self._rays @ r_opt.T)
        n = len(dirs)
        gid = np.zeros(n, np.int32)
        dist = np.zeros(n, np.float64)
        mujoco.mj_multiRay(self.m, self.d, origin, dirs.reshape(-1), self._geomgroup, 1, -1, gid, dist, None, n,
                           mujoco.mjMAXVAL)
        hc, wc, _ = color_shape(self.camera)
        gid, dist = gid.reshape(hc, wc), dist.reshape(hc, wc)
        hit = gid >= 0
        rgb = np.where(hit[..., None], np.rint(np.clip(self._colors[np.maximum(gid, 0)], 0, 1) * 255.0),
                       np.asarray(BACKGROUND_RGB, np.float64)).astype(np.uint8)
        gid_d, dist_d = gid[np.ix_(self._rows, self._cols)], dist[np.ix_(self._rows, self._cols)]
        true_depth = np.where(gid_d >= 0, dist_d, 0.0).astype(np.float32)
        depth, self._key = self._sense(true_depth, self._key, self.scene.sensor)
        depth = np.asarray(depth, np.float32)
        self._seq += 1
        t = float(self.d.time)
        return Frame(color=np.ascontiguousarray(rgb[..., ::-1]), depth=depth, t_color=t, t_depth=t, seq=self._seq,
                     segmentation=gid_d == self.world.target_geom)

    def read_joints(self) -> JointState:
        self._catch_up()
        return JointState(q=np.asarray(self.d.qpos[self.idx.chain_qpos], np.float64).copy(), t=float(self.d.time))

    def read_odometry(self) -> Odometry:
        self._catch_up()
        x, y = (float(v) for v in self.d.qpos[self.idx.base_xy_qpos])
        return Odometry(x=x, y=y, yaw=float(self.d.qpos[self.idx.chain_qpos[0]]), t=float(self.d.time))

    # ------------------------------------------------------------------ actuators
    def send_joint_rates(self, qdot) -> None:
        self._catch_up()
        self._qdot = np.asarray(qdot, np.float64).reshape(6).copy()
        self._t_command = float(self.d.time)

    def send_wheels(self, wheels) -> None:
        self._catch_up()
        v, w = self._twist(np.asarray(wheels, np.float32).reshape(2))
        self._v, self._w = float(v), float(w)
        self._t_command = float(self.d.time)

    def set_command_timeout(self, timeout_s: float) -> None:
        """Arm the deadman: a velocity command runs for at most ``timeout_s`` s of simulated time."""
        self._timeout = check_timeout(timeout_s)
        self._t_command = float(self.d.time)

    def send_gripper(self, close: bool) -> None:
        self._catch_up()
        self._close = bool(close)

    def stop(self) -> None:
        """Zero base and arm velocity (the gripper keeps its state: a held object is not dropped)."""
        self._catch_up()
        self._qdot = np.zeros(6)
        self._v = self._w = 0.0

    def close(self) -> None:
        self.stop()

    # ------------------------------------------------------------------ ground truth
    @property
    def attached(self) -> bool:
        """The target is attached to the gripper."""
        return bool(self._gs.attached)

    @property
    def grasped(self) -> bool:
        """The target has been attached and lifted >= the scene's lift_height (latched: the batched sim's
        success metric); :attr:`t_grasp` is when."""
        return self._success

    @property
    def commanded(self) -> tuple[np.ndarray, float, float]:
        """The executing command: (qdot (6,), forward speed m/s, yaw rate rad/s)."""
        return self._qdot.copy(), self._v, self._w

    def ground_truth(self) -> dict:
        """Simulator truth for the log: target and gripper centre (world), base pose, attached, grasped."""
        x, y = (float(v) for v in self.d.qpos[self.idx.base_xy_qpos])
        return {"target": self.target_position(), "grip": self.grip_position(),
                "base": [x, y, float(self.d.qpos[self.idx.chain_qpos[0]])], "attached": self.attached,
                "grasped": self.grasped, "sim_time": float(self.d.time)}

    def scene_objects(self) -> list:
        """Table, target and active obstacles as they are now (``ariojax.viz.SceneObject``: shape, size, world
        pose, colour), for the session's 3D view."""
        from ariojax.viz import scene_objects
        mujoco.mj_kinematics(self.m, self.d)
        return scene_objects(self.m, self.d, self.world)

    def target_position(self) -> np.ndarray:
        """The target's world position (3,)."""
        return np.asarray(self.d.mocap_pos[self.world.target_mocap]).copy()

    def grip_position(self) -> np.ndarray:
        """The gripper centre E in the world (3,)."""
        return np.asarray(self.d.site_xpos[self.idx.grip_site]).copy()


@functools.lru_cache(maxsize=None)
def _jitted_sense():
    """(true depth, key, sensor) -> (measured depth, next key): ``ariojax.sim.sensor.sense_depth`` with the
    key split inside, jitted once per process (drivers share the compilation)."""
    def sense(depth, key, sensor):
        key, k = jax.random.split(key)
        return sense_depth(depth, k, sensor), key
    return jax.jit(sense)


@functools.lru_cache(maxsize=8)
def _substep_fns(world: World):
    """(grasp region, jitted pre, jitted post) of one substep, compiled once per world (scenes are arguments).

    pre(scene, grasp state, t, gripper pose, command) -> (ctrl, mocap poses, target pose) before ``mj_step``;
    post(scene, grasp state, gripper pose, target pose, opening, close) -> (grasp state, success) after it.
    The same functions the batched rollout composes (paths, carried pose, finger target, controls, grasp
    region test), applied to one scene's data."""
    m = world.mj_model
    idx = world.index
    finger_geoms = [g for g in idx.gripper_geoms if m.geom(int(g)).name.startswith("finger_")]
    region = grasp.grasp_region(m, world.grip_body, finger_geoms, idx.finger_qpos)
    n_obs = world.spec.n_obstacles
    t_shape = world.spec.target_shape
    nu, nmocap = m.nu, m.nmocap
    park = np.stack([park_position(i) for i in range(n_obs)]) if n_obs else np.zeros((0, 3))

    @jax.jit
    def pre(scene, gs, t, g_pos, g_rot, g_quat, qdot, v, w, close, yaw):
        g_pos, g_rot, g_quat = (jnp.asarray(x, jnp.float32) for x in (g_pos, g_rot, g_quat))
        tp, tq = path_position(scene.target.path, t), path_quat(scene.target.path, t)
        cp, cq = grasp.carried_pose(g_pos, g_rot, g_quat, gs.rel_pos, gs.rel_quat)
        tp = jnp.where(gs.attached, cp, jnp.where(gs.released, gs.hold_pos, tp))
        tq = jnp.where(gs.attached, cq, jnp.where(gs.released, gs.hold_quat, tq))
        pos = jnp.zeros((nmocap, 3), jnp.float32)
        quat = jnp.zeros((nmocap, 4), jnp.float32).at[:, 0].set(1.0)
        table_pos = jnp.where(scene.table.active, path_position(scene.table.path, t),
                              jnp.array([100.0, 0.0, -50.0], jnp.float32))
        pos = pos.at[world.table_mocap].set(table_pos).at[world.target_mocap].set(tp)
        quat = quat.at[world.table_mocap].set(path_quat(scene.table.path, t)).at[world.target_mocap].set(tq)
        if n_obs:
            op = jax.vmap(path_position, in_axes=(0, None))(scene.obstacles.path, t)
            oq = jax.vmap(path_quat, in_axes=(0, None))(scene.obstacles.path, t)
            op = jnp.where(scene.obstacles.active[:, None], op, jnp.asarray(park, jnp.float32))
            pos = pos.at[world.obstacle_mocap].set(op)
            quat = quat.at[world.obstacle_mocap].set(oq)
        half = support_halfwidth(t_shape, scene.target.size, quat_to_mat(tq), g_rot[:, 1])
        finger = jnp.where(close, jnp.where(gs.attached, jnp.clip(half, 0.0, region.open_max), 0.0),
                           region.open_max)
        ctrl = actuation.controls(jnp.asarray(qdot, jnp.float32), v, w, finger, yaw, nu, idx.chain_act,
                                  idx.base_xy_act, idx.finger_act)
        return ctrl, pos, quat, tp, tq

    @jax.jit
    def post(scene, gs, g_pos, g_rot, g_quat, tp, tq, opening, close):
        g_pos, g_rot, g_quat = (jnp.asarray(x, jnp.float32) for x in (g_pos, g_rot, g_quat))
        inside = grasp.in_grasp_region(region, g_pos, g_rot, t_shape, scene.target.size, tp, quat_to_mat(tq),
                                       opening)
        attach = close & ~gs.attached & inside
        rp, rq = grasp.relative_pose(g_pos, g_rot, g_quat, tp, tq)
        release = gs.attached & ~close
        gs = GraspState(attached=(gs.attached | attach) & close, released=(gs.released & ~attach) | release,
                        rel_pos=jnp.where(attach, rp, gs.rel_pos), rel_quat=jnp.where(attach, rq, gs.rel_quat),
                        hold_pos=jnp.where(release, tp, gs.hold_pos), hold_quat=jnp.where(release, tq, gs.hold_quat),
                        z_attach=jnp.where(attach, tp[2], gs.z_attach))
        return gs, gs.attached & (tp[2] - gs.z_attach >= scene.lift_height)

    return region, pre, post
