"""Batch robustness sweeps: many randomized closed-loop episodes per family, resumable, sharded.

``run_sweep`` samples each family's scenes (``ariojax.scenario.sample``), runs them through the MJX
closed loop (``ariojax.sim.rollout``; ``plan_step`` inside, never reimplemented) in chunks, and writes
one Parquet row per episode: family, seed, scene index, scene parameters, planner parameters, metrics.

- Determinism: scene ``i`` of a family is sampled from ``fold_in(family_key(seed), i)`` and simulated
  with its own key, so the rows do not depend on the chunk size, the number of devices, or on
  whether the run was interrupted.
- Resume: every chunk is a Parquet file written atomically; rerunning the same command skips the
  chunks on disk that pass the resume check (a run killed mid-chunk loses that chunk only). The
  manifest pins the configuration and the code versions, and the run directory is locked
  (``ariojax.results``).
- Sharding: the scene axis of a chunk is split over all local devices with ``jax.sharding``
  (chunk sizes are rounded to a multiple of the device count; one device works the same way).
- All families of one sweep share one compiled model (``scenario.merged_spec``) and, when their
  horizons agree, one compiled rollout.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import math
import time
from pathlib import Path
from typing import Callable, Iterable, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

from ariojax import results, scenario as sc
from ariojax.params import PlannerParams, params_to_toml, replace
from ariojax.robot import load_camera_params

CPU_CHUNK = 16          # scenes per chunk on CPU (compile and memory stay small)
GPU_MEM_FRACTION = 0.5  # share of free accelerator memory one chunk may take


@dataclasses.dataclass(frozen=True)
class SweepConfig:
    """What a sweep runs (host settings; hashed into the manifest)."""

    families: tuple[str, ...]
    n: int
    seed: int = 0
    width: int = 80
    height: int = 60
    chunk: int | None = None
    horizon_s: float | None = None      # override every family's horizon (e.g. a quick demo)
    max_geom_pairs: int | None = None     # SceneSpec.max_geom_pairs: MJX broad-phase cap (0 = none, None = auto)
    max_contact_points: int | None = None  # SceneSpec.max_contact_points: MJX solver-row cap (0 = none, None = auto)
    recheck: bool = True                # with caps: rerun the flagged episodes on the uncapped model

    def __post_init__(self):
        if self.n < 1:
            raise ValueError(f"--n must be >= 1, got {self.n}")
        if not 0 <= self.seed < 2**32:
            raise ValueError(f"--seed must be in [0, 2**32), got {self.seed}")
        if self.horizon_s is not None and not (math.isfinite(self.horizon_s) and self.horizon_s > 0):
            raise ValueError(f"--horizon must be a finite number of seconds > 0, got {self.horizon_s}")
        if self.width < 4 or self.height < 3:
            raise ValueError(f"resolution {self.width}x{self.height} is too small (at least 4x3)")
        if self.chunk is not None and self.chunk < 1:
            raise ValueError(f"--chunk must be >= 1, got {self.chunk}")
        if self.max_geom_pairs is not None and self.max_geom_pairs < 0:
            raise ValueError(f"--max-geom-pairs must be >= 0 (0 = every contact pair), got {self.max_geom_pairs}")
        if self.max_contact_points is not None and self.max_contact_points < 0:
            raise ValueError(f"--max-contact-points must be >= 0 (0 = every contact), got {self.max_contact_points}")


GPU_CAPS = (8, 16)   # (max_geom_pairs, max_contact_points) of an auto sweep on a GPU (docs/benchmarks.md:
                     # 1.8x at 160x120 x 4096 on an H100, 1 % of dynamic_obstacle episodes flagged and rerun)


def sweep_caps(config: SweepConfig, platform: str | None = None, manifest: dict | None = None) -> tuple[int, int]:
    """The sweep's (max_geom_pairs, max_contact_points): the config's, or where it says None (auto)
    the caps of the run being resumed (``manifest``: its ``results.read_manifest``; a run directory
    begun on a GPU resumes on a CPU as it began), else GPU_CAPS on a GPU and none on a CPU (there the
    caps gain little and the recheck's extra compile costs minutes)."""
    if manifest is not None:   # (a cap absent from the manifest was off)
        prev = manifest.get("config", {})
        auto = (int(prev.get("max_geom_pairs", 0)), int(prev.get("max_contact_points", 0)))
    else:
        auto = GPU_CAPS if (platform or jax.default_backend()) == "gpu" else (0, 0)
    gp = auto[0] if config.max_geom_pairs is None else config.max_geom_pairs
    cp = auto[1] if config.max_contact_points is None else config.max_contact_points
    return int(gp), int(cp)


def file_digest(path: str | Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]


FUSED_BYTES_PER_PIXEL = 100  # fused caster: device bytes per depth pixel of one scene in flight
SCENE_BYTES = 100_000        # per scene besides the frame (physics data, planner state, metrics)


def per_scene_bytes(width: int, height: int, n_geoms: int, render_method: str = "fused") -> int:
    """Peak device memory of one scene in flight, about 2x what was measured (margin).

    Measured (benchmarks/results/gpu_*.jsonl), full 20 s rollouts with 28 geoms and the fused caster: on
    an H100 at 160x120, 0.87 MB a scene (XLA memory analysis, batch 4096) and 1.1 MB (peak bytes in use,
    batch 10000); on an H200, 0.79-0.96 MB at 160x120 (batches 256-4096) and 0.22 MB at 80x60. So the
    memory goes with the pixel count, 46-58 bytes a pixel, with almost nothing per scene besides. The
    vmapped ``mjx.ray`` frame alone took 8.1 MB a scene, because it materialises geoms x pixels.
    Fused: FUSED_BYTES_PER_PIXEL x pixels + SCENE_BYTES (2.0 MB at 160x120, 0.58 MB at 80x60); "mjx":
    24 bytes x geoms x pixels + 4 MB (16.9 MB at 160x120 with 28 geoms)."""
    px = width * height
    if render_method == "mjx":
        return int(px * n_geoms * 4 * 6 + 4e6)
    return int(px * FUSED_BYTES_PER_PIXEL + SCENE_BYTES)


def auto_chunk(n: int, n_devices: int, width: int, height: int, n_geoms: int, render_method: str = "fused") -> int:
    """Scenes per chunk: sized to the accelerator's free memory, CPU_CHUNK on CPU; a device multiple."""
    dev = jax.devices()[0]
    if dev.platform == "cpu":
        c = CPU_CHUNK
    else:
        stats = dev.memory_stats() or {}
        free = stats.get("bytes_limit", 16e9) - stats.get("bytes_in_use", 0)
        c = int(GPU_MEM_FRACTION * free * n_devices // per_scene_bytes(width, height, n_geoms, render_method))
        c = max(1, min(c, 16384 * n_devices))
    c = min(c, max(n, 1))
    return int(math.ceil(c / n_devices) * n_devices)


def param_columns(params: PlannerParams) -> dict[str, float]:
    """The planner parameters of a run, one column each (prefix ``p_``)."""
    return {f"p_{f.name}": float(np.asarray(getattr(params, f.name)))
            for f in dataclasses.fields(params) if not f.metadata.get("static")}


def scene_columns(scenes) -> dict[str, np.ndarray]:
    """The sampled parameters of each scene worth filtering on (prefix ``s_``)."""
    g = lambda x: np.asarray(jax.device_get(x))  # noqa: E731
    p0 = g(scenes.target.path.p0)
    act = g(scenes.obstacles.active)
    cols = {"s_target_x": p0[:, 0], "s_target_y": p0[:, 1], "s_target_z": p0[:, 2],
            "s_target_motion": g(scenes.target.path.kind), "s_target_speed": g(scenes.target.path.speed),
            "s_n_obstacles": act.sum(axis=1) if act.ndim == 2 else np.zeros(len(p0), int),
            "s_base_yaw": g(scenes.base)[:, 2]}
    for f in ("noise_k", "drop_p", "uv_noise_px", "miss_p", "delay_ticks"):
        cols[f"s_{f}"] = g(getattr(scenes.sensor, f))
    return cols


def metric_columns(metrics) -> dict[str, np.ndarray]:
    return {k: np.asarray(jax.device_get(v)) for k, v in vars(metrics).items()}


def _mesh() -> Mesh:
    return Mesh(np.array(jax.devices()), ("scenes",))


def make_batch_runner(world, camera, horizon_s: float, dt_plan: float, params_batched: bool = False):
    """jit(vmap(rollout)) over (scenes, keys), params shared (or batched on axis 0 with the scenes)."""
    from ariojax.sim.rollout import RolloutConfig, make_rollout

    cfg = RolloutConfig(horizon_s=horizon_s, dt_plan=dt_plan)
    cfg = dataclasses.replace(cfg, record_every=max(cfg.n_ticks, 1))
    rollout = make_rollout(world, camera, cfg)

    def episode(scene, params, key):
        metrics, _ = rollout(scene, params, key)
        return metrics

    return jax.jit(jax.vmap(episode, in_axes=(0, 0 if params_batched else None, 0))), cfg


@functools.lru_cache(maxsize=8)
def scene_world(spec):
    """``build_world(spec)``, once a process per scene model (host object shared by the runners)."""
    from ariojax.sim.scene import build_world

    return build_world(spec)


@functools.lru_cache(maxsize=8)
def sweep_runner(spec, camera, horizon_s: float, dt_plan: float, params_batched: bool = False):
    """(world, jitted batch runner, RolloutConfig) of one scene model, camera and horizon, built once a
    process: a resumed or repeated sweep or search (tests, notebooks) reuses the compiled executable."""
    world = scene_world(spec)
    return (world, *make_batch_runner(world, camera, horizon_s, dt_plan, params_batched))


def shard(tree, mesh: Mesh):
    """Put a batch pytree on the mesh, split along its leading (scene) axis."""
    sharding = NamedSharding(mesh, P("scenes"))
    return jax.device_put(tree, sharding)


def is_out_of_memory(err: BaseException) -> bool:
    """An XLA allocation failure (the device could not hold the chunk)."""
    msg = str(err)
    return "RESOURCE_EXHAUSTED" in msg or "out of memory" in msg.lower()


def run_chunk(fn: Callable, batch: tuple, size: int, n_dev: int, put: Callable,
              log: Callable[[str], None] = print):
    """``fn(*batch)`` (a jitted batch runner) on the pytrees ``batch``, each padded to ``size`` along axis 0
    and placed by ``put``; the output as NumPy, cut back to the batch's own length.

    If the device runs out of memory, the batch is split in two halves, each padded to half the size
    (rounded to a device multiple, one more compile), recursively down to ``n_dev`` scenes. An episode
    does not depend on its batch (tests/test_sweep.py), so the rows are the same either way.
    """
    count = int(jax.tree.leaves(batch[0])[0].shape[0])
    try:
        out = fn(*(put(pad_to(b, size)) for b in batch))
        return jax.tree.map(lambda x: np.asarray(jax.device_get(x))[:count], out)
    except Exception as err:  # noqa: BLE001 - only an allocation failure is handled; the rest re-raised
        if not is_out_of_memory(err) or size <= n_dev:
            raise
    half = int(math.ceil(size / 2 / n_dev) * n_dev)
    log(f"sweep: a chunk of {size} scenes did not fit in device memory; running it as chunks of {half} "
        "(pass a smaller --chunk to skip this retry)")
    parts = [run_chunk(fn, tuple(jax.tree.map(lambda x: x[a:a + half], b) for b in batch), half, n_dev, put, log)
             for a in range(0, count, half)]
    return jax.tree.map(lambda *xs: np.concatenate(xs, axis=0), *parts)


RECHECK_SHARE = 64  # flagged episodes of a chunk are rerun in batches of chunk / RECHECK_SHARE (one compile;
                    # on a GPU a small batch costs about what a big one does, so keep it small)


def recheck_flagged(metrics, batch: tuple, run_exact: Callable, size: int, n_dev: int, put: Callable,
                    log: Callable[[str], None] = print):
    """Rerun the episodes a contact cap may have changed (``contact_cap_substeps > 0``) with
    ``run_exact`` (the uncapped model's runner), ``size`` scenes a call; return (metrics with their rows
    replaced, (n,) bool: which rows were rerun). ``batch``: the chunk's (scenes, keys)."""
    flagged = np.flatnonzero(np.asarray(metrics.contact_cap_substeps) > 0)
    rerun = np.zeros(len(np.asarray(metrics.contact_cap_substeps)), bool)
    if flagged.size == 0:
        return metrics, rerun
    rerun[flagged] = True
    parts = []
    for a in range(0, flagged.size, size):
        idx = flagged[a:a + size]
        parts.append(run_chunk(run_exact, tuple(jax.tree.map(lambda x, i=idx: x[i], b) for b in batch),
                               size, n_dev, put, log))
    exact = jax.tree.map(lambda *xs: np.concatenate(xs, axis=0), *parts)

    def put_rows(full, ex):
        out = np.array(full)   # a copy
        out[flagged] = ex
        return out
    return jax.tree.map(put_rows, metrics, exact), rerun


def episode_keys(fam_key, start: int, n: int):
    """The physics/sensor key of each episode (a stream apart from the sampling keys)."""
    return sc.scene_keys(jax.random.fold_in(fam_key, 0x5EED), n, start)


def pad_to(tree, n: int):
    """Pad a batch pytree to ``n`` along axis 0 by repeating its last entry."""
    def f(x):
        k = n - x.shape[0]
        return x if k == 0 else jnp.concatenate([x, jnp.repeat(x[-1:], k, axis=0)], axis=0)
    return jax.tree.map(f, tree)


def sweep_spec(config: SweepConfig, families, manifest: dict | None = None) -> "sc.SceneSpec":
    """The scene model layout of a sweep: every family's obstacles (``merged_spec``) and the contact
    caps (``sweep_caps``; ``manifest``: the run being resumed, if any)."""
    gp, cp = sweep_caps(config, manifest=manifest)
    return dataclasses.replace(sc.merged_spec(families), max_geom_pairs=gp, max_contact_points=cp)


def run_sweep(config: SweepConfig, out: str | Path, params: PlannerParams | None = None,
              progress: bool = True, stop_after_chunks: int | None = None,
              log: Callable[[str], None] = print, validate: bool = True, allow_version_change: bool = False):
    """Run (or resume) a sweep into ``out``; return the episode table (pandas DataFrame).

    ``stop_after_chunks`` stops after that many newly computed chunks (tests use it to simulate an
    interrupted run). ``allow_version_change``: resume a run begun with other code versions
    (``results.open_run_dir``). The run directory is locked while this runs.
    """
    try:
        return _run_sweep(config, out, params, progress, stop_after_chunks, log, validate, allow_version_change)
    finally:
        results.release_run_dir(out)


def _run_sweep(config, out, params, progress, stop_after_chunks, log, validate, allow_version_change):
    from ariojax.robot import load_robot_params

    params = PlannerParams() if params is None else params
    families = sc.load_families(config.families, "sweep")
    for fam in families:   # chunk files are named after the families
        results.check_name(fam.name, f"{fam.source}: family")
    robot = load_robot_params()
    out = Path(out)
    prev = results.read_manifest(out)
    spec = sweep_spec(config, families, prev)
    n_dev = len(jax.devices())
    manifest_cfg = {"families": {f.name: file_digest(p) for f, p in zip(families, config.families)},
                    "n": config.n, "seed": config.seed, "resolution": f"{config.width}x{config.height}",
                    "horizon_s": config.horizon_s, "params": params_to_toml(params)}
    if spec.max_geom_pairs:   # (absent when off: run dirs of earlier versions still resume)
        manifest_cfg["max_geom_pairs"] = spec.max_geom_pairs
    if spec.max_contact_points:
        manifest_cfg["max_contact_points"] = spec.max_contact_points
    capped = bool(spec.max_geom_pairs or spec.max_contact_points)
    if capped and not config.recheck:
        manifest_cfg["recheck"] = False
    chunk = config.chunk or (prev or {}).get("config", {}).get("chunk")
    if chunk is None:
        n_geoms = 24 + spec.n_obstacles
        chunk = auto_chunk(config.n, n_dev, config.width, config.height, n_geoms)
    chunk = int(math.ceil(chunk / n_dev) * n_dev)
    manifest_cfg["chunk"] = chunk
    results.open_run_dir(out, manifest_cfg, allow_version_change=allow_version_change, log=log)

    camera = load_camera_params(width=config.width, height=config.height)
    mesh = _mesh()
    pcols = param_columns(params)
    n_chunks = math.ceil(config.n / chunk)
    todo = [(fi, k) for fi in range(len(families)) for k in range(n_chunks)
            if not results.chunk_done(results.chunk_file(out, families[fi].name, k),
                                      rows=min(chunk, config.n - k * chunk), log=log)]
    total = len(families) * config.n
    done_scenes = total - sum(min(chunk, config.n - k * chunk) for _, k in todo)
    bar = None
    if progress:
        from tqdm.auto import tqdm
        bar = tqdm(total=total, initial=done_scenes, unit="scene", desc="sweep", dynamic_ncols=True)
    successes, counted, new_chunks = 0, 0, 0
    t_start = time.perf_counter()
    for fi, k in todo:
        if stop_after_chunks is not None and new_chunks >= stop_after_chunks:
            break
        fam = families[fi]
        horizon = config.horizon_s or fam.horizon_s
        world, runner, _ = sweep_runner(spec, camera, float(horizon), float(params.dt_plan))
        start, count = k * chunk, min(chunk, config.n - k * chunk)
        key = sc.family_key(config.seed, fam)
        scenes = sc.sample(fam, key, count, robot, start=start, spec=spec)
        keys = episode_keys(key, start, count)
        if validate:
            from ariojax.sim.validate import validate_scenes
            validate_scenes(world, scenes, name=f"{fam.source}: scene")
        put = lambda t: shard(t, mesh)  # noqa: E731
        metrics = run_chunk(lambda s, k: runner(s, params, k), (scenes, keys), chunk, n_dev, put, log)
        extra = {}
        if capped and config.recheck:
            _, exact, _ = sweep_runner(dataclasses.replace(spec, max_geom_pairs=0, max_contact_points=0),
                                       camera, float(horizon), float(params.dt_plan))
            size = int(math.ceil(max(chunk // RECHECK_SHARE, 1) / n_dev) * n_dev)
            metrics, rerun = recheck_flagged(metrics, (scenes, keys), lambda s, k: exact(s, params, k), size,
                                             n_dev, put, log)
            extra["contact_cap_rechecked"] = rerun
        cols = {"family": np.array([fam.name] * count), "seed": np.full(count, config.seed),
                "scene": np.arange(start, start + count), **scene_columns(scenes), **pcols,
                **metric_columns(metrics), **extra}
        results.write_chunk(results.chunk_file(out, fam.name, k), cols)
        new_chunks += 1
        successes += int(np.sum(metrics.success))
        counted += count
        if bar is not None:
            bar.update(count)
            rate = counted / max(time.perf_counter() - t_start, 1e-9)
            bar.set_postfix(scenes_per_s=f"{rate:.2f}", success=f"{successes / counted:.0%}")
    if bar is not None:
        bar.close()
    paths = [results.chunk_file(out, f.name, k) for f in families for k in range(n_chunks)]
    missing = [p for p in paths if not p.exists()]
    if missing:
        log(f"sweep stopped with {len(missing)} chunk(s) to go; rerun the same command to resume")
        return None
    table = results.gather(paths, out / "episodes.parquet")
    return table.to_pandas()


def default_demo_families() -> list[Path]:
    """The paper's four experiment families, as shipped with the package."""
    d = sc.scenario_dir()
    return [d / f"{n}.toml" for n in ("moving_target", "dynamic_obstacle", "gap", "wall_up")]


def summarize(df, out: Path, title: str = "Robustness sweep", log: Callable[[str], None] = print) -> Path:
    """Print the summary table and write the report; return the report's path."""
    from ariojax.report import family_summary, print_table, sweep_report

    print_table(family_summary(df), title=title)
    flagged = int((df["contact_cap_substeps"] > 0).sum()) if "contact_cap_substeps" in df else 0
    if flagged:
        log(f"contact caps: {flagged} of {len(df)} episodes may differ from the uncapped physics "
            "(contact_cap_substeps > 0); rerun those scenes without --max-geom-pairs/--max-contact-points")
    if "contact_cap_rechecked" in df:
        log(f"contact caps: {int(df['contact_cap_rechecked'].sum())} of {len(df)} episodes were flagged and "
            "rerun on the uncapped model; the rest are the uncapped physics up to summation order")
    path = sweep_report(df, out, title=title)
    log(f"episodes: {out / 'episodes.parquet'}")
    log(f"report:   {path}")
    return path
