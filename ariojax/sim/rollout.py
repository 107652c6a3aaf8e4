"""The closed loop: render -> perceive -> plan_step -> queued commands -> actuated MJX physics.

``make_rollout(world, camera, config)`` returns ``rollout(scene, params, key) -> (Metrics,
Trajectory)``, a pure function of a single scene; ``jax.jit(jax.vmap(rollout, in_axes=(0, None, 0)))``
runs a batch of scenes (``in_axes=(None, 0, 0)`` a batch of PlannerParams, ``(0, 0, 0)`` both).
Inside, ``scene.scene_model`` writes the scene's sizes and colours into the MJX model, so under vmap those
model fields are batched and one compiled model serves the batch.

Loop structure (docs/architecture.md): an outer ``lax.scan`` over planner ticks (its carry a
:class:`TickCarry`) and an inner ``lax.scan`` over the physics substeps of one tick (a
:class:`SubstepCarry`; n_sub = dt_plan / timestep, static), so the planner is traced once. One
tick at time t_i = i dt_plan:
1. refresh the kinematics at the current joints and mocap poses (``mjx.kinematics``, ``camlight``);
2. render the wrist camera (``render.render``), apply the sensor model (``sensor.sense_depth``),
   perceive the target (``perceive(rgb, depth, seg)``, default the segmentation detector of
   ``ariojax.perception.segmentation``) and add detection noise (``sensor.detection_noise``);
3. the observation (depth, target, q, t) goes into a ring buffer; the planner receives the one from
   ``Sensor.delay_ticks`` ticks earlier (observation latency; before that many ticks exist, the
   first frame);
4. ``plan_step`` (never reimplemented here); its command is queued to start after the command
   latency (Scene.cmd_latency, or PlannerParams.alpha when negative) and held for dt_exec
   (``actuation``; with dt_exec > dt_plan, as in both the shipped defaults and the paper's
   reading, a new command replaces the old one at the next tick);
5. n_sub physics substeps (``mjx.step``, implicitfast, dt 0.01 from the model) around the simulator
   step of ``ariojax.sim.step`` (the MuJoCo C simulator runs the same one): controls from the
   executing command, mocap poses from the scripted paths (or the gripper, once the target is
   attached), then the grasp update, contacts, clearances and path length (``metrics``).
Recording: one Trajectory row per ``record_every`` ticks (positions at the start of the tick and
that tick's planner output); with ``record_frames`` also the wrist camera's measured depth and RGB.
Timing notes: after ``mjx.step`` the kinematics in ``Data`` are those at the start of the step, so
the per-substep tests use consistent poses at that time, and an attached target follows the gripper
with one substep (10 ms) of lag.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from ariojax.params import CameraParams, PlannerParams, pytree_dataclass
from ariojax.perception.segmentation import segmentation_perception
from ariojax.planner.step import init_state, plan_step
from ariojax.planner.types import Observation, empty_target
from ariojax.sim import actuation, contact_caps, metrics as mt, step
from ariojax.sim.geometry import surface_samples
from ariojax.sim.render import render
from ariojax.sim.scene import SHAPES, Scene, World, scene_model
from ariojax.sim.sensor import detection_noise, sense_depth
from ariojax.sim.step import GraspState, GripFrame


@dataclasses.dataclass(frozen=True)
class RolloutConfig:
    """Static settings of a rollout (they fix shapes and loop lengths).

    horizon_s: episode length; dt_plan: planner period (must equal PlannerParams.dt_plan, a multiple
    of the model timestep); max_delay_ticks: capacity of the observation ring buffer (Sensor.delay_ticks
    <= this); cmd_slots: command queue length (latency <= (cmd_slots - 1) dt_plan); record_every:
    trajectory decimation in ticks; record_frames: keep the measured depth/RGB per recorded tick;
    min_target_px, fit_theta: the default detector's settings; render_method: the ray caster of
    ``ariojax.sim.render.render`` ("fused", default, O(pixels) memory; "mjx", vmapped mjx.ray: the same frames).
    """

    horizon_s: float = 20.0
    dt_plan: float = 0.1
    max_delay_ticks: int = 2
    cmd_slots: int = 4
    record_every: int = 1
    record_frames: bool = False
    min_target_px: int = 3
    fit_theta: bool = True
    render_method: str = "fused"

    @property
    def n_ticks(self) -> int:
        return int(round(self.horizon_s / self.dt_plan))

    def n_sub(self, timestep: float) -> int:
        return int(round(self.dt_plan / timestep))


@pytree_dataclass
class SubstepCarry:
    """The inner ``lax.scan``'s state over one tick's physics substeps: the MJX ``data``, the ``grasp``
    state, the command ``queue`` (``actuation``), the episode's ``metrics`` so far and ``e_prev`` (3,), the
    grasp site's position after the previous substep (the path length's increment)."""

    data: Any
    grasp: GraspState
    queue: Any
    metrics: Any
    e_prev: Any


@pytree_dataclass
class TickCarry:
    """The outer ``lax.scan``'s state from planner tick to tick: ``data``, ``grasp``, ``queue`` and
    ``metrics`` as in :class:`SubstepCarry`, the ``planner``'s PlannerState, ``obs_buffer`` (the ring of the
    last observations, an Observation with a leading axis: the sensor delay), the PRNG ``key`` and
    ``prev_mode`` () int32, the planner's mode at the previous tick."""

    data: Any
    grasp: GraspState
    queue: Any
    metrics: Any
    planner: Any
    obs_buffer: Any
    key: Any
    prev_mode: Any


@pytree_dataclass
class Trajectory:
    """Recorded ticks (leading axis T = n_ticks / record_every).

    t (T,); p_grip (T, 3), p_target (T, 3) world; base (T, 3) [x, y, yaw]; v_p (T, 6), v_att (T, 6),
    v_rep (T, 3) in B0 (world axes); mode, escape_action (T,) int32; d_min (T,); found, close,
    attached (T,) bool; qpos (T, nq), mocap_pos (T, nmocap, 3), mocap_quat (T, nmocap, 4) for
    replay; depth (T, H, W) and rgb (T, H, W, 3) with record_frames, else (T, 0, 0) / (T, 0, 0, 3).
    """

    t: Any
    p_grip: Any
    p_target: Any
    base: Any
    v_p: Any
    v_att: Any
    v_rep: Any
    mode: Any
    escape_action: Any
    d_min: Any
    found: Any
    close: Any
    attached: Any
    qpos: Any
    mocap_pos: Any
    mocap_quat: Any
    depth: Any
    rgb: Any


def check_rollout_inputs(world: World, config: RolloutConfig, scene: Scene, params: PlannerParams) -> None:
    """Host checks the jitted rollout cannot make (static substep count, buffer capacities)."""
    ts = float(world.mj_model.opt.timestep)
    n_sub = config.dt_plan / ts
    if abs(n_sub - round(n_sub)) > 1e-6 or round(n_sub) < 1:
        raise ValueError(f"RolloutConfig.dt_plan = {config.dt_plan} is not a multiple of the model timestep {ts}")
    dtp = np.asarray(jax.device_get(params.dt_plan), float)
    if np.any(np.abs(dtp - config.dt_plan) > 1e-6):
        raise ValueError(f"PlannerParams.dt_plan = {dtp.tolist()} differs from RolloutConfig.dt_plan = "
                         f"{config.dt_plan} (the substep count is static: build the rollout with that dt_plan)")
    delay = np.asarray(jax.device_get(scene.sensor.delay_ticks))
    if np.any(delay < 0) or np.any(delay > config.max_delay_ticks):
        raise ValueError(f"scene.sensor.delay_ticks = {delay.tolist()} outside [0, RolloutConfig.max_delay_ticks"
                         f" = {config.max_delay_ticks}]")
    lat_scene = np.asarray(jax.device_get(scene.cmd_latency), float)
    alpha = np.asarray(jax.device_get(params.alpha), float)
    lat = np.where(lat_scene[..., None] >= 0, lat_scene[..., None], np.reshape(alpha, (1, -1)))
    cap = (config.cmd_slots - 1) * config.dt_plan
    if np.any(lat > cap + 1e-6):
        raise ValueError(f"command latency {float(np.max(lat))} s (scene.cmd_latency or PlannerParams.alpha) "
                         f"exceeds the queue capacity (cmd_slots - 1) dt_plan = {cap} s")


def make_rollout(world: World, camera: CameraParams, config: RolloutConfig = RolloutConfig(),
                 perceive: Callable | None = None) -> Callable:
    """The episode function ``rollout(scene, params, key) -> (Metrics, Trajectory)`` (module docstring).

    ``camera``: the wrist camera's CameraParams at the render resolution (e.g.
    ``ariojax.robot.load_camera_params(width=80, height=60, color_scale=1.0)``): used for the rays and
    passed to ``plan_step``. ``perceive``: (rgb, depth, seg) -> TargetObs.
    """
    m = world.mj_model
    idx = world.index
    robot = world.robot
    n_sub = config.n_sub(float(m.opt.timestep))
    n_ticks = config.n_ticks
    L = config.max_delay_ticks + 1
    if perceive is None:
        perceive = segmentation_perception(world.target_geom, camera, config.min_target_px, config.fit_theta)
    sm = step.step_model(world)
    # gripper surface samples (for min_gripper_clearance), in each gripper geom's frame
    samp_local, samp_rad, samp_geom = [], [], []
    shape_name = {int(v): k for k, v in SHAPES.items()}
    for g in idx.gripper_geoms:
        g = int(g)
        shape = shape_name.get(int(m.geom_type[g]), None)
        if shape is None or m.geom_contype[g] == 0:
            continue
        p, r = surface_samples(shape, m.geom_size[g])
        samp_local.append(p)
        samp_rad.append(r)
        samp_geom.append(np.full(len(p), g))
    samp_local = jnp.asarray(np.concatenate(samp_local), jnp.float32)
    samp_rad = jnp.asarray(np.concatenate(samp_rad), jnp.float32)
    samp_geom = np.concatenate(samp_geom).astype(np.int32)
    robot_geoms = idx.collision_robot_geoms
    gripper_geoms = np.intersect1d(idx.gripper_geoms, robot_geoms)
    rest_geoms = np.setdiff1d(robot_geoms, gripper_geoms)
    obstacle_geoms = world.obstacle_geoms
    obs_shapes = world.spec.obstacle_shapes
    n_obs = world.spec.n_obstacles
    gb = world.grip_body
    site = idx.grip_site
    cam = idx.wrist_cam
    cap_hit = contact_caps.cap_check(m)

    def grip_frame(d) -> GripFrame:
        return GripFrame(pos=d.xpos[gb], rot=d.xmat[gb], quat=d.xquat[gb])

    def rollout(scene: Scene, params: PlannerParams, key):
        model = scene_model(world, scene)
        latency = jnp.where(scene.cmd_latency >= 0, scene.cmd_latency, params.alpha)
        delay = jnp.clip(scene.sensor.delay_ticks, 0, L - 1)

        # initial data: joints from the scene, fingers open, servos at rest
        d = world.data0
        gs = step.initial_grasp()
        poses = step.mocap_poses(sm, scene, 0.0, gs, step.rest_grip())
        d = d.replace(qpos=step.initial_qpos(sm, m.qpos0, scene), qvel=jnp.zeros_like(d.qvel),
                      ctrl=step.initial_ctrl(sm), mocap_pos=poses.pos, mocap_quat=poses.quat,
                      time=jnp.asarray(0.0, d.time.dtype))
        d = mjx.camlight(model, mjx.kinematics(model, d))

        obs_shapes_sizes = scene.obstacles.size

        def measure(met, d, t, e_prev, gs: GraspState, success):
            """The substep's metrics (contacts, clearances, path length) after the step."""
            contacts = mt.contact_flags(d._impl.contact, gripper_geoms, rest_geoms, robot_geoms, obstacle_geoms,
                                        world.table_geom)
            e_pos = d.site_xpos[site]
            samples = d.geom_xpos[samp_geom] + jnp.einsum("pij,pj->pi", d.geom_xmat[samp_geom], samp_local)
            if n_obs:
                c_e, c_g = mt.clearances(e_pos, samples, samp_rad, obs_shapes, obs_shapes_sizes,
                                         d.geom_xpos[obstacle_geoms], d.geom_xmat[obstacle_geoms],
                                         scene.obstacles.active)
            else:
                c_e = c_g = jnp.asarray(mt.NO_OBSTACLE_DIST, jnp.float32)
            return mt.update_substep(met, t, e_pos - e_prev, contacts, c_e, c_g, gs.attached, success,
                                     cap_hit(model, d))

        def substep(c: SubstepCarry, _) -> tuple[SubstepCarry, None]:
            d, gs = c.data, c.grasp
            t = d.time
            qdot, v, w, close = actuation.executing(c.queue, t, params.dt_exec)
            grip = grip_frame(d)
            poses = step.mocap_poses(sm, scene, t, gs, grip)
            ctrl = step.substep_controls(sm, scene, gs, grip, poses, qdot, v, w, close, d.qpos[idx.chain_qpos[0]])
            opening = jnp.min(d.qpos[idx.finger_qpos])  # jaw opening at time t
            d = mjx.step(model, d.replace(ctrl=ctrl, mocap_pos=poses.pos, mocap_quat=poses.quat))
            # after the step, d's kinematics are those at time t (start of the step)
            gs = step.grasp_step(gs, sm, scene, grip_frame(d), poses, opening, close)
            success = step.grasp_success(gs, poses.target_pos, scene.lift_height)
            met = measure(c.metrics, d, t, c.e_prev, gs, success)
            return SubstepCarry(data=d, grasp=gs, queue=c.queue, metrics=met, e_prev=d.site_xpos[site]), None

        def tick(c: TickCarry, i) -> tuple[TickCarry, Trajectory]:
            d, gs, queue, met, key = c.data, c.grasp, c.queue, c.metrics, c.key
            t = d.time
            key, k_depth, k_det = jax.random.split(key, 3)
            poses = step.mocap_poses(sm, scene, t, gs, grip_frame(d))
            d = mjx.camlight(model, mjx.kinematics(model, d.replace(mocap_pos=poses.pos, mocap_quat=poses.quat)))
            frame = render(model, d, cam, camera, method=config.render_method)
            depth = sense_depth(frame.depth, k_depth, scene.sensor)
            target = detection_noise(perceive(frame.rgb, depth, frame.seg), k_det, scene.sensor)
            q = d.qpos[idx.chain_qpos]
            now = Observation(depth=depth, target=target, q=q, t=t, p_ext=scene.p_ext, has_p_ext=scene.has_p_ext)
            slot = i % L
            buf = jax.tree.map(lambda b, x: jnp.where(i == 0, jnp.broadcast_to(x, b.shape), b.at[slot].set(x)),
                               c.obs_buffer, now)
            obs = jax.tree.map(lambda b: b[(i - delay) % L], buf)
            pstate, cmd, info = plan_step(c.planner, obs, params, robot, camera)
            queue = actuation.push(queue, cmd, t + latency, robot)
            e_prev = d.site_xpos[site]
            rec = Trajectory(
                t=t, p_grip=e_prev, p_target=poses.target_pos,
                base=jnp.stack([d.qpos[idx.base_xy_qpos[0]], d.qpos[idx.base_xy_qpos[1]], d.qpos[idx.chain_qpos[0]]]),
                v_p=info.v_p, v_att=info.v_att, v_rep=info.v_rep, mode=cmd.mode, escape_action=info.escape_action,
                d_min=info.d_min, found=obs.target.found, close=cmd.gripper, attached=gs.attached, qpos=d.qpos,
                mocap_pos=poses.pos, mocap_quat=poses.quat,
                depth=depth if config.record_frames else jnp.zeros((0, 0), jnp.float32),
                rgb=frame.rgb if config.record_frames else jnp.zeros((0, 0, 3), jnp.uint8))
            sub, _ = jax.lax.scan(substep, SubstepCarry(data=d, grasp=gs, queue=queue, metrics=met, e_prev=e_prev),
                                  None, length=n_sub)
            met = mt.update_tick(sub.metrics, c.prev_mode, cmd.mode, obs.target.found, info.sanitized)
            return TickCarry(data=sub.data, grasp=sub.grasp, queue=sub.queue, metrics=met, planner=pstate,
                             obs_buffer=buf, key=key, prev_mode=cmd.mode), rec

        empty = Observation(depth=jnp.zeros((L, camera.height, camera.width), jnp.float32),
                            target=jax.tree.map(lambda x: jnp.broadcast_to(x, (L,) + jnp.shape(x)),
                                                empty_target(camera)),
                            q=jnp.zeros((L, 6), jnp.float32), t=jnp.zeros(L, jnp.float32),
                            p_ext=jnp.zeros((L, 6), jnp.float32), has_p_ext=jnp.zeros(L, bool))
        pstate = init_state(robot)
        carry = TickCarry(data=d, grasp=gs, queue=actuation.empty_queue(config.cmd_slots),
                          metrics=mt.initial_metrics(), planner=pstate, obs_buffer=empty, key=key,
                          prev_mode=jnp.asarray(pstate.mode, jnp.int32))
        carry, recs = jax.lax.scan(tick, carry, jnp.arange(n_ticks))
        recs = jax.tree.map(lambda x: x[::config.record_every], recs)
        return carry.metrics, recs

    return rollout
