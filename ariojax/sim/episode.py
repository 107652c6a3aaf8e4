"""Host: one closed-loop episode from a scenario file, with its outputs (``ariojax run``).

``run_episode(scenario, out, ...)`` loads the scenario (a fixed-valued file, ``ariojax.sim.scenario``,
or a family file with a ``[family]`` table, sampled once with the seed), validates it, compiles the
rollout (JAX's persistent compilation cache under ~/.cache/ariojax/jax), runs it, and writes
``metrics.json`` (metrics, timings, settings), ``trajectory.npz`` (the recorded ticks),
``trajectory.png`` (``plot``) and, with ``video``, ``episode.gif`` (``video``).
"""

from __future__ import annotations

import json
import resource
import time
from pathlib import Path

import jax
import numpy as np

from ariojax.params import read_toml

CACHE_DIR = Path.home() / ".cache" / "ariojax" / "jax"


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


def load_any_scenario(path: str | Path, robot, seed: int = 0, width: int | None = None,
                      height: int | None = None, horizon_s: float | None = None):
    """(Scenario of ``ariojax.sim.scenario``) from a fixed file or one sample of a family file."""
    import dataclasses

    from ariojax.params import PlannerParams
    from ariojax.sim.rollout import RolloutConfig
    from ariojax.sim.scenario import Scenario, parse_scenario
    from ariojax.sim.scene import index_scene

    path = Path(path)
    data = read_toml(path, "scenario")
    if "family" in data:
        from ariojax.scenario import family_from_mapping, family_key, sample
        fam = family_from_mapping(data, str(path))
        scene = index_scene(sample(fam, family_key(seed, fam), 1, robot), 0)
        sc = Scenario(spec=fam.scene_spec, scene=scene, config=RolloutConfig(horizon_s=float(fam.horizon_s)),
                      params=PlannerParams(), width=80, height=60, seed=seed, source=str(path))
    else:
        sc = parse_scenario(data, robot, str(path))
    cfg = sc.config
    if horizon_s is not None:
        cfg = dataclasses.replace(cfg, horizon_s=float(horizon_s))
    return dataclasses.replace(sc, config=cfg, width=width or sc.width, height=height or sc.height)


def metrics_table(metrics: dict) -> str:
    """A short two-column text table of the metrics."""
    keys = ["success", "t_grasp", "ever_attached", "gripper_contact", "robot_contact", "table_contact",
            "min_clearance", "min_gripper_clearance", "escapes_triggered", "escapes_resolved", "path_length",
            "final_mode_name", "frames_found"]
    rows = []
    for k in keys:
        v = metrics[k]
        rows.append((k, f"{v:.4f}" if isinstance(v, float) else str(v)))
    w = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:<{w}}  {v}" for k, v in rows)


def run_episode(scenario_path: str | Path, out: str | Path, seed: int | None = None,
                params_path: str | Path | None = None, video: bool = False, width: int | None = None,
                height: int | None = None, horizon_s: float | None = None, log=print) -> dict:
    """Run one episode and write its outputs (module docstring); returns the metrics.json dict."""
    import dataclasses

    from ariojax.params import load_params, params_to_toml
    from ariojax.robot import load_camera_params, load_robot_params
    from ariojax.sim import plot
    from ariojax.sim.metrics import metrics_to_dict
    from ariojax.sim.rollout import check_rollout_inputs, make_rollout
    from ariojax.sim.scene import build_world, compile_scene
    from ariojax.sim.validate import validate_scenes

    enable_compilation_cache()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    robot = load_robot_params()
    sc = load_any_scenario(scenario_path, robot, 0 if seed is None else seed, width, height, horizon_s)
    seed = sc.seed if seed is None else seed
    params = load_params(params_path, base=sc.params)
    config = dataclasses.replace(sc.config, record_frames=bool(video), dt_plan=float(params.dt_plan))
    t0 = time.perf_counter()
    world = build_world(sc.spec)
    validate_scenes(world, sc.scene)
    check_rollout_inputs(world, config, sc.scene, params)
    camera = load_camera_params(width=sc.width, height=sc.height, color_scale=1.0)
    rollout = jax.jit(make_rollout(world, camera, config))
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
                         f"{'success' if metrics['success'] else 'no grasp'}")
    if video:
        from ariojax.sim.video import episode_video
        episode_video(traj, compile_scene(world, sc.scene), out / "episode.gif", fps=1.0 / config.dt_plan,
                      d_max=float(sc.scene.sensor.d_max))
    log(f"wrote {out}/metrics.json, trajectory.npz, trajectory.png" + (", episode.gif" if video else ""))
    return result
