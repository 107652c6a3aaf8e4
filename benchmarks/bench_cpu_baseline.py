"""Benchmark: the CPU baseline - the same scenes in MuJoCo's C simulator, one process per core.

What a user without batched MJX would run: per scene, ``ariojax.hw.mujoco_driver.MujocoDriver`` (MuJoCo C
``mj_step`` at the model timestep, wrist depth by ``mj_multiRay``, the scene's sensor model, scripted
mocap paths, the sim's grasp test), the simulator's ground-truth perception
(``ariojax.hw.perceive.ground_truth_perception``: ``ariojax.perception.target.target_from_mask``, jitted) and the
planner on the CPU: the jitted ``plan_step`` or the NumPy reference ``ariojax.reference.step.plan_step``,
whichever is faster per step on this machine (``--planner auto`` times both on a real frame first).
The loop per planner tick (every dt_plan): physics up to the tick, frame, joints, perception,
plan_step, command sent (held until the next tick). Scenes: ``scenario.sample`` of each family, as
``bench_batch.py`` draws them.

Every worker process (``--procs``, default one per core) is pinned to one core with JAX on the CPU
and one thread (``XLA_FLAGS=--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1``); they
compile first (shared persistent compilation cache), wait at a barrier, then run their episodes at
the same time. episodes_per_s = sum over workers of episodes / wall time.

JSON lines: bench="cpu_baseline_planner" (jitted vs reference plan_step ms on a real frame), then per
family bench="cpu_baseline": device (CPU model), family, resolution, procs, episodes, horizon_s,
planner, episodes_per_s, seconds_per_episode (median), part_s (mean seconds per episode in physics /
frame / perception / plan_step), compile_s, timestep_s, mj_step_us (bare ``mj_step``) and driver_substep_us (the
driver's substep: mocap paths, controls and grasp test, jitted JAX helpers, around ``mj_step``), and
episodes_per_s_if_bare_mj_step: the same episodes with the physics part replaced by bare ``mj_step``
calls (a bound for a leaner C loop than the driver's; the stronger baseline to compare against).

Smoke run: ``python benchmarks/bench_cpu_baseline.py --procs 1 --episodes 1 --horizon 0.5 --resolution 16x12``.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from ariojax.xla_flags import CPU_SCHEDULER  # noqa: E402

ONE_THREAD = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1 " + CPU_SCHEDULER
FAMILIES = ("dynamic_obstacle", "clutter")
TIMESTEP_ENV = "ARIOJAX_BASELINE_TIMESTEP"


def cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    import platform
    return platform.processor() or "cpu"


def setup_process(cache: str | None, core: int | None) -> None:
    """JAX on the CPU with one thread (before JAX is imported), optionally pinned to one core."""
    if core is not None and hasattr(os, "sched_setaffinity"):
        cores = sorted(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cores[core % len(cores)]})
    os.environ["JAX_PLATFORMS"] = "cpu"
    os.environ["XLA_FLAGS"] = ONE_THREAD
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import jax
    if cache:
        jax.config.update("jax_compilation_cache_dir", cache)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)


def parse_res(s: str) -> tuple[int, int]:
    w, h = (int(x) for x in s.lower().split("x"))
    return w, h


# ----------------------------------------------------------------------------- one episode

class Planner:
    """plan_step on the CPU: 'jit' (jax.jit(plan_step)) or 'reference' (NumPy)."""

    def __init__(self, kind: str, params, robot, camera):
        import jax
        import numpy as np

        from ariojax.planner.step import init_state
        self.kind, self.params, self.robot, self.camera = kind, params, robot, camera
        if kind == "jit":
            from ariojax.hw.loop import compile_step
            self.step, self.compile_s = compile_step(params, robot, camera)
            self.init = lambda: init_state(robot)  # noqa: E731
        elif kind == "reference":
            from ariojax.reference.step import plan_step as ref_step
            np_robot = jax.tree.map(np.asarray, robot)
            self.step = lambda s, o: ref_step(s, o, params, np_robot, camera)  # noqa: E731
            self.init = lambda: jax.tree.map(np.asarray, init_state(robot))  # noqa: E731
            self.compile_s = 0.0
        else:
            raise ValueError(f"--planner must be auto, jit or reference, got {kind!r}")


def run_episode(world, scene, camera, planner: Planner, perception, horizon: float, dt_plan: float,
                seed: int, parts: dict) -> float:
    """One closed-loop episode in MuJoCo C; adds seconds per part into ``parts``; -> wall seconds."""
    import numpy as np

    from ariojax.hw.loop import make_observation_np
    from ariojax.hw.mujoco_driver import MujocoDriver

    import jax

    t_start = time.perf_counter()
    # device (CPU) arrays: the driver's jitted per-substep helpers take the scene as an argument, and
    # NumPy leaves would be converted on every call
    drv = MujocoDriver(world, jax.device_put(scene), camera, realtime=False, seed=seed)
    p_ext = np.asarray(scene.p_ext, np.float32) if bool(np.asarray(scene.has_p_ext)) else None
    state = planner.init()
    pstate = perception.state
    n_ticks = int(round(horizon / dt_plan))
    clock = time.perf_counter
    for k in range(n_ticks):
        t = k * dt_plan
        a = clock()
        drv.wait_until(t)
        b = clock()
        frame = drv.read_frame()
        js = drv.read_joints()
        c = clock()
        pstate, target = perception.fn(pstate, frame, camera)
        obs = make_observation_np(frame.depth, target, js.q, t, p_ext)
        d = clock()
        state, cmd, _ = planner.step(state, obs)
        drv.send_joint_rates(np.asarray(cmd.qdot, np.float64))
        drv.send_wheels(np.asarray(cmd.wheels, np.float64))
        drv.send_gripper(bool(np.asarray(cmd.gripper)))
        e = clock()
        parts["physics"] += b - a
        parts["frame"] += c - b
        parts["perception"] += d - c
        parts["plan_step"] += e - d
    a = clock()
    drv.wait_until(n_ticks * dt_plan)
    parts["physics"] += clock() - a
    drv.close()
    return time.perf_counter() - t_start


def load(family: str, width: int, height: int):
    from ariojax import scenario as sc
    from ariojax.robot import load_camera_params
    from ariojax.sim.scene import build_world

    fam = sc.load_family(sc.resolve_family_path(family))
    world = build_world(sc.merged_spec([fam]))
    if os.environ.get(TIMESTEP_ENV):   # --timestep: the physics step of the driver (workers inherit it)
        world.mj_model.opt.timestep = float(os.environ[TIMESTEP_ENV])
    # colour at the depth resolution (color_scale 1): the driver casts one ray per depth pixel, as the
    # batched renderer does (the DS325's 2x colour image would cast 4x the rays)
    return fam, world, load_camera_params(width=width, height=height, color_scale=1.0)


def scene_batch(fam, world, n: int, seed: int = 0):
    """The first n scenes of the family (as bench_batch.py samples them), as NumPy pytrees."""
    import jax
    import numpy as np

    from ariojax import scenario as sc
    from ariojax.robot import load_robot_params
    from ariojax.sim.scene import index_scene

    scenes = jax.device_get(sc.sample(fam, sc.family_key(seed, fam), n, load_robot_params(), spec=world.spec))
    return [jax.tree.map(np.asarray, index_scene(scenes, i)) for i in range(n)]


# ----------------------------------------------------------------------------- workers

def worker(rank: int, family: str, res: str, scenes: list, horizon: float, planner_kind: str, cache: str,
           barrier, queue, pin: bool) -> None:
    """Compile, wait for the others, run the episodes; put (rank, times, parts, compile_s) on ``queue``."""
    try:
        setup_process(cache, rank if pin else None)
        from ariojax.params import PlannerParams
        from ariojax.hw.perceive import ground_truth_perception

        w, h = parse_res(res)
        fam, world, camera = load(family, w, h)
        params = PlannerParams()
        t0 = time.perf_counter()
        planner = Planner(planner_kind, params, world.robot, camera)
        perception = ground_truth_perception()
        perception.warm_up(camera)
        parts = dict(physics=0.0, frame=0.0, perception=0.0, plan_step=0.0)
        run_episode(world, scenes[0], camera, planner, perception, 2 * float(params.dt_plan), float(params.dt_plan),
                    0, dict(parts))  # warm-up: compiles the driver's jitted helpers
        compile_s = time.perf_counter() - t0
        barrier.wait()
        times = [run_episode(world, s, camera, planner, perception, horizon, float(params.dt_plan), rank * 1000 + i,
                             parts) for i, s in enumerate(scenes)]
        queue.put((rank, times, parts, compile_s, None))
    except Exception as err:  # noqa: BLE001 - reported by the parent
        import traceback
        try:
            barrier.abort()
        except Exception:  # noqa: BLE001
            pass
        queue.put((rank, None, None, None, traceback.format_exc() + str(err)))


def choose_planner(family: str, res: str, scene, cache: str, n: int = 40) -> tuple[str, dict]:
    """Time jitted vs NumPy plan_step on a real frame of ``scene`` (and mj_step vs a driver substep)."""
    import jax
    import mujoco
    import numpy as np

    from ariojax.params import PlannerParams
    from ariojax.hw.loop import make_observation_np
    from ariojax.hw.mujoco_driver import MujocoDriver
    from ariojax.hw.perceive import ground_truth_perception

    w, h = parse_res(res)
    _, world, camera = load(family, w, h)
    params = PlannerParams()
    drv = MujocoDriver(world, jax.device_put(scene), camera, realtime=False)
    drv.wait_until(1.0)
    frame = drv.read_frame()
    per = ground_truth_perception()
    _, target = per.fn(None, frame, camera)
    obs = make_observation_np(frame.depth, target, drv.read_joints().q, 1.0, None)
    ms = {}
    for kind in ("jit", "reference"):
        pl = Planner(kind, params, world.robot, camera)
        state = pl.init()
        jax.block_until_ready(pl.step(state, obs))
        ts = []
        for _ in range(n if kind == "jit" else max(5, n // 4)):
            t0 = time.perf_counter()
            jax.block_until_ready(pl.step(state, obs))
            ts.append(time.perf_counter() - t0)
        ms[kind] = float(np.median(ts)) * 1e3
    best = min(ms, key=ms.get)
    return best, dict(plan_step_jit_ms=ms["jit"], plan_step_reference_ms=ms["reference"],
                      **substep_timing(world, drv))


def substep_timing(world, drv) -> dict:
    """Bare ``mj_step`` vs the driver's whole substep (mocap, controls, grasp test around it), us each."""
    import mujoco
    t0 = time.perf_counter()
    for _ in range(200):
        drv._substep()
    sub_us = (time.perf_counter() - t0) / 200 * 1e6
    m, d = drv.sim.m, mujoco.MjData(drv.sim.m)
    d.qpos[:] = drv.sim.d.qpos
    d.mocap_pos[:], d.mocap_quat[:] = drv.sim.d.mocap_pos, drv.sim.d.mocap_quat
    t0 = time.perf_counter()
    for _ in range(1000):
        mujoco.mj_step(m, d)
    return dict(mj_step_us=(time.perf_counter() - t0) / 1000 * 1e6, driver_substep_us=sub_us)


def run_family(family: str, res: str, procs: int, episodes: int, horizon: float, planner: str, pin: bool,
               cache: str, seed: int = 0) -> dict:
    from _common import emit
    import numpy as np

    w, h = parse_res(res)
    fam, world, _ = load(family, w, h)
    scenes = scene_batch(fam, world, procs * episodes, seed)
    if planner == "auto":
        planner, info = choose_planner(family, res, scenes[0], cache)
        emit(bench="cpu_baseline_planner", device=cpu_name(), family=family, resolution=res, chosen=planner, **info)
    else:
        import jax

        from ariojax.hw.mujoco_driver import MujocoDriver
        drv = MujocoDriver(world, jax.device_put(scenes[0]), load(family, w, h)[2], realtime=False)
        drv.wait_until(1.0)
        info = substep_timing(world, drv)
    ctx = mp.get_context("spawn")
    barrier = ctx.Barrier(procs)
    queue = ctx.Queue()
    workers = [ctx.Process(target=worker, args=(r, family, res, scenes[r * episodes:(r + 1) * episodes], horizon,
                                                 planner, cache, barrier, queue, pin)) for r in range(procs)]
    for p in workers:
        p.start()
    results = [queue.get(timeout=3600) for _ in workers]
    for p in workers:
        p.join()
    errors = [r[4] for r in results if r[4]]
    if errors:
        raise RuntimeError("cpu baseline worker failed:\n" + errors[0])
    times = [t for r in results for t in r[1]]
    eps = sum(len(r[1]) / sum(r[1]) for r in results)
    n_ep = len(times)
    parts = {k: sum(r[2][k] for r in results) / n_ep for k in results[0][2]}
    row = dict(bench="cpu_baseline", device=cpu_name(), family=family, resolution=res, procs=procs, episodes=n_ep,
               horizon_s=horizon, planner=planner, episodes_per_s=eps, seconds_per_episode=float(np.median(times)),
               part_s={k: round(v, 4) for k, v in parts.items()},
               compile_s=float(np.median([r[3] for r in results])), timestep_s=float(world.mj_model.opt.timestep))
    row.update(info)
    if info:
        # the same loop with each substep costing a bare mj_step (no mocap / grasp / control glue around
        # it): physics time per episode replaced by n_steps x mj_step_us -- a bound for a leaner C loop
        n_steps = horizon / float(world.mj_model.opt.timestep)
        t_ep = row["seconds_per_episode"]
        t_bare = t_ep - parts["physics"] + n_steps * info["mj_step_us"] * 1e-6
        row["episodes_per_s_if_bare_mj_step"] = eps * t_ep / max(t_bare, 1e-9)
    return emit(**row)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--families", default=",".join(FAMILIES))
    ap.add_argument("--resolution", default="160x120")
    ap.add_argument("--procs", type=int, default=0, help="worker processes (0: one per allowed core)")
    ap.add_argument("--episodes", type=int, default=2, help="episodes per worker")
    ap.add_argument("--horizon", type=float, default=20.0)
    ap.add_argument("--planner", default="auto", choices=("auto", "jit", "reference"))
    ap.add_argument("--no-pin", action="store_true", help="do not pin each worker to a core")
    ap.add_argument("--timestep", type=float, default=None,
                    help="physics timestep, s (default: the model's; bench_batch's dt<ms> variants)")
    args = ap.parse_args(argv)
    if args.timestep:
        os.environ[TIMESTEP_ENV] = str(args.timestep)
    procs = args.procs or (len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count())
    planner = args.planner
    with tempfile.TemporaryDirectory(prefix="ariojax_cpu_cache_") as cache:
        setup_process(cache, None)
        for fam in args.families.split(","):
            if fam:   # "auto" times both planners on the first family and keeps the faster
                planner = run_family(fam, args.resolution, procs, args.episodes, args.horizon, planner,
                                     not args.no_pin, cache)["planner"]


if __name__ == "__main__":
    main()
