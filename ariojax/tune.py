"""Parameter search over PlannerParams (``ariojax tune``): many parameter sets per vmapped call.

A search evaluates trials (parameter sets) on the scenes of one or more scenario families:

- Common random numbers: every trial sees the same scenes and the same episode keys, sampled exactly
  as ``ariojax.sweep.run_sweep`` samples them (scene ``i`` of a family from ``fold_in(family_key(seed), i)``,
  its physics/sensor key from ``episode_keys``), so differences between trials come from the parameters
  alone, and a trial's episodes equal a sweep of that parameter set bit for bit.
- Batching: K trials x S scenes run as one flattened cross product (episode ``k * S + s`` = trial k on
  scene s) through the sweep's compiled rollout with PlannerParams batched on the episode axis
  (``sweep.make_batch_runner(params_batched=True)``), in chunks of a fixed size (one compile; memory
  stays bounded), each chunk sharded over the local devices like a sweep.
- Strategies: ``grid`` (the full factorial of the space, ``ariojax.search_space``) and ``optuna``
  (samplers tpe, random, nsga2, cmaes) with batched ask/tell: ask K trials, evaluate them in one
  batched evaluation, tell K results. The sampler is re-seeded from (seed, trials finished) before
  each batch, so an interrupted search that is resumed asks exactly the trials an uninterrupted one asks.
- Objectives of a trial (pooled over all its episodes): ``clean_success`` rate (grasped and lifted
  with no robot contact before the grasp; maximise), ``success`` rate (grasped and lifted),
  ``collision`` rate (gripper or rest of the robot against an obstacle; minimise), ``time`` = mean
  time to grasp with a failed episode counted as its horizon (minimise; a censored time, so failing
  never looks fast), ``clearance`` = mean per-episode minimum gripper-centre clearance, each clipped
  at CLEARANCE_CAP (an episode without obstacles counts as the cap; maximise). Without
  ``--objective`` Optuna searches MULTI_OBJECTIVES jointly; with ``--objective
  clean_success=1,collision=-1,...`` it maximises the weighted sum ``score``. The best trial is the
  highest score (DEFAULT_WEIGHTS when none are given; with weights signed in each objective's
  direction it lies on the Pareto front).
- Outputs in ``out``: ``trials.parquet`` (one row a trial: number, the full parameter set as ``p_*``
  columns, objectives, per-family success, score), ``best_params.toml`` (readable by ``--params``),
  ``report.md`` with ``success_heatmap.png`` (gamma x one threshold) and ``pareto.png`` (clean
  success against clearance), and the base parameters' own evaluation on the same scenes as the baseline.
- Resume: each batch's trial rows are one atomic Parquet chunk; Optuna's study lives in a
  JournalStorage file (``optuna.journal``). Rerunning the same command skips the finished batches
  (grid) or continues the study (optuna; trials asked but never told are evaluated first), and a
  larger ``--trials`` extends a finished search. The manifest pins everything else.
- Several hosts, one study: with ``--storage URL`` (Optuna's RDB storage: ``sqlite:///path.db``,
  ``postgresql://user:password@host/db``) the study lives in that database under a name derived
  from the configuration (:func:`study_name`), so every host that runs the same command (each with
  its own ``--out``) asks, evaluates and tells trials of the one study until it holds ``--trials``
  complete ones. Each trial records the worker that asked it (host and run directory; a restarted
  worker finishes its own interrupted trials, never another's) and its whole result row, from which
  every host's report is made over all the study's trials.
"""

from __future__ import annotations

import dataclasses
import math
import time
import warnings
from pathlib import Path
from typing import Callable, Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from ariojax import results, scenario as sc
from ariojax import search_space as ss
from ariojax.params import PlannerParams, params_to_toml

OBJECTIVES = (("clean_success", "maximize"), ("success", "maximize"), ("collision", "minimize"), ("time", "minimize"),
              ("clearance", "maximize"))
DEFAULT_WEIGHTS = {"clean_success": 1.0, "success": 0.0, "collision": -0.5, "time": -0.005, "clearance": 0.05}
MULTI_OBJECTIVES = ("clean_success", "collision", "time", "clearance")   # the Pareto search's (success is in clean_success)
CLEARANCE_CAP = 0.5     # m: per-episode clearance is clipped here (and "no obstacle" counts as this)
STRATEGIES = ("grid", "optuna")
SAMPLERS = ("tpe", "random", "nsga2", "cmaes")
STUDY_NAME = "ariojax-tune"
THRESHOLDS = ("d_e", "d_side", "d_g", "lm_angle", "lm_min_px", "grasp_tol")   # heatmap y, in this order


@dataclasses.dataclass(frozen=True)
class TuneConfig:
    """What a search runs (host settings; all but ``trials`` and ``chunk`` are pinned by the manifest).

    trials: trials to finish (None = the whole grid; required for optuna); batch: trials per batched
    evaluation (None = enough to fill one chunk, at least 2 for nsga2/cmaes); chunk: episodes per
    compiled call (None = sized to the device, as sweeps do); objective: weights of a scalar objective
    (None = multi-objective for optuna, DEFAULT_WEIGHTS to rank).
    """

    families: tuple[str, ...]
    n: int
    space: str
    trials: int | None = None
    strategy: str = "optuna"
    sampler: str = "tpe"
    batch: int | None = None
    objective: tuple[tuple[str, float], ...] | None = None
    seed: int = 0
    width: int = 80
    height: int = 60
    horizon_s: float | None = None
    chunk: int | None = None
    storage: str | None = None      # Optuna RDB storage URL (optuna only): a study shared by several hosts

    def __post_init__(self):
        if self.n < 1:
            raise ValueError(f"--n must be >= 1, got {self.n}")
        if self.strategy not in STRATEGIES:
            raise ValueError(f"--strategy must be one of {', '.join(STRATEGIES)}, got {self.strategy!r}")
        if self.sampler not in SAMPLERS:
            raise ValueError(f"--sampler must be one of {', '.join(SAMPLERS)}, got {self.sampler!r}")
        if self.trials is not None and self.trials < 1:
            raise ValueError(f"--trials must be >= 1, got {self.trials}")
        if self.strategy == "optuna" and self.trials is None:
            raise ValueError("--trials T is required with --strategy optuna")
        if self.batch is not None and self.batch < 1:
            raise ValueError(f"--batch must be >= 1, got {self.batch}")
        if self.chunk is not None and self.chunk < 1:
            raise ValueError(f"--chunk must be >= 1, got {self.chunk}")
        if self.width < 4 or self.height < 3:
            raise ValueError(f"resolution {self.width}x{self.height} is too small (at least 4x3)")
        if self.horizon_s is not None and not 0.25 <= self.horizon_s <= 600:
            raise ValueError(f"--horizon must be in [0.25, 600] s, got {self.horizon_s}")
        if self.storage is not None and self.strategy != "optuna":
            raise ValueError("--storage: a shared study needs --strategy optuna (a grid is split with --out per host)")
        if self.strategy == "optuna" and self.sampler == "cmaes" and self.objective is None:
            raise ValueError("--sampler cmaes optimises one objective: give --objective weights "
                             "(e.g. clean_success=1,collision=-1)")

    @property
    def weights(self) -> dict[str, float]:
        return dict(self.objective) if self.objective is not None else dict(DEFAULT_WEIGHTS)


# ----------------------------------------------------------------------------- objectives

def parse_weights(text: str) -> tuple[tuple[str, float], ...]:
    """``"success=1,collision=-1"`` -> weights of the scalar objective (score = sum w * objective, maximised)."""
    names = [n for n, _ in OBJECTIVES]
    out = {}
    for part in (p.strip() for p in text.split(",") if p.strip()):
        if "=" not in part:
            raise ValueError(f"--objective: expected NAME=WEIGHT items, got {part!r} (names: {', '.join(names)})")
        k, v = (x.strip() for x in part.split("=", 1))
        if k not in names:
            raise ValueError(f"--objective: unknown objective {k!r} (known: {', '.join(names)})")
        try:
            w = float(v)
        except ValueError:
            raise ValueError(f"--objective: weight of {k} must be a number, got {v!r}") from None
        if not math.isfinite(w):
            raise ValueError(f"--objective: weight of {k} must be finite, got {v!r}")
        out[k] = w
    if not out or all(w == 0 for w in out.values()):
        raise ValueError(f"--objective: give at least one non-zero weight, got {text!r}")
    return tuple((k, out.get(k, 0.0)) for k in names)


def trial_objectives(m: Mapping[str, np.ndarray], family: np.ndarray, horizon: np.ndarray) -> dict[str, np.ndarray]:
    """Per-trial objectives and summaries from per-episode metrics ``m`` (each (K, S)); family, horizon (S,)."""
    success = np.asarray(m["success"], bool)
    collided = np.asarray(m["gripper_contact"], bool) | np.asarray(m["robot_contact"], bool)
    t = np.where(success, np.asarray(m["t_grasp"], float), horizon[None, :])
    clear = np.asarray(m["min_clearance"], float)
    t_ok = np.where(success, np.asarray(m["t_grasp"], float), np.nan)
    n_ok = success.sum(axis=1)
    t_med = np.array([np.median(row[np.isfinite(row)]) if k else np.nan for row, k in zip(t_ok, n_ok)])
    clean = np.asarray(m["clean_success"], bool) if "clean_success" in m else success
    out = {
        "clean_success": clean.mean(axis=1),
        "success": success.mean(axis=1),
        "collision": collided.mean(axis=1),
        "time": t.mean(axis=1),
        "clearance": np.minimum(clear, CLEARANCE_CAP).mean(axis=1),
        "gripper_collision": np.asarray(m["gripper_contact"], bool).mean(axis=1),
        "arm_collision": np.asarray(m["robot_contact"], bool).mean(axis=1),
        "t_grasp_median_s": t_med,
        "clearance_min_m": clear.min(axis=1),
        "escapes": np.asarray(m["escapes_triggered"], float).mean(axis=1),
        "episodes": np.full(success.shape[0], success.shape[1]),
    }
    for fam in sorted(set(family.tolist())):
        out[f"clean_success_{fam}"] = clean[:, family == fam].mean(axis=1)
        out[f"success_{fam}"] = success[:, family == fam].mean(axis=1)
    return out


def score(objs: Mapping[str, np.ndarray], weights: Mapping[str, float]) -> np.ndarray:
    """The scalar objective: sum of weight x objective (maximised)."""
    return sum(float(w) * np.asarray(objs[k], float) for k, w in weights.items())


def pareto_mask(values: np.ndarray, maximize: Sequence[bool]) -> np.ndarray:
    """Non-dominated rows of ``values`` (N, M) for the given directions; (N,) bool."""
    v = np.where(np.asarray(maximize)[None, :], values, -values)
    ge = (v[:, None, :] >= v[None, :, :]).all(-1)
    gt = (v[:, None, :] > v[None, :, :]).any(-1)
    dominated = (ge & gt).any(axis=0)
    return ~dominated


# ----------------------------------------------------------------------------- batched evaluation

def cross_product_metrics(runner: Callable, scenes, keys, params_k: PlannerParams, n_trials: int,
                          chunk: int, mesh) -> dict[str, np.ndarray]:
    """Run K trials x S scenes as episodes ``k * S + s`` in chunks of ``chunk``; metrics as (K, S) arrays.

    ``params_k``: PlannerParams with leaves (K,); ``scenes``/``keys``: batched on axis 0 (S,);
    ``runner``: ``sweep.make_batch_runner(..., params_batched=True)``.
    """
    from ariojax.sweep import run_chunk, shard

    n_scenes = int(jax.tree.leaves(keys)[0].shape[0])
    total = n_trials * n_scenes
    n_dev = int(np.prod(mesh.devices.shape))
    outs = []
    for start in range(0, total, chunk):
        count = min(chunk, total - start)
        idx = np.arange(start, start + count)    # run_chunk pads with the last episode
        s_idx, k_idx = idx % n_scenes, idx // n_scenes
        batch = (jax.tree.map(lambda x: x[s_idx], scenes), jax.tree.map(lambda x: x[k_idx], params_k), keys[s_idx])
        met = run_chunk(runner, batch, chunk, n_dev, lambda t: shard(t, mesh))
        outs.append(dict(vars(met)))
    return {k: np.concatenate([o[k] for o in outs]).reshape(n_trials, n_scenes) for k in outs[0]}


@dataclasses.dataclass(frozen=True)
class EvalSetup:
    """The fixed scenes of a search, grouped by horizon: scenes/keys per group, family and horizon per scene."""

    groups: tuple          # ((horizon_s, scenes, keys, family_names (S_g,)), ...)
    family: np.ndarray     # (S,) family name of every scene, in group order
    horizon: np.ndarray    # (S,) horizon of every scene


def make_evaluator(config: TuneConfig, base: PlannerParams, validate: bool = True,
                   log: Callable[[str], None] = print) -> tuple[Callable, EvalSetup, int]:
    """``evaluate(list[PlannerParams]) -> per-episode metrics (K, S)``, its scene setup, and the chunk size.

    Scenes and keys are sampled once, as a sweep samples them; the rollout is compiled once per horizon
    (lazily, on the first call) and shared by every batch.
    """
    from ariojax.robot import load_camera_params, load_robot_params
    from ariojax.sim.rollout import check_rollout_inputs
    from ariojax.sweep import _mesh, auto_chunk, episode_keys, scene_world, sweep_runner

    families = sc.load_families(config.families, "search")
    robot = load_robot_params()
    spec = sc.merged_spec(families)
    world = scene_world(spec)
    camera = load_camera_params(width=config.width, height=config.height)
    by_h: dict[float, list] = {}
    for fam in families:
        key = sc.family_key(config.seed, fam)
        scenes = sc.sample(fam, key, config.n, robot, spec=spec)
        if validate:
            from ariojax.sim.validate import validate_scenes
            validate_scenes(world, scenes, name=f"{fam.source}: scene")
        by_h.setdefault(float(config.horizon_s or fam.horizon_s), []).append(
            (scenes, episode_keys(key, 0, config.n), np.array([fam.name] * config.n)))
    groups = []
    for h, items in by_h.items():
        scenes = jax.tree.map(lambda *xs: jnp.concatenate(xs), *[i[0] for i in items])
        keys = jnp.concatenate([i[1] for i in items])
        groups.append((h, scenes, keys, np.concatenate([i[2] for i in items])))
    setup = EvalSetup(groups=tuple(groups), family=np.concatenate([g[3] for g in groups]),
                      horizon=np.concatenate([np.full(len(g[3]), g[0]) for g in groups]))
    n_dev = len(jax.devices())
    chunk = config.chunk or auto_chunk(len(setup.family) * 1024, n_dev, config.width, config.height,
                                       24 + spec.n_obstacles)
    chunk = int(math.ceil(chunk / n_dev) * n_dev)
    mesh = _mesh()
    runners: dict[float, tuple] = {}
    dt_plan = float(base.dt_plan)

    def evaluate(params: Sequence[PlannerParams]) -> dict[str, np.ndarray]:
        params_k = ss.stack_params(params)
        parts = []
        for h, scenes, keys, _ in setup.groups:
            if h not in runners:
                runners[h] = sweep_runner(spec, camera, h, dt_plan, params_batched=True)[1:]
                log(f"compiling the batched rollout ({config.width}x{config.height}, {h:g} s, "
                    f"{chunk} episodes a call); the first batch takes minutes on CPU")
            runner, cfg = runners[h]
            check_rollout_inputs(world, cfg, scenes, params_k)
            parts.append(cross_product_metrics(runner, scenes, keys, params_k, len(params), chunk, mesh))
        return {k: np.concatenate([p[k] for p in parts], axis=1) for k in parts[0]}

    return evaluate, setup, chunk


def trial_rows(params: Sequence[PlannerParams], numbers: Sequence[int], metrics: Mapping[str, np.ndarray],
               setup: EvalSetup, weights: Mapping[str, float]) -> pd.DataFrame:
    """One row per trial: number, p_* columns, objectives and summaries, score."""
    from ariojax.sweep import param_columns

    objs = trial_objectives(metrics, setup.family, setup.horizon)
    rows = pd.DataFrame([param_columns(p) for p in params])
    rows.insert(0, "trial", np.asarray(numbers, np.int64))
    for k, v in objs.items():
        rows[k] = v
    rows["score"] = score(objs, weights)
    return rows


# ----------------------------------------------------------------------------- strategies

def _trial_chunk(out: Path, first: int) -> Path:
    return results.chunk_file(out, "trials", first)


def _read_chunk(path: Path) -> pd.DataFrame:
    import pyarrow.parquet as pq
    return pq.read_table(path).to_pandas()


def _batch_size(config: TuneConfig, n_scenes: int, chunk: int) -> int:
    k = config.batch or max(1, chunk // max(n_scenes, 1))
    if config.strategy == "optuna" and config.sampler in ("nsga2", "cmaes"):
        k = max(k, 2)
    return k


def run_grid(space: ss.SearchSpace, base: PlannerParams, evaluate_rows: Callable, out: Path, batch: int,
             trials: int | None, stop_after_batches: int | None = None, progress: Callable | None = None) -> bool:
    """Evaluate the full grid in batches of ``batch`` grid points (chunk b = points [b K, (b+1) K)).

    Returns True when every batch is on disk. ``evaluate_rows(params, numbers) -> DataFrame``.
    """
    points = ss.grid_points(space)
    if trials is not None and trials < len(points):
        raise ValueError(f"{space.source}: the grid has {len(points)} points, more than --trials {trials}: "
                         "give fewer points ([grid] points, per-dimension points) or raise --trials")
    new = 0
    for first in range(0, len(points), batch):
        path = _trial_chunk(out, first)
        numbers = list(range(first, min(first + batch, len(points))))
        if results.chunk_done(path):
            continue
        if stop_after_batches is not None and new >= stop_after_batches:
            return False
        params = [ss.apply(space, base, points[i]) for i in numbers]
        rows = evaluate_rows(params, numbers)
        results.write_chunk(path, {c: rows[c].to_numpy() for c in rows.columns})
        new += 1
        if progress:
            progress(rows)
    return True


def _distributions(space: ss.SearchSpace) -> dict:
    import optuna

    return {d.name: (optuna.distributions.CategoricalDistribution(list(d.values)) if d.kind == "choice"
                     else optuna.distributions.FloatDistribution(d.lo, d.hi, log=d.log)) for d in space.dims}


def make_sampler(name: str, seed: int, batch: int):
    """An Optuna sampler by name, seeded (nsga2's population and cmaes's popsize = the batch)."""
    import optuna

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        if name == "tpe":
            return optuna.samplers.TPESampler(seed=seed, constant_liar=True)
        if name == "random":
            return optuna.samplers.RandomSampler(seed=seed)
        if name == "nsga2":
            return optuna.samplers.NSGAIISampler(seed=seed, population_size=max(batch, 2))
        if name == "cmaes":
            try:
                import cmaes  # noqa: F401
            except ImportError:
                raise ValueError("--sampler cmaes needs the 'cmaes' package (pip install cmaes)") from None
            return optuna.samplers.CmaEsSampler(seed=seed, popsize=max(batch, 2), warn_independent_sampling=False)
    raise ValueError(f"--sampler must be one of {', '.join(SAMPLERS)}, got {name!r}")


WORKER_ATTR = "ariojax_worker"   # trial user attribute: the worker (host:run directory) that asked it
ROW_ATTR = "ariojax_row"         # trial user attribute: its result row (shared studies)


def rdb_storage(url: str):
    """Optuna's RDB storage at ``url`` (SQLAlchemy URL); a bad URL or a missing database driver is a
    ValueError naming --storage."""
    import optuna
    try:
        return optuna.storages.RDBStorage(url=url)
    except ImportError as e:
        raise ValueError(f"--storage {hide_password(url)}: the database driver is not installed ({e}); "
                         "PostgreSQL needs `pip install psycopg2-binary`") from None
    except Exception as e:  # noqa: BLE001 - SQLAlchemy's ArgumentError / OperationalError and the like
        raise ValueError(f"--storage {hide_password(url)}: cannot open the study database "
                         f"({type(e).__name__}: {e})") from None


def hide_password(url: str) -> str:
    """A storage URL with its password masked (what a manifest and a message may show)."""
    try:
        from sqlalchemy.engine import make_url
        return make_url(url).render_as_string(hide_password=True)
    except Exception:  # noqa: BLE001 - not a URL: shown as given
        return url


def study_name(manifest: Mapping) -> str:
    """The name of a shared study: STUDY_NAME and a digest of the search's configuration (families,
    space, scenes, seed, resolution, horizon, strategy, sampler, objective, base parameters)."""
    return f"{STUDY_NAME}-{results.config_digest(manifest)}"


def worker_id(out: Path) -> str:
    """This worker of a shared study: host name and the absolute run directory."""
    import socket
    return f"{socket.gethostname()}:{Path(out).resolve()}"


def open_study(out: Path, sampler: str, seed: int, batch: int, multi: bool, storage: str | None = None,
               name: str = STUDY_NAME):
    """The search's Optuna study (created or reloaded): in ``out/optuna.journal``, or, with ``storage`` (an
    RDB URL), the study ``name`` in that database."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    if storage is None:
        backend = optuna.storages.journal.JournalFileBackend(str(Path(out) / "optuna.journal"))
        store = optuna.storages.journal.JournalStorage(backend)
    else:
        store = rdb_storage(storage)
    directions = [dict(OBJECTIVES)[n] for n in MULTI_OBJECTIVES] if multi else ["maximize"]
    return optuna.create_study(study_name=name, storage=store, load_if_exists=True,
                               directions=directions, sampler=make_sampler(sampler, seed % 2**31, batch))


def study_rows(study) -> pd.DataFrame:
    """The result rows of a shared study's complete trials (their ROW_ATTR), sorted by trial number."""
    from optuna.trial import TrialState
    rows = [t.user_attrs[ROW_ATTR] for t in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
            if ROW_ATTR in t.user_attrs]
    if not rows:
        return pd.DataFrame()
    return pd.DataFrame(rows).sort_values("trial", kind="stable").reset_index(drop=True)


def _told_values(rows: pd.DataFrame, multi: bool) -> list[list[float]]:
    cols = list(MULTI_OBJECTIVES) if multi else ["score"]
    return rows[cols].to_numpy(float).tolist()


def run_optuna(space: ss.SearchSpace, base: PlannerParams, evaluate_rows: Callable, out: Path, batch: int,
               trials: int, sampler: str, seed: int, multi: bool, stop_after_batches: int | None = None,
               progress: Callable | None = None, storage: str | None = None, name: str = STUDY_NAME,
               worker: str | None = None) -> bool:
    """Batched ask/tell until ``trials`` trials are complete; returns True when they are.

    Each batch: re-seed the sampler from (seed, trials complete), ask up to ``batch`` trials, evaluate
    them together, write their rows as one chunk, tell the study. Trials left RUNNING by an
    interrupted run are finished first (told from their chunk when it was written, else evaluated).
    With ``storage`` (a shared study, module docstring) the trials complete are counted over every
    worker, only this ``worker``'s (default :func:`worker_id`) interrupted trials are finished here,
    and every trial keeps its worker and result row as user attributes.
    """
    import optuna
    from optuna.trial import Trial, TrialState

    study = open_study(out, sampler, seed, batch, multi, storage, name)
    shared = storage is not None
    worker = worker or worker_id(out)
    dists = _distributions(space)
    new = 0
    while True:
        complete = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
        stale = sorted((t for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING, TrialState.WAITING))
                        if not shared or t.user_attrs.get(WORKER_ATTR) == worker), key=lambda t: t.number)
        if len(complete) >= trials and not stale:
            return True
        if stop_after_batches is not None and new >= stop_after_batches:
            return False
        if stale:
            numbers = [t.number for t in stale]
            values = [dict(t.params) for t in stale]
            handles = [Trial(study, t._trial_id) for t in stale] if shared else []
        else:
            k = min(batch, trials - len(complete))
            study.sampler = make_sampler(sampler, (seed * 1_000_003 + len(complete)) % 2**31, batch)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
                asked = [study.ask(dists) for _ in range(k)]
            numbers = [t.number for t in asked]
            values = [dict(t.params) for t in asked]
            handles = asked if shared else []
            for t in handles:
                t.set_user_attr(WORKER_ATTR, worker)
        path = _trial_chunk(out, numbers[0])
        rows = None
        if results.chunk_done(path):
            prev = _read_chunk(path)
            if prev["trial"].tolist() == numbers:
                rows = prev
        if rows is None:
            params = [ss.apply(space, base, v) for v in values]
            rows = evaluate_rows(params, numbers)
            results.write_chunk(path, {c: rows[c].to_numpy() for c in rows.columns})
            new += 1
            if progress:
                progress(rows)
        for i, (n, v) in enumerate(zip(numbers, _told_values(rows, multi))):
            if shared:
                handles[i].set_user_attr(ROW_ATTR, json_row(rows.iloc[i]))
            study.tell(n, v)


def json_row(row: pd.Series) -> dict:
    """A trial row as plain JSON values (NaN as None)."""
    out = {}
    for k, v in row.items():
        v = v.item() if hasattr(v, "item") else v
        out[str(k)] = None if isinstance(v, float) and not math.isfinite(v) else v
    return out


def gather_trials(out: Path) -> pd.DataFrame:
    """Every trial chunk in ``out`` (sorted by trial number) -> one table, written to trials.parquet."""
    paths = sorted((Path(out) / "chunks").glob("trials-*.parquet"))
    table = results.gather(paths, Path(out) / "trials.parquet").to_pandas()
    return table.sort_values("trial", kind="stable").reset_index(drop=True)


def best_trial(df: pd.DataFrame) -> pd.Series:
    """The highest-score trial (the lowest trial number among ties)."""
    order = df.sort_values(["score", "trial"], ascending=[False, True], kind="stable")
    return order.iloc[0]


def params_of_row(row: pd.Series, base: PlannerParams) -> PlannerParams:
    """The PlannerParams of a trial row (its p_* columns over ``base``)."""
    from ariojax.params import replace

    vals = {f.name: float(row[f"p_{f.name}"]) for f in dataclasses.fields(PlannerParams)
            if not f.metadata.get("static") and f"p_{f.name}" in row}
    return replace(base, **vals)


# ----------------------------------------------------------------------------- the command

def run_tune(config: TuneConfig, out: str | Path, base: PlannerParams | None = None, progress: bool = True,
             validate: bool = True, stop_after_batches: int | None = None, heatmap_y: str | None = None,
             log: Callable[[str], None] = print, evaluator=None,
             allow_version_change: bool = False) -> pd.DataFrame | None:
    """Run (or resume) a search into ``out``; return the trial table (None if stopped early).

    ``evaluator``: a prepared ``make_evaluator`` result to reuse (tests share one compile).
    ``allow_version_change``: resume a search begun with other code versions (``results.open_run_dir``).
    The run directory is locked while this runs.
    """
    try:
        return _run_tune(config, out, base, progress, validate, stop_after_batches, heatmap_y, log, evaluator,
                         allow_version_change)
    finally:
        results.release_run_dir(out)


def _run_tune(config, out, base, progress, validate, stop_after_batches, heatmap_y, log, evaluator,
              allow_version_change):
    from ariojax.sweep import file_digest

    base = PlannerParams() if base is None else base
    space = ss.load_space(config.space)
    out = Path(out)
    manifest = {"kind": "tune", "families": {Path(f).stem: file_digest(f) for f in config.families},
                "space": file_digest(config.space), "n": config.n, "seed": config.seed,
                "resolution": f"{config.width}x{config.height}", "horizon_s": config.horizon_s,
                "strategy": config.strategy, "sampler": config.sampler if config.strategy == "optuna" else None,
                "objective": config.objective, "params": params_to_toml(base)}
    evaluate, setup, chunk = evaluator or make_evaluator(config, base, validate=validate, log=log)
    name = STUDY_NAME
    if config.storage is not None:   # hosts running the same command share the study (whatever their batch)
        name = study_name(manifest)
        manifest["storage"] = hide_password(config.storage)
    batch = _batch_size(config, len(setup.family), chunk)
    manifest["batch"] = batch
    results.open_run_dir(out, manifest, allow_version_change=allow_version_change, log=log)
    weights = config.weights

    def evaluate_rows(params, numbers):
        return trial_rows(params, numbers, evaluate(params), setup, weights)

    bl_path = results.chunk_file(out, "baseline", 0)
    if not results.chunk_done(bl_path):
        rows = evaluate_rows([base], [-1])
        results.write_chunk(bl_path, {c: rows[c].to_numpy() for c in rows.columns})

    total = config.trials if config.strategy == "optuna" else space.grid_size
    bar, t0, seen = None, time.perf_counter(), [0]
    if progress:
        from tqdm.auto import tqdm
        bar = tqdm(total=total, unit="trial", desc=f"tune ({config.strategy})", dynamic_ncols=True)

    def on_batch(rows):
        seen[0] += len(rows)
        if bar is not None:
            bar.update(len(rows))
            eps = seen[0] * len(setup.family) / max(time.perf_counter() - t0, 1e-9)
            bar.set_postfix(episodes_per_s=f"{eps:.1f}", best_clean_success=f"{rows['clean_success'].max():.0%}")

    if config.strategy == "grid":
        done = run_grid(space, base, evaluate_rows, out, batch, config.trials, stop_after_batches, on_batch)
    else:
        done = run_optuna(space, base, evaluate_rows, out, batch, config.trials, config.sampler, config.seed,
                          config.objective is None, stop_after_batches, on_batch, storage=config.storage, name=name)
    if bar is not None:
        bar.close()
    if not done:
        log("search stopped before the last batch; rerun the same command to resume")
        return None
    if config.storage is not None:   # every worker's trials, from the shared study
        df = study_rows(open_study(out, config.sampler, config.seed, batch, config.objective is None,
                                   config.storage, name))
        if len(df):
            df = df.astype({c: float for c in df.columns if df[c].dtype == object and c != "trial"})
        results.write_atomic(out / "trials.parquet", lambda tmp: df.to_parquet(tmp, index=False))
    else:
        df = gather_trials(out)
    if config.strategy == "optuna" and config.storage is None:
        df = df[df["trial"].isin(_complete_numbers(out, config, batch))].reset_index(drop=True)
    baseline = _read_chunk(bl_path)
    best = best_trial(df)
    best_p = params_of_row(best, base)
    header = (f"# ariojax tune: best of {len(df)} trials ({config.strategy}"
              f"{', ' + config.sampler if config.strategy == 'optuna' else ''}) on "
              f"{', '.join(Path(f).stem for f in config.families)}, {config.n} scenes each, seed {config.seed}\n"
              f"# trial {int(best.trial)}: score {best.score:.4f}, success {best.success:.3f}, collision "
              f"{best.collision:.3f}, time {best.time:.2f} s, clearance {best.clearance:.3f} m "
              f"(base: success {baseline.success.iloc[0]:.3f}, score {baseline.score.iloc[0]:.4f})\n")
    (out / "best_params.toml").write_text(header + params_to_toml(best_p))
    tune_report(df, baseline.iloc[0], space, out, config, heatmap_y=heatmap_y)
    return df


def _complete_numbers(out: Path, config: TuneConfig, batch: int) -> set[int]:
    from optuna.trial import TrialState

    study = open_study(out, config.sampler, config.seed, batch, config.objective is None)
    return {t.number for t in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))}


# ----------------------------------------------------------------------------- report

def heatmap_axes(space: ss.SearchSpace, heatmap_y: str | None = None) -> tuple[str, str | None]:
    """(x, y) dimensions of the success heatmap: gamma (or the first dimension) against ``heatmap_y``
    (default: the first searched threshold of THRESHOLDS, else the first other dimension); y is None
    for a one-dimensional space."""
    names = list(space.names)
    x = "gamma" if "gamma" in names else names[0]
    if heatmap_y is not None:
        if heatmap_y not in names or heatmap_y == x:
            raise ValueError(f"--heatmap-y: {heatmap_y!r} is not a searched dimension other than {x} "
                             f"(searched: {', '.join(names)})")
        return x, heatmap_y
    others = [n for n in names if n != x]
    thresholds = [n for n in THRESHOLDS if n in others]
    return x, (thresholds or others or [None])[0]


def _edges(values: np.ndarray, dim: ss.Dim, bins: int) -> np.ndarray:
    if dim.log:
        return np.geomspace(dim.lo, dim.hi, bins + 1)
    return np.linspace(dim.lo, dim.hi, bins + 1)


def heatmap_table(df: pd.DataFrame, space: ss.SearchSpace, x: str, y: str, value: str = "clean_success",
                  bins: int = 8) -> pd.DataFrame:
    """Mean ``value`` per (y, x) cell: the grid's own values when there are at most ``bins`` of each,
    else ``bins`` bins per axis (log-spaced for log dimensions); NaN where no trial fell."""
    dims = {d.name: d for d in space.dims}
    cols = {}
    for name in (x, y):
        v = df[f"p_{name}"].to_numpy(float)
        if len(np.unique(v)) <= bins:
            cols[name] = np.round(v, 6)
        else:
            e = _edges(v, dims[name], bins)
            i = np.clip(np.searchsorted(e, v, side="right") - 1, 0, bins - 1)
            mid = np.sqrt(e[:-1] * e[1:]) if dims[name].log else 0.5 * (e[:-1] + e[1:])
            cols[name] = np.round(mid[i], 6)
    t = pd.DataFrame({x: cols[x], y: cols[y], value: df[value].to_numpy(float)})
    return t.pivot_table(index=y, columns=x, values=value, aggfunc="mean").sort_index().sort_index(axis=1)


def tune_report(df: pd.DataFrame, baseline: pd.Series, space: ss.SearchSpace, out: Path, config: TuneConfig,
                heatmap_y: str | None = None) -> Path:
    """Write report.md with success_heatmap.png and pareto.png into ``out``; print the summary table."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ariojax.report import _has_tabulate, _savefig, print_table, write_markdown

    out = Path(out)
    x, y = heatmap_axes(space, heatmap_y)
    figs = []
    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    if y is None:
        g = df.groupby(f"p_{x}")["clean_success"].mean()
        ax.plot(g.index, g.values, "o-")
        ax.set_xlabel(x)
        ax.set_ylabel("clean success rate")
        ax.set_ylim(-0.02, 1.02)
        if next(d for d in space.dims if d.name == x).log:
            ax.set_xscale("log")
        caption = f"Clean success rate against {x}"
    else:
        h = heatmap_table(df, space, x, y)
        im = ax.imshow(h.to_numpy(float), origin="lower", vmin=0, vmax=1, cmap="viridis", aspect="auto")
        ax.set_xticks(range(h.shape[1]), [f"{v:.3g}" for v in h.columns], rotation=45)
        ax.set_yticks(range(h.shape[0]), [f"{v:.3g}" for v in h.index])
        ax.set_xlabel(x)
        ax.set_ylabel(y)
        for (i, j), v in np.ndenumerate(h.to_numpy(float)):
            if np.isfinite(v):
                ax.text(j, i, f"{v:.0%}", ha="center", va="center", fontsize=7,
                        color="white" if v < 0.6 else "black")
        fig.colorbar(im, ax=ax, label="clean success rate (mean over the other dimensions)")
        caption = f"Clean success rate over {x} x {y}"
    figs.append((caption, _savefig(fig, out / "success_heatmap.png")))

    vals = df[["clean_success", "clearance"]].to_numpy(float)
    front = pareto_mask(vals, [True, True])
    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    ax.scatter(vals[~front, 0], vals[~front, 1], s=14, c="0.6", label="trials")
    f = np.argsort(vals[front, 0])
    ax.plot(vals[front][f, 0], vals[front][f, 1], "o-", c="C3", label="Pareto front")
    ax.scatter([baseline.clean_success], [baseline.clearance], marker="*", s=160, c="C0", label="base parameters")
    best = best_trial(df)
    ax.scatter([best.clean_success], [best.clearance], marker="D", s=60, facecolors="none", edgecolors="k",
               label=f"best (trial {int(best.trial)})")
    ax.set_xlabel("clean success rate")
    ax.set_ylabel(f"mean minimum clearance, m (clipped at {CLEARANCE_CAP})")
    ax.legend(fontsize=8)
    figs.append(("Pareto front: clean success against clearance", _savefig(fig, out / "pareto.png")))

    show = ["clean_success", "success", "collision", "time", "clearance", "t_grasp_median_s", "escapes", "score"]
    dims = [f"p_{n}" for n in space.names]
    top = df.sort_values(["score", "trial"], ascending=[False, True]).head(10)
    table = pd.concat([baseline.to_frame().T.assign(trial="base"), top])[["trial"] + dims + show]
    table = table.set_index("trial")
    summary = table.loc[["base", *top.trial.iloc[:5].tolist()]].drop(columns=dims).astype(float)
    summary.index = summary.index.map(str)
    summary.index.name = "trial"
    print_table(summary, title="ariojax tune: base parameters and the best trials")
    md = (lambda t: t.to_markdown()) if _has_tabulate() else (lambda t: "```\n" + t.to_string() + "\n```")
    changed = {n: (float(baseline[f"p_{n}"]), float(best[f"p_{n}"])) for n in space.names}
    lines = [f"# Parameter search ({config.strategy}{', ' + config.sampler if config.strategy == 'optuna' else ''})",
             "", f"{len(df)} trials x {int(df.episodes.iloc[0])} episodes ({', '.join(Path(f).stem for f in config.families)}; "
             f"{config.n} scenes each, seed {config.seed}, {config.width}x{config.height}); every trial ran on the same "
             "scenes with the same episode keys (common random numbers).", "",
             f"Objectives: success (max), collision (min), time = mean time to grasp with failures at the horizon "
             f"(min), clearance = mean minimum clearance clipped at {CLEARANCE_CAP} m (max). "
             f"Score = {' + '.join(f'{w:g} x {k}' for k, w in config.weights.items())}.", "",
             "## Best against the base parameters", "",
             md(pd.DataFrame(changed, index=["base", f"best (trial {int(best.trial)})"]).T), "",
             "## Trials (base and the top 10 by score)", "", md(table), ""]
    return write_markdown(out, lines, figs)


def default_space_path() -> Path:
    """The shipped default search space (scenarios/spaces/default_space.toml)."""
    return sc.scenario_dir() / "spaces" / "default_space.toml"


def resolve_space_path(name: str | Path | None) -> Path:
    """A space file path, the name of a shipped space (``default_space``), or the default for None."""
    if name is None:
        return default_space_path()
    p = Path(name)
    if p.exists() or p.suffix == ".toml":
        return p
    cand = sc.scenario_dir() / "spaces" / f"{name}.toml"
    if cand.exists():
        return cand
    known = sorted(x.stem for x in (sc.scenario_dir() / "spaces").glob("*.toml"))
    raise ValueError(f"{name}: no such search-space file, and not a shipped space (known: {', '.join(known)})")
