"""Benchmark: batched closed-loop MJX episodes (render, perceive, plan_step, physics) on one device.

Each row is one (family, resolution, batch): ``jit(vmap(rollout))`` of ``ariojax.sweep.make_batch_runner``
(the sweep's own runner: metrics only) over ``batch`` scenes sampled from the family, each a full
closed-loop episode of ``--horizon`` s (planner at 1 / dt_plan = 4 Hz, physics 0.01 s). The family's own
model layout is used (``scenario.merged_spec([family])``, what ``ariojax sweep FAMILY`` compiles).

JSON lines (keys: docs/architecture.md, "Benchmark output"): bench="batch", device, family, resolution, batch, horizon_s,
episodes_per_s (batch / median wall time of ``--reps`` timed calls after compile), seconds_for_10k_episodes
(10,000 / episodes_per_s), median_s, times_s, compile_s (``lower().compile()``), peak_mem_per_scene_mb
(device ``memory_stats()['peak_bytes_in_use']`` / batch when the process peak rose during this row, else
the executable's ``memory_analysis`` total: ``mem_source`` says which), exec_mem_per_scene_mb
(memory_analysis: arguments + outputs + temporaries), world_steps_per_s, rays_per_s, and, with
``--cpu-baseline FILE`` (the JSON lines of ``bench_cpu_baseline.py`` run on this machine's CPUs in the
same command), cpu_baseline_episodes_per_s and speedup_vs_cpu_baseline for the same family and
resolution. Rows that do not fit say ``skipped`` (out of memory at compile or run) instead.

``--profile`` times the pieces at one batch instead (bench="batch_profile"): render (fused vs vmapped
``mjx.ray``), one planner tick of physics (n_sub ``mjx.step``) and ``plan_step``, each vmapped alone on
the scenes' start states, and the full rollout with physics variants (``--variants``).

CPU smoke run: ``python benchmarks/bench_batch.py --batches 2 --resolutions 16x12 --horizon 1 --reps 1``.
"""

from __future__ import annotations

import argparse
import dataclasses
import gc
import json
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import emit  # noqa: E402

FAMILIES = ("dynamic_obstacle", "clutter")
RESOLUTIONS = ("80x60", "160x120", "320x240")
PIECE_S = 45.0   # --profile: a piece is not started later than this before the deadline
BATCHES = (256, 1024, 4096, 16384)


def parse_res(s: str) -> tuple[int, int]:
    w, h = (int(x) for x in s.lower().split("x"))
    return w, h


def is_oom(err: BaseException) -> bool:
    """``sweep.is_out_of_memory``, imported on call: this script sets up JAX before importing ariojax."""
    from ariojax.sweep import is_out_of_memory
    return is_out_of_memory(err)


def device_info() -> dict:
    import jax
    dev = jax.devices()[0]
    return {"device": dev.device_kind, "platform": dev.platform, "jax": jax.__version__}


def mem_stats() -> dict:
    import jax
    return jax.devices()[0].memory_stats() or {}


def exec_bytes(compiled) -> int | None:
    """Arguments + outputs + temporaries of a compiled executable (XLA's memory analysis), bytes."""
    try:
        ma = compiled.memory_analysis()
    except Exception:  # noqa: BLE001 - not every backend reports it
        return None
    if ma is None:
        return None
    return int(ma.argument_size_in_bytes + ma.output_size_in_bytes + ma.temp_size_in_bytes
               - getattr(ma, "alias_size_in_bytes", 0))


# ----------------------------------------------------------------------------- worlds and variants

def family_world(name: str, variant: dict | None = None):
    """(family, world) with the family's own model layout (``variant``: see :func:`families_world`)."""
    fams, world = families_world([name], variant)
    return fams[0], world


def families_world(names, variant: dict | None = None):
    """(families, world): one model holding every family's obstacles (``scenario.merged_spec``, what
    ``ariojax sweep`` compiles for them; built once a process by ``sweep.scene_world``). ``variant``
    edits the model (profiling): max_geom_pairs, max_contact_points (``SceneSpec``'s contact caps),
    iterations, ls_iterations, no_contact, timestep."""
    import mujoco
    from mujoco import mjx

    from ariojax import scenario as sc, sweep
    from ariojax.sim.scene import compose_spec

    variant = variant or {}
    fams = [sc.load_family(sc.resolve_family_path(n)) for n in names]
    spec = dataclasses.replace(sc.merged_spec(fams), max_geom_pairs=int(variant.get("max_geom_pairs") or 0),
                               max_contact_points=int(variant.get("max_contact_points") or 0))
    world = sweep.scene_world(spec)
    if all(variant.get(k) is None for k in ("iterations", "ls_iterations", "no_contact", "timestep")):
        return fams, world
    m = compose_spec(world.spec, world.source).compile()
    if variant.get("iterations") is not None:
        m.opt.iterations = int(variant["iterations"])
    if variant.get("ls_iterations") is not None:
        m.opt.ls_iterations = int(variant["ls_iterations"])
    if variant.get("no_contact"):
        m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
    if variant.get("timestep") is not None:
        m.opt.timestep = float(variant["timestep"])
    model = mjx.put_model(m)
    return fams, dataclasses.replace(world, mj_model=m, model=model, data0=mjx.make_data(model))


def sample_scenes(fam, world, n: int, seed: int = 0):
    import jax

    from ariojax import scenario as sc, sweep
    from ariojax.robot import load_robot_params

    key = sc.family_key(seed, fam)
    scenes = sc.sample(fam, key, n, load_robot_params(), spec=world.spec)
    keys = sweep.episode_keys(key, 0, n)
    return jax.block_until_ready((scenes, keys))


def take(tree, n: int):
    import jax
    return jax.tree.map(lambda x: x[:n], tree)


# ----------------------------------------------------------------------------- one row

def time_runner(runner, args, reps: int) -> dict:
    """Compile (AOT) and run ``reps`` times: compile_s, times_s, exec bytes; raises on OOM."""
    import jax
    t0 = time.perf_counter()
    compiled = runner.lower(*args).compile()
    compile_s = time.perf_counter() - t0
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        out = compiled(*args)
        jax.block_until_ready(out)
        times.append(time.perf_counter() - t0)
        del out
    return {"compile_s": compile_s, "times_s": times, "exec_bytes": exec_bytes(compiled)}


OUTCOMES = ("success", "gripper_contact", "robot_contact", "table_contact")


def bench_config(fams, world, camera, data: dict, batch: int, horizon: float, reps: int, params,
                 render_method: str = "fused", label: dict | None = None, baseline: dict | None = None,
                 keep: dict | None = None) -> list[dict]:
    """Compile one (resolution, batch) and time it on each family's scenes: one JSON row per family.

    ``data``: {family name: (scenes, keys)} with at least ``batch`` scenes each (same model layout).
    ``keep``: if given, {family name: {metric: per-episode numpy array}} of the last run is stored in it."""
    import jax
    import numpy as np

    res = f"{camera.width}x{camera.height}"
    base = dict(bench="batch", **device_info(), resolution=res, batch=batch, horizon_s=horizon,
                render_method=render_method, n_obstacle_slots=world.spec.n_obstacles, **(label or {}))
    runner, cfg = make_runner(world, camera, horizon, float(params.dt_plan), render_method)
    n_sub = cfg.n_sub(float(world.mj_model.opt.timestep))
    scenes0, keys0 = data[fams[0].name]
    peak0 = mem_stats().get("peak_bytes_in_use", 0)
    rows = []
    try:
        t0 = time.perf_counter()
        compiled = runner.lower(take(scenes0, batch), params, take(keys0, batch)).compile()
        compile_s = time.perf_counter() - t0
        ex = exec_bytes(compiled)
        for fam in fams:
            scenes, keys = (take(x, batch) for x in data[fam.name])
            times = []
            for _ in range(reps):
                t0 = time.perf_counter()
                out = jax.block_until_ready(compiled(scenes, params, keys))
                times.append(time.perf_counter() - t0)
                host = {k: np.asarray(getattr(out, k)) for k in OUTCOMES + ("min_gripper_clearance",
                                                                             "contact_cap_substeps")}
                del out
            if keep is not None:
                keep[fam.name] = host
            med = float(np.median(times))
            eps = batch / med
            peak1 = mem_stats().get("peak_bytes_in_use", 0)
            row = dict(base, family=fam.name, episodes_per_s=eps, seconds_for_10k_episodes=1e4 / eps, median_s=med,
                       times_s=[round(x, 4) for x in times], compile_s=compile_s,
                       world_steps_per_s=eps * cfg.n_ticks * n_sub,
                       rays_per_s=eps * cfg.n_ticks * camera.width * camera.height,
                       n_ticks=cfg.n_ticks, n_sub=n_sub, success_rate=float(host["success"].mean()),
                       gripper_contact_rate=float(host["gripper_contact"].mean()),
                       robot_contact_rate=float(host["robot_contact"].mean()),
                       table_contact_rate=float(host["table_contact"].mean()),
                       contact_cap_episode_rate=float((host["contact_cap_substeps"] > 0).mean()),
                       contact_cap_substeps_max=int(host["contact_cap_substeps"].max()))
            if ex is not None:
                row["exec_mem_per_scene_mb"] = ex / batch / 2**20
            if peak1 > peak0:
                row.update(peak_mem_per_scene_mb=peak1 / batch / 2**20, mem_source="memory_stats.peak_bytes_in_use")
                peak0 = peak1
            elif ex is not None:
                row.update(peak_mem_per_scene_mb=ex / batch / 2**20, mem_source="memory_analysis")
            b = (baseline or {}).get((fam.name, res))
            if b:
                row.update(cpu_baseline_episodes_per_s=b, speedup_vs_cpu_baseline=eps / b)
            rows.append(emit(**row))
    except Exception as err:  # noqa: BLE001
        if not is_oom(err):
            raise
        gc.collect()
        done = {r["family"] for r in rows}
        rows += [emit(**base, family=f.name, skipped="out of memory: " + str(err).splitlines()[0][:200])
                 for f in fams if f.name not in done]
    return rows


def bench_row(fam, world, camera, scenes, keys, batch: int, horizon: float, reps: int, params,
              render_method: str = "fused", label: dict | None = None, baseline: dict | None = None) -> dict:
    """One family's row (:func:`bench_config` with one family)."""
    return bench_config([fam], world, camera, {fam.name: (scenes, keys)}, batch, horizon, reps, params,
                        render_method, label, baseline)[0]


def compare_variants(names, res: str, batch: int, horizon: float, variants: list[str], params,
                     baseline: dict | None = None) -> None:
    """Paired comparison of physics variants (``variant_opts``) on the same scenes and keys: one
    bench="batch" row per (variant, family) with ``variant``, then bench="batch_compare" rows with,
    against the first variant, the fraction of episodes whose outcome differs (``flip_<metric>``)
    and the median |difference| of min_gripper_clearance."""
    import numpy as np

    from ariojax.robot import load_camera_params

    w, h = parse_res(res)
    camera = load_camera_params(width=w, height=h)
    fam_objs, world = families_world(names)
    data = {f.name: sample_scenes(f, world, batch) for f in fam_objs}
    outs = []   # by position: a variant may be listed twice (a determinism check)
    for v in variants:
        _, world_v = families_world(names, variant_opts(v))
        outs.append({})
        bench_config(fam_objs, world_v, camera, data, batch, horizon, 1, params, label={"variant": v},
                     baseline=baseline, keep=outs[-1])
        gc.collect()
    ref = variants[0]
    for j, v in enumerate(variants[1:], start=1):
        for f in fam_objs:
            a, b = outs[0].get(f.name), outs[j].get(f.name)
            if a is None or b is None:
                continue
            row = {f"flip_{k}": float(np.mean(a[k] != b[k])) for k in OUTCOMES}
            # the contact-cap check (sim.contact_caps): flips where neither run was flagged are not the caps'
            clear = (a["contact_cap_substeps"] == 0) & (b["contact_cap_substeps"] == 0)
            row["cap_flagged_rate"] = float(1.0 - clear.mean())
            row.update({f"flip_{k}_unflagged": float(np.mean(a[k][clear] != b[k][clear])) if clear.any() else None
                        for k in OUTCOMES})
            both = (a["min_gripper_clearance"] < 10) & (b["min_gripper_clearance"] < 10)
            row["min_gripper_clearance_median_abs_diff_m"] = float(np.median(np.abs(
                a["min_gripper_clearance"][both] - b["min_gripper_clearance"][both]))) if both.any() else None
            emit(bench="batch_compare", **device_info(), family=f.name, resolution=res, batch=batch,
                 horizon_s=horizon, reference_variant=ref, variant=v, **row)


def make_runner(world, camera, horizon: float, dt_plan: float, render_method: str = "fused"):
    """``sweep.make_batch_runner`` with the rollout's render method set (the default is the sweep's)."""
    import jax

    from ariojax import sweep
    from ariojax.sim.rollout import RolloutConfig, make_rollout

    if render_method == "fused":
        return sweep.make_batch_runner(world, camera, horizon, dt_plan)
    cfg = RolloutConfig(horizon_s=horizon, dt_plan=dt_plan, render_method=render_method)
    cfg = dataclasses.replace(cfg, record_every=max(cfg.n_ticks, 1))
    rollout = make_rollout(world, camera, cfg)
    return jax.jit(jax.vmap(lambda s, p, k: rollout(s, p, k)[0], in_axes=(0, None, 0))), cfg


def read_baseline(path: str | None) -> dict:
    """{(family, resolution): episodes_per_s} from bench_cpu_baseline.py's JSON lines."""
    if not path or not Path(path).exists():
        return {}
    out = {}
    for line in Path(path).read_text().splitlines():
        line = line.strip()
        if line.startswith("{"):
            r = json.loads(line)
            if r.get("bench") == "cpu_baseline" and "episodes_per_s" in r:
                out[(r["family"], r["resolution"])] = r["episodes_per_s"]
    return out


# ----------------------------------------------------------------------------- profile

def start_data(world, scene):
    """The rollout's initial MJX data of one scene (joints from the scene, fingers open, mocap at t = 0).

    (The model, ``scene_model(world, scene)``, is rebuilt inside each timed function: passed as an
    argument its static fields would be traced.)"""
    import jax.numpy as jnp
    from mujoco import mjx

    from ariojax.sim import grasp
    from ariojax.sim.paths import path_position, path_quat
    from ariojax.sim.scene import park_position, scene_model

    m, idx = world.mj_model, world.index
    region = grasp.grasp_region(m, world.grip_body, [g for g in idx.gripper_geoms
                                                     if m.geom(int(g)).name.startswith("finger_")], idx.finger_qpos)
    model = scene_model(world, scene)
    qpos = jnp.asarray(m.qpos0, jnp.float32)
    qpos = qpos.at[idx.base_xy_qpos].set(scene.base[:2]).at[idx.chain_qpos[0]].set(scene.base[2])
    qpos = qpos.at[idx.chain_qpos[1:]].set(scene.q_arm).at[idx.finger_qpos].set(region.open_max)
    pos = jnp.zeros((m.nmocap, 3), jnp.float32).at[world.target_mocap].set(path_position(scene.target.path, 0.0))
    pos = pos.at[world.table_mocap].set(jnp.where(scene.table.active, path_position(scene.table.path, 0.0),
                                                  jnp.array([100.0, 0.0, -50.0])))
    quat = jnp.zeros((m.nmocap, 4), jnp.float32).at[:, 0].set(1.0)
    quat = quat.at[world.target_mocap].set(path_quat(scene.target.path, 0.0))
    if world.spec.n_obstacles:
        import jax
        op = jax.vmap(path_position, in_axes=(0, None))(scene.obstacles.path, 0.0)
        park = jnp.asarray([park_position(i) for i in range(world.spec.n_obstacles)], jnp.float32)
        pos = pos.at[world.obstacle_mocap].set(jnp.where(scene.obstacles.active[:, None], op, park))
        quat = quat.at[world.obstacle_mocap].set(jax.vmap(path_quat, in_axes=(0, None))(scene.obstacles.path, 0.0))
    d = world.data0.replace(qpos=qpos, mocap_pos=pos, mocap_quat=quat)
    return mjx.camlight(model, mjx.kinematics(model, d))


def render_agreement(a, b) -> dict:
    """How two frames (fused vs ``mjx.ray``) agree: fractions of equal seg / RGB / depth pixels, of
    pixels that hit in one and miss (depth 0) in the other, of pixels hit in both whose depths differ
    by more than 100 ppm, and the largest relative depth difference where both hit (ppm)."""
    import jax.numpy as jnp

    hit_a, hit_b = a.depth > 0, b.depth > 0
    both = hit_a & hit_b
    rel = jnp.where(both, jnp.abs(a.depth - b.depth) / jnp.where(both, b.depth, 1.0), 0.0)
    return dict(seg_equal=float(jnp.mean(a.seg == b.seg)), rgb_equal=float(jnp.mean(a.rgb == b.rgb)),
                depth_exact=float(jnp.mean(a.depth == b.depth)), hit_miss_differ=float(jnp.mean(hit_a != hit_b)),
                depth_rel_gt_100ppm=float(jnp.sum(rel > 1e-4) / jnp.maximum(jnp.sum(both), 1)),
                depth_max_rel_ppm_where_both_hit=1e6 * float(jnp.max(rel)))


def time_fn(fn, *args, reps: int = 5) -> dict:
    import jax
    import numpy as np
    t0 = time.perf_counter()
    compiled = jax.jit(fn).lower(*args).compile()
    compile_s = time.perf_counter() - t0
    out = jax.block_until_ready(compiled(*args))
    times = []
    for _ in range(reps):
        del out
        t0 = time.perf_counter()
        out = jax.block_until_ready(compiled(*args))
        times.append(time.perf_counter() - t0)
    return {"median_s": float(np.median(times)), "compile_s": compile_s, "exec_bytes": exec_bytes(compiled),
            "out": out}


def profile(fam_name: str, res: str, batch: int, horizon: float, variants: list[str], params,
            rollouts: tuple[str, ...] = ("default",), rollout_renders: tuple[str, ...] = ("fused",),
            names: list[str] | None = None, deadline: float | None = None) -> None:
    """The pieces at one (resolution, batch) (module docstring); ``names``: the families of a merged
    model (default the family alone); ``deadline`` (perf_counter time): skip pieces that would start
    less than PIECE_S before it."""
    import jax
    import jax.numpy as jnp
    import numpy as np
    from mujoco import mjx

    from ariojax.planner.step import init_state, plan_step
    from ariojax.planner.types import Observation
    from ariojax.robot import load_camera_params
    from ariojax.perception.segmentation import segmentation_perception
    from ariojax.sim.render import render
    from ariojax.sim.scene import scene_model

    w, h = parse_res(res)
    camera = load_camera_params(width=w, height=h)
    names = list(names or [fam_name])
    fams, world = families_world(names)
    fam = fams[names.index(fam_name)]
    scenes, keys = sample_scenes(fam, world, batch)
    base = dict(bench="batch_profile", **device_info(), family=fam.name, resolution=res, batch=batch,
                n_obstacle_slots=world.spec.n_obstacles)
    late = lambda: deadline is not None and time.perf_counter() > deadline - PIECE_S  # noqa: E731
    datas = jax.jit(jax.vmap(lambda s: start_data(world, s)))(scenes)
    cam = world.index.wrist_cam
    frames = {}

    def render_fn(world_v, method):
        return lambda s, d: jax.vmap(lambda ss, dd: render(scene_model(world_v, ss), dd, cam, camera,
                                                           method=method))(s, d)
    for method in ("fused", "mjx"):
        if late():
            emit(**base, part=f"render_{method}", skipped="not run: time budget")
            continue
        fn = render_fn(world, method)
        try:
            t = time_fn(fn, scenes, datas)
            frames[method] = t.pop("out")
            emit(**base, part=f"render_{method}", median_ms=t["median_s"] * 1e3, compile_s=t["compile_s"],
                 rays_per_s=batch * w * h / t["median_s"],
                 exec_mem_per_scene_mb=(t["exec_bytes"] or 0) / batch / 2**20)
        except Exception as err:  # noqa: BLE001
            if not is_oom(err):
                raise
            emit(**base, part=f"render_{method}", skipped="out of memory")
    if len(frames) == 2:
        a, b = frames["fused"], frames["mjx"]
        emit(**base, part="render_agreement", **render_agreement(a, b))
    frames = None
    def substeps(world_v) -> int:
        return int(round(float(params.dt_plan) / float(world_v.mj_model.opt.timestep)))

    def physics(world_v):
        n_sub = substeps(world_v)

        def tick(s, d):
            m = scene_model(world_v, s)

            def sub(d, _):
                return mjx.step(m, d), None
            d, _ = jax.lax.scan(sub, d, None, length=n_sub)
            return d
        return lambda s, d: jax.vmap(tick)(s, d)

    def physics_row(v):
        _, world_v = families_world(names, variant_opts(v))
        datas_v = jax.jit(jax.vmap(lambda s: start_data(world_v, s)))(scenes)
        t = time_fn(physics(world_v), scenes, datas_v, reps=3)
        d1 = t.pop("out")
        n_sub = substeps(world_v)
        niter = np.asarray(d1._impl.solver_niter)
        emit(**base, part="physics_tick", variant=v, median_ms=t["median_s"] * 1e3, compile_s=t["compile_s"],
             n_sub=n_sub, world_steps_per_s=batch * n_sub / t["median_s"], ncon=int(d1._impl.contact.dist.shape[-1]),
             nefc=int(d1._impl.efc_J.shape[-2]), solver_niter_mean=float(niter.mean()),
             solver_niter_max=int(niter.max()))

    for v in variants:
        if late():
            emit(**base, part=f"physics_tick:{v}", skipped="not run: time budget")
            continue
        guarded(base, f"physics_tick:{v}", physics_row, v)
    perceive = segmentation_perception(world.target_geom, camera)
    robot = world.robot

    def planner(fr, d):
        target = perceive(fr.rgb, fr.depth, fr.seg)
        q = d.qpos[world.index.chain_qpos]
        obs = Observation(depth=fr.depth, target=target, q=q, t=jnp.asarray(0.25, jnp.float32),
                          p_ext=jnp.zeros(6, jnp.float32), has_p_ext=jnp.asarray(False))
        return plan_step(init_state(robot), obs, params, robot, camera)

    def planner_row():
        fr = jax.jit(render_fn(world, "fused"))(scenes, datas)
        t = time_fn(lambda f, d: jax.vmap(planner)(f, d), fr, datas)
        t.pop("out")
        emit(**base, part="perceive+plan_step", median_ms=t["median_s"] * 1e3, compile_s=t["compile_s"],
             exec_mem_per_scene_mb=(t["exec_bytes"] or 0) / batch / 2**20)

    if late():
        emit(**base, part="perceive+plan_step", skipped="not run: time budget")
    else:
        guarded(base, "perceive+plan_step", planner_row)
    for v in rollouts:
        if late():
            emit(**base, part=f"rollout:{v}", skipped="not run: time budget")
            continue
        _, world_v = families_world(names, variant_opts(v))
        for method in rollout_renders:
            guarded(base, f"rollout:{v}:{method}", bench_row, fam, world_v, camera, scenes, keys, batch, horizon, 1,
                    params, method, label={"variant": v, "profile": True})


def guarded(base: dict, part: str, fn, *args, **kw):
    """Run one profile piece; on an error emit a row saying so and go on with the next piece."""
    try:
        return fn(*args, **kw)
    except Exception as err:  # noqa: BLE001 - a profile reports and continues
        import traceback
        traceback.print_exc()
        gc.collect()
        emit(**base, part=part, error=f"{type(err).__name__}: {str(err).splitlines()[0][:300] if str(err) else ''}")


def variant_opts(v: str) -> dict:
    """Named model variants for --profile: default, lean<k> (max_geom_pairs k), cp<K> (max_contact_points
    K), it<n> (iterations n, ls_iterations 2n), nocontact, dt<ms> (physics timestep ms: fewer substeps
    a tick); joined by '+'."""
    opts: dict = {}
    for part in v.split("+"):
        if part == "default":
            continue
        if part.startswith("lean"):
            opts["max_geom_pairs"] = int(part[4:])
        elif part.startswith("cp"):
            opts["max_contact_points"] = int(part[2:])
        elif part.startswith("it"):
            opts["iterations"] = int(part[2:])
            opts["ls_iterations"] = 2 * int(part[2:])
        elif part == "nocontact":
            opts["no_contact"] = True
        elif part.startswith("dt"):
            opts["timestep"] = float(part[2:]) / 1000.0
        else:
            raise ValueError(f"unknown variant {part!r}")
    return opts


# ----------------------------------------------------------------------------- plots

def plot(paths: list[str], out_dir: str) -> list[Path]:
    """docs PNGs from bench="batch" JSON lines: episodes/s vs batch (per family and resolution) and
    peak memory per scene vs resolution (per batch)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [json.loads(line) for p in paths for line in Path(p).read_text().splitlines() if line.startswith("{")]
    rows = [r for r in rows if r.get("bench") == "batch" and "episodes_per_s" in r and not r.get("profile")]
    if not rows:
        raise ValueError(f"{paths}: no bench='batch' rows with episodes_per_s")
    device = rows[0]["device"]
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = []
    fig, ax = plt.subplots(figsize=(6, 4))
    var = lambda r: r.get("variant", "default")  # noqa: E731
    for (fam, res, v) in sorted({(r["family"], r["resolution"], var(r)) for r in rows}):
        pts = sorted({(r["batch"], r["episodes_per_s"]) for r in rows
                      if r["family"] == fam and r["resolution"] == res and var(r) == v})
        ax.plot([p[0] for p in pts], [p[1] for p in pts], "o-" if v == "default" else "s--",
                label=f"{fam} {res}" + ("" if v == "default" else f" ({v})"))
    ax.set_xscale("log", base=2)
    files.append(_finish_log_plot(fig, ax, "batch (scenes at once)", "episodes / s (20 s closed-loop episodes)",
                                  f"Throughput vs batch, {device}", out / "benchmarks_throughput.png"))
    fig, ax = plt.subplots(figsize=(6, 4))
    mem = [r for r in rows if "peak_mem_per_scene_mb" in r]
    for (fam, b, v) in sorted({(r["family"], r["batch"], var(r)) for r in mem}):
        pts = sorted((parse_res(r["resolution"])[0] * parse_res(r["resolution"])[1], r["peak_mem_per_scene_mb"],
                      r["resolution"]) for r in mem if r["family"] == fam and r["batch"] == b and var(r) == v)
        ax.plot([p[0] for p in pts], [p[1] for p in pts], "o-" if v == "default" else "s--",
                label=f"{fam}, batch {b}" + ("" if v == "default" else f" ({v})"))
        for p in pts:
            ax.annotate(p[2], (p[0], p[1]), fontsize=6)
    ax.set_xscale("log")
    files.append(_finish_log_plot(fig, ax, "depth pixels per frame", "peak device memory per scene, MB",
                                  f"Memory vs resolution, {device}", out / "benchmarks_memory.png"))
    return files


def _finish_log_plot(fig, ax, xlabel: str, ylabel: str, title: str, path: Path) -> Path:
    """Log y axis, labels, grid and legend; save the PNG at ``path`` and close the figure."""
    import matplotlib.pyplot as plt

    ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def tables(paths: list[str]) -> str:
    """Markdown tables of bench="batch", "batch_profile" and "cpu_baseline" JSON lines (docs/benchmarks.md)."""
    rows = [json.loads(line) for p in paths for line in Path(p).read_text().splitlines() if line.startswith("{")]
    out = []
    base = {(r["family"], r["resolution"]): r["episodes_per_s"] for r in rows if r.get("bench") == "cpu_baseline"}
    batch = [r for r in rows if r.get("bench") == "batch"]
    for r in batch:   # rows run before the baseline of the same command: the ratio from its file
        b = base.get((r.get("family"), r.get("resolution")))
        if b and "episodes_per_s" in r and "speedup_vs_cpu_baseline" not in r:
            r.update(cpu_baseline_episodes_per_s=b, speedup_vs_cpu_baseline=r["episodes_per_s"] / b)
    if batch:
        out += ["| family | resolution | batch | episodes/s | s for 10k episodes | peak MB/scene | compile s | "
                "speedup vs CPU baseline | note |", "|---|---|---|---|---|---|---|---|---|"]
        for r in batch:
            if "episodes_per_s" in r:
                sp = f"{r['speedup_vs_cpu_baseline']:.0f}x" if "speedup_vs_cpu_baseline" in r else ""
                fam = r["family"] + (f" ({r['variant']})" if r.get("variant", "default") != "default" else "")
                out.append(f"| {fam} | {r['resolution']} | {r['batch']} | {r['episodes_per_s']:.1f} | "
                           f"{r['seconds_for_10k_episodes']:.1f} | {r.get('peak_mem_per_scene_mb', float('nan')):.2f} | "
                           f"{r['compile_s']:.0f} | {sp} | reps {len(r['times_s'])} |")
            else:
                out.append(f"| {r['family']} | {r['resolution']} | {r['batch']} | | | | | | {r.get('skipped', '')} |")
    cpu = [r for r in rows if r.get("bench") == "cpu_baseline"]
    if cpu:
        out += ["", "| family | resolution | procs | episodes | planner | episodes/s | s/episode | physics / frame / "
                "perception / plan_step s per episode | if bare mj_step, episodes/s |", "|---|---|---|---|---|---|---|---|---|"]
        for r in cpu:
            p = r["part_s"]
            out.append(f"| {r['family']} | {r['resolution']} | {r['procs']} | {r['episodes']} | {r['planner']} | "
                       f"{r['episodes_per_s']:.2f} | {r['seconds_per_episode']:.2f} | {p['physics']:.2f} / "
                       f"{p['frame']:.2f} / {p['perception']:.2f} / {p['plan_step']:.2f} | "
                       f"{r.get('episodes_per_s_if_bare_mj_step', float('nan')):.2f} |")
    prof = [r for r in rows if r.get("bench") == "batch_profile"]
    if prof:
        out += ["", "| piece | batch | median ms | compile s | other |", "|---|---|---|---|---|"]
        keys = ("rays_per_s", "world_steps_per_s", "exec_mem_per_scene_mb", "ncon", "nefc", "seg_equal",
                "rgb_equal", "depth_exact", "depth_max_rel_ppm", "hit_miss_differ", "depth_rel_gt_100ppm",
                "depth_max_rel_ppm_where_both_hit", "skipped", "error")
        for r in prof:
            part = r["part"] + (f" ({r['variant']})" if "variant" in r else "")
            other = ", ".join(f"{k}={r[k]:.4g}" if isinstance(r[k], float) else f"{k}={r[k]}" for k in keys if k in r)
            med = f"{r['median_ms']:.2f}" if "median_ms" in r else ""
            comp = f"{r['compile_s']:.0f}" if "compile_s" in r else ""
            out.append(f"| {part} | {r['batch']} | {med} | {comp} | {other} |")
    return "\n".join(out)


# ----------------------------------------------------------------------------- main

def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--families", default=",".join(FAMILIES))
    ap.add_argument("--resolutions", default=",".join(RESOLUTIONS))
    ap.add_argument("--batches", default=",".join(str(b) for b in BATCHES))
    ap.add_argument("--grid", default=None,
                    help="explicit RES:B1/B2,... pairs (overrides --resolutions/--batches), e.g. 160x120:256/1024")
    ap.add_argument("--horizon", type=float, default=20.0, help="episode length, s")
    ap.add_argument("--reps", type=int, default=2, help="timed calls per row after compile (median)")
    ap.add_argument("--reps-large", type=int, default=None, help="timed calls for batches >= 8192 (default --reps)")
    ap.add_argument("--render", default="fused", choices=("fused", "mjx"))
    ap.add_argument("--cpu-baseline", default=None, help="bench_cpu_baseline.py JSON lines of this machine")
    ap.add_argument("--profile", action="store_true", help="time the pieces (module docstring)")
    ap.add_argument("--variants", default="default", help="--profile physics variants, comma-separated")
    ap.add_argument("--rollouts", default="default", help="--profile: variants of full rollouts timed ('' none)")
    ap.add_argument("--rollout-renders", default="fused", help="--profile: render methods of those rollouts")
    ap.add_argument("--cache", default=None, help="JAX persistent compilation cache directory")
    ap.add_argument("--merged", action="store_true",
                    help="one model for all families (merged_spec, as one sweep over them): one compile per row")
    ap.add_argument("--deadline", type=float, default=None,
                    help="skip rows (and profile pieces) predicted to end later than this many s after the start")
    ap.add_argument("--compare", default=None,
                    help="VARIANTS (comma-separated, first = reference): paired rollouts at --resolutions[0] x "
                         "--batches[0] (compare_variants)")
    ap.add_argument("--variant", default="default", help="physics variant of the grid's model (variant_opts)")
    ap.add_argument("--profile-after", default=None, help="RES:BATCH: after the grid, the --profile pieces")
    ap.add_argument("--plot", nargs="*", default=None, help="JSONL files: write the docs PNGs (no benchmark run)")
    ap.add_argument("--plot-dir", default=str(Path(__file__).resolve().parents[1] / "docs"))
    args = ap.parse_args(argv)
    if args.plot is not None:
        print(tables(args.plot))
        for f in plot(args.plot, args.plot_dir):
            print(f)
        return

    import jax
    if jax.devices()[0].platform == "cpu":
        from _common import setup_cpu
        setup_cpu(0)
    if args.cache:
        jax.config.update("jax_compilation_cache_dir", args.cache)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    from ariojax.params import PlannerParams
    from ariojax.robot import load_camera_params

    params = PlannerParams()
    fams = [f for f in args.families.split(",") if f]
    if args.profile:
        res = args.resolutions.split(",")[0]
        batch = int(args.batches.split(",")[0])
        deadline = time.perf_counter() + args.deadline if args.deadline else None
        for f in (fams[:1] if args.merged else fams):
            profile(f, res, batch, args.horizon, args.variants.split(","), params,
                    tuple(v for v in args.rollouts.split(",") if v), tuple(args.rollout_renders.split(",")),
                    names=fams if args.merged else None, deadline=deadline)
        return
    if args.compare:
        compare_variants(fams, args.resolutions.split(",")[0], int(args.batches.split(",")[0]), args.horizon,
                         args.compare.split(","), params, read_baseline(args.cpu_baseline))
        return
    if args.grid:   # explicit: run in the order given (priority)
        grid = []
        for item in args.grid.split(","):
            r, bs = item.split(":")
            grid += [(r, int(b)) for b in bs.split("/")]
    else:           # ascending expected memory, so the process's peak rises row by row
        grid = [(r, int(b)) for r in args.resolutions.split(",") for b in args.batches.split(",")]
        grid.sort(key=lambda rb: parse_res(rb[0])[0] * parse_res(rb[0])[1] * rb[1])
    baseline = read_baseline(args.cpu_baseline)
    groups = [fams] if args.merged else [[f] for f in fams]
    t_start = time.perf_counter()
    n_max = max(b for _, b in grid)
    for names in groups:
        fam_objs, world = families_world(names)
        data = {f.name: sample_scenes(f, world, n_max) for f in fam_objs}
        if args.variant != "default":
            world = families_world(names, variant_opts(args.variant))[1]
        skipped_from: dict[str, int] = {}
        compile_est, per_scene_px = 90.0, None   # s; s per scene-episode per pixel (from the rows so far)
        for r, b in grid:
            w, h = parse_res(r)
            reps = args.reps_large if (args.reps_large and b >= 4096) else args.reps
            why = None
            if r in skipped_from and b >= skipped_from[r]:
                why = f"not run: batch {skipped_from[r]} already did not fit"
            elif args.deadline and per_scene_px is not None:
                est = compile_est + len(fam_objs) * reps * b * w * h * per_scene_px
                if time.perf_counter() - t_start + est > args.deadline:
                    why = f"not run: time budget (--deadline {args.deadline:.0f} s, estimated {est:.0f} s)"
            if why:
                for f in fam_objs:
                    emit(bench="batch", **device_info(), family=f.name, resolution=r, batch=b,
                         horizon_s=args.horizon, skipped=why)
                continue
            rows = bench_config(fam_objs, world, load_camera_params(width=w, height=h), data, b, args.horizon, reps,
                                params, args.render, baseline=baseline,
                                label=None if args.variant == "default" else {"variant": args.variant})
            ok = [x for x in rows if "skipped" not in x]
            if len(ok) < len(rows):
                skipped_from[r] = b
            if ok:
                compile_est = max(compile_est if per_scene_px is not None else 0.0, ok[0]["compile_s"])
                per_scene_px = max(per_scene_px or 0.0, max(x["median_s"] / (b * w * h) for x in ok))
            gc.collect()
        del data
        gc.collect()
    if args.profile_after:
        res, batch = args.profile_after.split(":")
        for f in fams[:1] if args.merged else fams:
            profile(f, res, int(batch), 2.0, args.variants.split(","), params, (), ("fused",),
                    names=fams if args.merged else None, deadline=(t_start + args.deadline) if args.deadline else None)

if __name__ == "__main__":
    main()
