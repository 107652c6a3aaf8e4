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
- Beyond one machine (``ray_address``, ``ariojax sweep --ray ADDRESS|auto``): the chunks to do are
  Ray tasks on a Ray cluster, one GPU each where the cluster has GPUs (:func:`ray_chunk`). A task
  computes its chunk's columns with the same code as the local path (:func:`compute_chunk`) and
  returns them; this process writes the chunk files, so the manifest, the chunk files, resume and the
  rows are those of a local sweep. A task whose worker dies is rerun (``RAY_RETRIES``). The output
  directory may be a local path or any pyarrow filesystem URI (``ariojax.results.run_path``).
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
from ariojax.sim.scene import scalar_fields

CPU_CHUNK = 16          # scenes per chunk on CPU (compile and memory stay small)
RAY_RETRIES = 3         # reruns of a chunk task whose Ray worker died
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


GPU_CAPS = (8, 16)   # (max_geom_pairs, max_contact_points) of an auto sweep on a GPU (measured in docs/benchmarks.md)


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
    """Peak device memory of one scene in flight, with a margin of about 2x over the use recorded in
    ``benchmarks/results/gpu_*.jsonl`` (tabled in docs/benchmarks.md).

    With the fused caster the memory goes with the pixel count, with little per scene besides; the
    vmapped ``mjx.ray`` frame materialises geoms x pixels. Fused: FUSED_BYTES_PER_PIXEL x pixels +
    SCENE_BYTES (2.0 MB at 160x120, 0.58 MB at 80x60); "mjx": 24 bytes x geoms x pixels + 4 MB (16.9 MB
    at 160x120 with 28 geoms)."""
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
    for f in scalar_fields():   # the declared scalars marked as columns (ariojax.sim.scene.scene_leaf)
        if f.column:
            cols[f"s_{f.name}"] = g(f.get(scenes))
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
    replaced, (n,) bool: which rows were rerun). ``batch``: the chunk's inputs of ``run_exact``, e.g.
    (scenes, params, keys), each batched on axis 0."""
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


def broadcast_params(params: PlannerParams, n: int) -> PlannerParams:
    """``params`` with every leaf repeated along a new leading (episode) axis of length ``n``, as float32
    (the leaves' type in a parameter search's stacked sets: the same compiled program)."""
    return jax.tree.map(lambda x: jnp.asarray(np.broadcast_to(np.asarray(x, np.float32), (n,) + np.shape(x))),
                        params)


def episode_keys(fam_key, start: int, n: int):
    """The physics/sensor key of each episode (a stream apart from the sampling keys)."""
    return sc.scene_keys(jax.random.fold_in(fam_key, 0x5EED), n, start)


def pad_to(tree, n: int):
    """Pad a batch pytree to ``n`` along axis 0 by repeating its last entry."""
    def f(x):
        k = n - x.shape[0]
        return x if k == 0 else jnp.concatenate([x, jnp.repeat(x[-1:], k, axis=0)], axis=0)
    return jax.tree.map(f, tree)


def sweep_spec(config: SweepConfig, families, manifest: dict | None = None,
               platform: str | None = None) -> "sc.SceneSpec":
    """The scene model layout of a sweep: every family's obstacles (``merged_spec``) and the contact
    caps (``sweep_caps``; ``manifest``: the run being resumed, if any; ``platform``: where the chunks
    run, default this process's backend)."""
    gp, cp = sweep_caps(config, platform, manifest=manifest)
    return dataclasses.replace(sc.merged_spec(families), max_geom_pairs=gp, max_contact_points=cp)


def compute_chunk(config: SweepConfig, fam, spec, params: PlannerParams, k: int, chunk: int, validate: bool,
                  log: Callable[[str], None] = print) -> dict[str, np.ndarray]:
    """The columns of chunk ``k`` (scenes ``k * chunk`` on) of family ``fam``: its scenes sampled, validated,
    run on this process's devices (sharded), the flagged episodes rechecked where caps are on. The one
    computation of a chunk, locally or in a Ray task."""
    from ariojax.robot import load_robot_params

    robot = load_robot_params()
    n_dev = len(jax.devices())
    camera = load_camera_params(width=config.width, height=config.height)
    horizon = config.horizon_s or fam.horizon_s
    world, runner, _ = sweep_runner(spec, camera, float(horizon), float(params.dt_plan), params_batched=True)
    start, count = k * chunk, min(chunk, config.n - k * chunk)
    key = sc.family_key(config.seed, fam)
    scenes = sc.sample(fam, key, count, robot, start=start, spec=spec)
    keys = episode_keys(key, start, count)
    if validate:
        from ariojax.sim.validate import validate_scenes
        validate_scenes(world, scenes, name=f"{fam.source}: scene")
    mesh = _mesh()
    put = lambda t: shard(t, mesh)  # noqa: E731
    batch = (scenes, broadcast_params(params, count), keys)   # the search's program: params per episode
    metrics = run_chunk(runner, batch, chunk, n_dev, put, log)
    extra = {}
    if (spec.max_geom_pairs or spec.max_contact_points) and config.recheck:
        _, exact, _ = sweep_runner(dataclasses.replace(spec, max_geom_pairs=0, max_contact_points=0),
                                   camera, float(horizon), float(params.dt_plan), params_batched=True)
        size = int(math.ceil(max(chunk // RECHECK_SHARE, 1) / n_dev) * n_dev)
        metrics, rerun = recheck_flagged(metrics, batch, exact, size, n_dev, put, log)
        extra["contact_cap_rechecked"] = rerun
    return {"family": np.array([fam.name] * count), "seed": np.full(count, config.seed),
            "scene": np.arange(start, start + count), **scene_columns(scenes), **param_columns(params),
            **metric_columns(metrics), **extra}


def run_sweep(config: SweepConfig, out: str | Path, params: PlannerParams | None = None,
              progress: bool = True, stop_after_chunks: int | None = None,
              log: Callable[[str], None] = print, validate: bool = True, allow_version_change: bool = False,
              ray_address: str | None = None):
    """Run (or resume) a sweep into ``out`` (a local path or a pyarrow filesystem URI); return the episode
    table (pandas DataFrame).

    ``stop_after_chunks`` stops after that many newly computed chunks (tests use it to simulate an
    interrupted run). ``allow_version_change``: resume a run begun with other code versions
    (``results.open_run_dir``). ``ray_address``: run the chunks as Ray tasks on that cluster (``auto``:
    the one this host belongs to; a process that already called ``ray.init`` uses its cluster). The run
    directory is locked while this runs.
    """
    try:
        return _run_sweep(config, out, params, progress, stop_after_chunks, log, validate, allow_version_change,
                          ray_address)
    finally:
        results.release_run_dir(out)


def _run_sweep(config, out, params, progress, stop_after_chunks, log, validate, allow_version_change,
               ray_address=None):
    params = PlannerParams() if params is None else params
    families = sc.load_families(config.families, "sweep")
    for fam in families:   # chunk files are named after the families
        results.check_name(fam.name, f"{fam.source}: family")
    out = results.run_path(out)
    prev = results.read_manifest(out)
    cluster = RayCluster(ray_address, log) if ray_address is not None else None
    spec = sweep_spec(config, families, prev, platform=None if cluster is None else cluster.platform)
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
        chunk = auto_chunk(config.n, n_dev, config.width, config.height, n_geoms) if cluster is None else \
            cluster.auto_chunk(config.n, config.width, config.height, n_geoms)
    chunk = int(math.ceil(chunk / n_dev) * n_dev)
    manifest_cfg["chunk"] = chunk
    results.open_run_dir(out, manifest_cfg, allow_version_change=allow_version_change, log=log)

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
    successes, counted = 0, 0
    t_start = time.perf_counter()
    if stop_after_chunks is not None:
        todo = todo[:stop_after_chunks]
    if cluster is None:
        done = ((fi, k, compute_chunk(config, families[fi], spec, params, k, chunk, validate, log)) for fi, k in todo)
    else:
        done = cluster.chunks(todo, config, families, spec, params, chunk, validate, allow_version_change)
    for fi, k, cols in done:
        results.write_chunk(results.chunk_file(out, families[fi].name, k), cols)
        successes += int(np.sum(cols["clean_success"]))
        counted += len(cols["scene"])
        if bar is not None:
            bar.update(len(cols["scene"]))
            rate = counted / max(time.perf_counter() - t_start, 1e-9)
            bar.set_postfix(scenes_per_s=f"{rate:.2f}", clean_success=f"{successes / counted:.0%}")
    if bar is not None:
        bar.close()
    paths = [results.chunk_file(out, f.name, k) for f in families for k in range(n_chunks)]
    missing = [p for p in paths if not p.exists()]
    if missing:
        log(f"sweep stopped with {len(missing)} chunk(s) to go; rerun the same command to resume")
        return None
    table = results.gather(paths, out / "episodes.parquet")
    return table.to_pandas()


# ----------------------------------------------------------------------------- Ray

def ray_chunk(job: dict, fi: int, k: int) -> tuple[int, int, dict[str, np.ndarray]]:
    """A Ray task: chunk ``k`` of family ``fi`` of the sweep ``job`` (:meth:`RayCluster.chunks`) ->
    (fi, k, columns). Sets up JAX as the CLI does (the persistent compilation cache: ``ARIOJAX_CACHE`` on
    the worker, else the driver's cache directory), and refuses a worker whose code versions differ from
    the driver's (unless the sweep allows version changes)."""
    import os
    import socket

    from ariojax.sim.episode import enable_compilation_cache

    cache = os.environ.get("ARIOJAX_CACHE") or job["cache_dir"]
    if cache:
        try:
            enable_compilation_cache(Path(cache))
        except OSError:
            enable_compilation_cache()
    changes = worker_version_changes(job["versions"], results.code_versions())
    if changes and not job["allow_version_change"]:
        raise ValueError(f"ray worker {socket.gethostname()}: other code versions than the sweep's driver "
                         f"({'; '.join(changes)}); install the same ariojax and packages on every host, or pass "
                         "--allow-version-change")
    return fi, k, compute_chunk(job["config"], job["families"][fi], job["spec"], job["params"], k, job["chunk"],
                                job["validate"], log=lambda s: None)


def worker_version_changes(driver: dict, worker: dict) -> list[str]:
    """What differs between the driver's and a worker's code versions: the package versions, and the git
    revision where both run from a checkout (a worker with the package installed has none)."""
    changes = [f"{k}: {driver.get(k)} -> {worker.get(k)}" for k in results.VERSIONED if driver.get(k) != worker.get(k)]
    a, b = (driver.get("git") or {}).get("revision"), (worker.get("git") or {}).get("revision")
    if a and b and a != b:
        changes.append(f"git revision: {a} -> {b}")
    return changes


class RayCluster:
    """The Ray cluster a sweep runs on: ``ray.init(address)`` (unless this process already joined one),
    the platform of its workers (``gpu`` when it has GPUs: one a task), and the chunk tasks."""

    def __init__(self, address: str, log: Callable[[str], None] = print):
        try:
            import ray
        except ImportError:
            raise ImportError("--ray needs Ray: pip install 'ariojax[cluster]'") from None
        self.ray, self.log = ray, log
        if not ray.is_initialized():
            import os
            env = {"XLA_FLAGS": os.environ.get("XLA_FLAGS", "")}
            if os.environ.get("ARIOJAX_CACHE"):
                env["ARIOJAX_CACHE"] = os.environ["ARIOJAX_CACHE"]
            try:
                ray.init(address=address, runtime_env={"env_vars": env}, log_to_driver=False)
            except ConnectionError as e:
                raise ValueError(f"--ray {address}: no Ray cluster there ({e})") from None
        self.gpus = float(ray.cluster_resources().get("GPU", 0.0))
        self.platform = "gpu" if self.gpus > 0 else "cpu"
        log(f"sweep: Ray cluster with {ray.cluster_resources().get('CPU', 0):g} CPUs, {self.gpus:g} GPUs; "
            f"a chunk a task{', one GPU each' if self.gpus else ''}")

    def _remote(self, fn, **kw):
        opts = {"num_gpus": 1} if self.gpus else {"num_cpus": 1}
        return self.ray.remote(max_retries=RAY_RETRIES, retry_exceptions=False, **opts, **kw)(fn)

    def auto_chunk(self, n: int, width: int, height: int, n_geoms: int) -> int:
        """``auto_chunk`` as a worker of the cluster sees it (its accelerator's memory)."""
        probe = self._remote(lambda: auto_chunk(n, len(jax.devices()), width, height, n_geoms))
        return int(self.ray.get(probe.remote()))

    def chunks(self, todo, config, families, spec, params, chunk, validate, allow_version_change):
        """Yield (fi, k, columns) of every chunk of ``todo`` as its task finishes (any order)."""
        ray = self.ray
        job = ray.put({"config": config, "families": tuple(families), "spec": spec, "params": params,
                       "chunk": chunk, "validate": validate, "versions": results.code_versions(),
                       "allow_version_change": allow_version_change,
                       "cache_dir": jax.config.jax_compilation_cache_dir or None})
        task = self._remote(ray_chunk)
        pending = [task.remote(job, fi, k) for fi, k in todo]
        try:
            while pending:
                ready, pending = ray.wait(pending, num_returns=1)
                try:
                    yield ray.get(ready[0])
                except ray.exceptions.RayTaskError as e:   # the task's own error (bad input, a bug)
                    raise e.as_instanceof_cause() from None
        finally:
            for ref in pending:
                ray.cancel(ref, force=True)


def default_demo_families() -> list[Path]:
    """The paper's four experiment families, as shipped with the package."""
    d = sc.scenario_dir()
    return [d / f"{n}.toml" for n in ("moving_target", "dynamic_obstacle", "gap", "wall_up")]


def summarize(df, out: Path, title: str = "Robustness sweep", log: Callable[[str], None] = print) -> Path:
    """Print the summary table and write the report (into ``out``: a local path, or a URI the report's
    files are copied to); return the report's path."""
    from ariojax.report import family_summary, print_table, sweep_report

    out = results.run_path(out)
    if isinstance(out, results.UriPath):
        import tempfile
        with tempfile.TemporaryDirectory() as tmp:
            local = summarize(df, Path(tmp), title, log=lambda s: None)
            for f in Path(tmp).iterdir():
                if f.is_file():
                    with out.fs.open_output_stream((out / f.name).path) as dst:
                        dst.write(f.read_bytes())
        log(f"episodes: {out / 'episodes.parquet'}")
        log(f"report:   {out / local.name}")
        return out / local.name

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
