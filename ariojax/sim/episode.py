"""Host: one closed-loop episode from a scenario file, with its outputs (``ariojax run``).

``run_episode(scenario, out, ...)`` loads the scenario (a family file or a shipped family's name; one scene is
sampled with the seed, :func:`load_scenario`; a family of fixed values is a single scene), validates it, compiles the
rollout (JAX's persistent compilation cache under ~/.cache/ariojax/jax), runs it, and writes
``metrics.json`` (metrics, timings, settings), ``trajectory.npz`` (the recorded ticks),
``trajectory.png`` (``plot``), ``episode.mcap`` (the Foxglove view of every tick, :func:`publish_episode`)
and, with ``video``, ``episode.gif`` (``video``). With a live server (``ariojax run --live``) the same
channels are served on Foxglove's WebSocket protocol as the episode is played back in (scaled) real
time: the rollout itself is one compiled call, so its ticks are published once it returns.

The episode channels are ``ariojax.viz``'s Foxglove topics (the wrist camera's measured depth and RGB
when frames are recorded, calibration, ``/tf`` from the recorded joints, the simulator's bodies, the
target's pose (its body, world frame), the markers of C and V_att, V_rep, V_p, the mode log) and two
JSON channels: ``/ariojax/episode`` (once: scenario, seed, resolution, parameters) and ``/ariojax/tick``
(every tick: mode and escape action, V_att, V_rep, V_p, d_min, found, the gripper command, attached,
and the joint-rate command where the trajectory records one).
"""

from __future__ import annotations

import dataclasses
import json
import resource
import time
from pathlib import Path
from typing import TYPE_CHECKING

import jax
import numpy as np

if TYPE_CHECKING:   # (the simulator is imported where an episode is loaded or built)
    from ariojax.scenario import Family
    from ariojax.sim.rollout import RolloutConfig
    from ariojax.sim.scene import Scene, SceneSpec

CACHE_DIR = Path.home() / ".cache" / "ariojax" / "jax"
RUN_WIDTH, RUN_HEIGHT = 80, 60   # the depth image size of a single episode unless given


def episode_live_server(host: str = "127.0.0.1", port: int = 8765):
    """A Foxglove WebSocket server with the episode channels (``ariojax run --live``)."""
    from ariojax.viz import LiveServer
    return LiveServer(EPISODE_SCHEMAS, host=host, port=port)


def enable_compilation_cache(path: Path = CACHE_DIR) -> Path:
    """Turn on JAX's persistent compilation cache at ``path`` (created if missing), unless a cache
    directory is already configured (e.g. by the test suite), which is then kept and returned."""
    current = jax.config.jax_compilation_cache_dir
    if current:
        return Path(current)
    path.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    return path


def cpu_seconds() -> float:
    """User + system CPU time of this process so far, s."""
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


@dataclasses.dataclass(frozen=True)
class EpisodeScene:
    """One scene of a family for a single episode: the family, the Scene (unbatched), the RolloutConfig, the
    depth image size, the seed and the file it came from."""

    family: Family
    scene: Scene
    config: RolloutConfig
    width: int
    height: int
    seed: int
    source: str

    @property
    def spec(self) -> SceneSpec:
        return self.family.scene_spec


def load_scenario(name: str | Path, robot, seed: int = 0, width: int | None = None, height: int | None = None,
                  horizon_s: float | None = None) -> EpisodeScene:
    """Scene 0 of seed ``seed`` of a family file or shipped family name (a family of fixed values: its one
    scene); the family's horizon unless ``horizon_s``, RUN_WIDTH x RUN_HEIGHT unless given."""
    from ariojax.scenario import family_key, load_family, resolve_family_path, sample
    from ariojax.sim.rollout import RolloutConfig
    from ariojax.sim.scene import index_scene

    path = resolve_family_path(name)
    fam = load_family(path)
    scene = index_scene(sample(fam, family_key(seed, fam), 1, robot), 0)
    config = RolloutConfig(horizon_s=float(fam.horizon_s if horizon_s is None else horizon_s),
                           max_delay_ticks=max(RolloutConfig.max_delay_ticks, int(scene.sensor.delay_ticks)))
    return EpisodeScene(fam, scene, config, width or RUN_WIDTH, height or RUN_HEIGHT, seed, str(path))


_VEC = {"type": "array", "items": {"type": ["number", "null"]}}
TOPIC_EPISODE = "/ariojax/episode"
TOPIC_TICK = "/ariojax/tick"
EPISODE_FILE = "episode.mcap"
EPISODE_SCHEMAS = {
    TOPIC_EPISODE: {"title": "ariojax.Episode", "description": "One MJX episode: scenario, seed, settings",
                    "type": "object", "properties": {
                        "scenario": {"type": "string"}, "seed": {"type": "integer"},
                        "resolution": {"type": "string"}, "horizon_s": {"type": "number"},
                        "params_toml": {"type": "string"}, "frames": {"type": "boolean"}}},
    TOPIC_TICK: {"title": "ariojax.Tick", "description": "One planner tick of an MJX episode", "type": "object",
                 "properties": {
                     "t": {"type": "number"}, "mode": {"type": "integer"}, "mode_name": {"type": "string"},
                     "escape_action": {"type": "integer"}, "escape_action_name": {"type": "string"},
                     "v_att": _VEC, "v_rep": _VEC, "v_p": _VEC, "d_min": {"type": ["number", "null"]},
                     "found": {"type": "boolean"}, "attached": {"type": "boolean"}, "base": _VEC,
                     "p_grip": _VEC, "p_target": _VEC, "command": {"type": "object", "description":
                                                                   "gripper close, V_p; qdot/wheels if recorded"}}},
}


def publish_episode(channels, traj, world, scene, robot, camera, params, header: dict, speed: float | None = None,
                    sleep=time.sleep, clock=time.monotonic) -> int:
    """Log every recorded tick of ``traj`` (host arrays) on ``channels`` (``viz.SessionChannels`` with
    EPISODE_SCHEMAS): the header, then per tick the messages of the module docstring; ``speed``: play
    back at ``speed`` x real time (None: as fast as possible). Returns the number of ticks."""
    import mujoco

    from ariojax import viz
    from ariojax.sim.scene import scene_mj_model

    tr = {k: np.asarray(v) for k, v in vars(traj).items()}
    n = int(tr["t"].shape[0])
    frames = tr["depth"].ndim == 3 and tr["depth"].shape[1] > 0
    idx = world.index
    qs = tr["qpos"][:, idx.chain_qpos]
    xy = tr["qpos"][:, idx.base_xy_qpos]
    links = viz.link_frames(qs, robot)
    model = scene_mj_model(world, scene)
    data = mujoco.MjData(model)
    channels.log(TOPIC_EPISODE, 0.0, dict(header, frames=bool(frames)))
    last, t_wall0 = None, clock()
    for i in range(n):
        t = float(tr["t"][i])
        if speed is not None:
            ahead = t_wall0 + t / speed - clock()
            if ahead > 0:
                sleep(ahead)
        data.qpos[:] = tr["qpos"][i]
        data.mocap_pos[:] = tr["mocap_pos"][i]
        data.mocap_quat[:] = tr["mocap_quat"][i]
        mujoco.mj_kinematics(model, data)
        objects = viz.scene_objects(model, data, world)
        frame = (links[0][i], links[1][i])
        mode, act = int(tr["mode"][i]), int(tr["escape_action"][i])
        command = {"gripper": bool(tr["close"][i]), "v_p": tr["v_p"][i]}
        for name in ("qdot", "wheels"):   # joint-level commands, where the trajectory records them
            if name in tr:
                command[name] = tr[name][i]
        channels.log(TOPIC_TICK, t, {
            "t": t, "mode": mode, "escape_action": act, **viz.mode_names(mode, act), "v_att": tr["v_att"][i],
            "v_rep": tr["v_rep"][i], "v_p": tr["v_p"][i], "d_min": tr["d_min"][i], "found": bool(tr["found"][i]),
            "attached": bool(tr["attached"][i]), "base": tr["base"][i], "p_grip": tr["p_grip"][i],
            "p_target": tr["p_target"][i], "command": command})
        if frames:
            channels.log(viz.TOPIC_DEPTH, t, viz.raw_image(tr["depth"][i], "32FC1", t))
            channels.log(viz.TOPIC_COLOR, t, viz.raw_image(tr["rgb"][i], "rgb8", t))
        channels.log(viz.TOPIC_CALIBRATION, t, viz.calibration(camera, t))
        channels.log(viz.TOPIC_COLOR_CALIBRATION, t, viz.calibration(camera, t, color=True))
        channels.log(viz.TOPIC_TF, t, viz.frame_transforms(t, xy[i], qs[i], robot, frame))
        target = next((o for o in objects if o.name == "target"), None)
        if target is not None:
            channels.log(viz.TOPIC_TARGET, t, viz.pose_in_frame(t, viz.FRAME_WORLD, target.pos, target.rot))
        channels.log(viz.TOPIC_MARKERS, t, viz.planner_markers(t, params, np.asarray(robot.e_cam), frame[0][6],
                                                               tr["v_att"][i], tr["v_rep"][i], tr["v_p"][i]))
        channels.log(viz.TOPIC_SCENE, t, viz.scene_update(t, objects))
        if (mode, act) != last:
            channels.log(viz.TOPIC_PLANNER_LOG, t, viz.mode_log(t, mode, act))
            last = (mode, act)
    return n


def write_episode_log(out: Path, traj, world, scene, robot, camera, params, header: dict, live=None,
                      speed: float | None = None) -> Path:
    """``out/episode.mcap`` of an episode (:func:`publish_episode`), through the crash-safe MCAP writer
    (``ariojax.mcaplog``, as the robot's session logs); with ``live`` (an ``ariojax.viz.LiveServer`` of
    EPISODE_SCHEMAS) its clients get the same messages, played back at ``speed`` x real time."""
    # the Foxglove SDK and mcap are imported when a log is written, not with the simulator
    from ariojax import viz
    from ariojax.mcaplog import McapWriter

    channels = viz.SessionChannels(EPISODE_SCHEMAS) if live is None else live.channels
    writer = McapWriter(out, EPISODE_FILE, fsync=False, channels=channels)
    try:
        publish_episode(channels, traj, world, scene, robot, camera, params, header, speed=speed)
    except BaseException:
        writer.abort()
        raise
    finally:
        if live is None:
            channels.close()
    writer.close()
    return writer.path


def metrics_table(metrics: dict) -> str:
    """A short two-column text table of the metrics."""
    keys = ["clean_success", "success", "t_grasp", "contact_before_grasp", "contact_after_grasp", "ever_attached",
            "gripper_contact", "robot_contact", "table_contact",
            "min_clearance", "min_gripper_clearance", "escapes_triggered", "escapes_resolved", "path_length",
            "final_mode_name", "frames_found"]
    rows = []
    for k in keys:
        v = metrics[k]
        rows.append((k, f"{v:.4f}" if isinstance(v, float) else str(v)))
    w = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:<{w}}  {v}" for k, v in rows)


def episode_program(sc, params, frames: bool = True):
    """(RolloutConfig, World, CameraParams, jitted rollout) of ``ariojax run``'s episode of scenario ``sc``
    under ``params`` (the planner period from params; ``frames``: record the wrist camera's frames). The
    scene and the inputs are validated before the rollout is built (a bad scene costs no compile)."""
    from ariojax.robot import load_camera_params
    from ariojax.sim.rollout import check_rollout_inputs, make_rollout
    from ariojax.sim.scene import build_world
    from ariojax.sim.validate import validate_scenes

    config = dataclasses.replace(sc.config, record_frames=bool(frames), dt_plan=float(params.dt_plan))
    world = build_world(sc.spec)
    validate_scenes(world, sc.scene)
    check_rollout_inputs(world, config, sc.scene, params)
    camera = load_camera_params(width=sc.width, height=sc.height, color_scale=1.0)
    return config, world, camera, jax.jit(make_rollout(world, camera, config))


def run_episode(scenario_path: str | Path, out: str | Path, seed: int = 0,
                params_path: str | Path | None = None, video: bool = False, width: int | None = None,
                height: int | None = None, horizon_s: float | None = None, log=print, frames: bool = True,
                live=None, live_speed: float | None = 1.0) -> dict:
    """Run one episode and write its outputs (module docstring); returns the metrics.json dict.

    ``frames``: record the wrist camera's frames (the MCAP's images; always with ``video``); ``live``: an
    ``ariojax.viz.LiveServer`` with EPISODE_SCHEMAS (:func:`episode_live_server`) that serves the
    episode at ``live_speed`` x real time (None: at once)."""
    from ariojax.params import load_params, params_to_toml
    from ariojax.robot import load_robot_params
    from ariojax.sim import plot
    from ariojax.sim.metrics import metrics_to_dict
    from ariojax.sim.scene import scene_mj_model

    enable_compilation_cache()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    robot = load_robot_params()
    sc = load_scenario(scenario_path, robot, seed, width, height, horizon_s)
    params = load_params(params_path)
    t0 = time.perf_counter()
    config, world, camera, rollout = episode_program(sc, params, frames=bool(video or frames))
    key = jax.random.PRNGKey(seed)
    t_build = time.perf_counter() - t0
    t0, c0 = time.perf_counter(), cpu_seconds()
    compiled = rollout.lower(sc.scene, params, key).compile()
    t_compile, c_compile = time.perf_counter() - t0, cpu_seconds() - c0
    t0, c0 = time.perf_counter(), cpu_seconds()
    met, traj = compiled(sc.scene, params, key)
    jax.block_until_ready(met)
    t_run, c_run = time.perf_counter() - t0, cpu_seconds() - c0
    metrics = metrics_to_dict(met)
    log(metrics_table(metrics))
    log(f"episode {config.horizon_s:g} s at {sc.width}x{sc.height}: compile {t_compile:.1f} s "
        f"(CPU {c_compile:.1f} s), run {t_run:.2f} s (CPU {c_run:.2f} s) on {jax.devices()[0].device_kind}")
    result = {"scenario": str(scenario_path), "seed": seed, "resolution": f"{sc.width}x{sc.height}",
              "horizon_s": config.horizon_s, "metrics": metrics,
              "timing": {"build_s": t_build, "compile_s": t_compile, "run_s": t_run,
                         "compile_cpu_s": c_compile, "run_cpu_s": c_run, "device": jax.devices()[0].device_kind},
              "params_toml": params_to_toml(params)}
    (out / "metrics.json").write_text(json.dumps(result, indent=2))
    tr = {k: np.asarray(jax.device_get(v)) for k, v in vars(traj).items() if k not in ("depth", "rgb")}
    np.savez_compressed(out / "trajectory.npz", **tr)
    plot.plot_trajectory(traj, out / "trajectory.png", title=f"{Path(scenario_path).name} (seed {seed}): "
                         f"{'success' if metrics['success'] else 'no grasp'}",
                         bodies=plot.scene_bodies(world, sc.scene), t_first_contact=metrics["t_first_contact"])
    host_traj = jax.tree.map(lambda x: np.asarray(jax.device_get(x)), traj)
    header = {"scenario": str(scenario_path), "seed": int(seed), "resolution": f"{sc.width}x{sc.height}",
              "horizon_s": float(config.horizon_s), "params_toml": result["params_toml"]}
    if live is not None:
        log(f"live: playing the episode back on {live.url}")
    write_episode_log(out, host_traj, world, sc.scene, robot, camera, params, header, live=live,
                      speed=live_speed if live is not None else None)
    if video:
        from ariojax.sim.video import episode_video
        episode_video(traj, scene_mj_model(world, sc.scene), out / "episode.gif", fps=1.0 / config.dt_plan,
                      d_max=float(sc.scene.sensor.d_max))
    log(f"wrote {out}/metrics.json, trajectory.npz, trajectory.png, {EPISODE_FILE}" + (", episode.gif" if video else ""))
    return result
