"""Benchmark: jitted plan_step vs the NumPy reference plan_step, single calls on the CPU.

Prints one JSON object a line (keys: docs/architecture.md, "Benchmark output") per resolution, case and ``call``:

- ``call: jit``: ``jax.jit(plan_step)`` with its pytrees in and out and PlannerParams as arguments
  (what a user who jits plan_step gets, e.g. to change parameters between calls);
- ``call: single_step``: the robot loop's call (``ariojax.hw.loop.compile_step``, i.e.
  ``ariojax.planner.packed.single_step``): configuration bound, NumPy observation in, NumPy trees out,
  the state threaded from call to call.

Keys: bench, device, resolution, case, call, median_ms
(>= 200 single calls, each complete: ``block_until_ready`` or NumPy out), reference_median_ms (the NumPy reference
plan_step on the same inputs, same run, its calls interleaved with the jitted ones so that both see
the same machine load), speedup_vs_reference, compile_s, threads, load_avg_1m. PlannerParams are
passed with array leaves (Python-float leaves would be converted on every call).

Cases (constructed depth images, ARIO at its home pose):
- ``approach``: table plane, a found target, an obstacle inside C beside the gripper (attraction,
  repulsion and pivot run; no local minimum) - the usual frame;
- ``escape``: a wall of obstacle pixels straight ahead with the target behind it, so the local
  minimum is detected and the gap analysis runs (the worst case).

Run: ``python benchmarks/bench_plan_step.py`` (``--cores 1`` pins the process to one core before
JAX starts; ``--parts`` also times pieces of plan_step alone, each jitted with its own dispatch cost,
and a no-work function with plan_step's inputs and outputs: the call floor of the contract).
"""

from __future__ import annotations

import argparse
import os
import time

from _common import device_name, emit, setup_cpu, time_jitted


def make_case(case: str, width: int, height: int, robot, seed: int = 0):
    """(camera, state, obs) of a constructed frame at the given resolution (see the module docstring)."""
    import jax.numpy as jnp
    import numpy as np

    from ariojax.params import camera_params
    from ariojax.planner.step import init_state
    from ariojax.planner.types import Observation, TargetObs

    cam = camera_params(width, height)
    rng = np.random.default_rng(seed)
    vv, uu = np.mgrid[0:height, 0:width].astype(np.float32)
    sx, sy = width / 320.0, height / 240.0
    depth = np.where(vv > 0.45 * height, 0.85 - 0.3 * (vv / height - 0.45), 0.0)        # table, far
    depth = depth + rng.normal(0, 0.002, depth.shape) * (depth > 0)
    tu, tv = 0.55 * width, 0.5 * height
    mask = (np.abs(uu - tu) < 18 * sx) & (np.abs(vv - tv) < 28 * sy)
    depth = np.where(mask, 0.45, depth)
    if case == "approach":
        obstacle = (uu > 0.05 * width) & (uu < 0.3 * width) & (np.abs(vv - 0.5 * height) < 40 * sy)
        depth = np.where(obstacle, 0.16, depth)
    elif case == "escape":
        wall = (np.abs(uu - 0.5 * width) < 70 * sx) & (np.abs(vv - 0.5 * height) < 60 * sy) & ~mask
        depth = np.where(wall | ((np.abs(uu - tu) < 24 * sx) & (np.abs(vv - tv) < 34 * sy) & ~mask), 0.2, depth)
    else:
        raise ValueError(f"unknown case {case!r}")
    depth[rng.random(depth.shape) < 0.01] = 0.0                                           # dropped pixels
    target = TargetObs(found=jnp.asarray(True), uv=jnp.asarray([tu, tv], jnp.float32),
                       d=jnp.asarray(0.45, jnp.float32), wh=jnp.asarray([36 * sx, 56 * sy], jnp.float32),
                       phi=jnp.asarray(0.1, jnp.float32), theta=jnp.asarray(0.0, jnp.float32),
                       mask=jnp.asarray(mask))
    obs = Observation(depth=jnp.asarray(depth, jnp.float32), target=target, q=jnp.asarray(robot.q_home),
                      t=jnp.asarray(1.0, jnp.float32), p_ext=jnp.zeros(6, jnp.float32),
                      has_p_ext=jnp.asarray(False))
    return cam, init_state(robot), obs


def _summary(times_s) -> dict:
    """median / p10 / p90 in ms and the count of a list of call times in seconds."""
    import numpy as np
    t = np.asarray(times_s) * 1e3
    return dict(median_ms=float(np.median(t)), p10_ms=float(np.percentile(t, 10)),
                p90_ms=float(np.percentile(t, 90)), n_calls=len(t))


def _to_numpy(tree):
    import jax
    import numpy as np
    return jax.tree.map(lambda x: np.asarray(x), tree)


def bench(width: int, height: int, case: str, n: int, n_ref: int, threads: int, parts: bool,
          calls: tuple[str, ...] = ("jit", "single_step")) -> list[dict]:
    import jax
    import jax.numpy as jnp

    from ariojax.params import PlannerParams
    from ariojax.planner.step import plan_step
    from ariojax.reference.step import plan_step as ref_plan_step
    from ariojax.robot import load_robot_params

    robot = load_robot_params()
    params = jax.tree.map(jnp.asarray, PlannerParams())     # leaves as arrays, as a robot loop holds them
    cam, state, obs = make_case(case, width, height, robot)
    np_state, np_obs, np_robot = _to_numpy(state), _to_numpy(obs), _to_numpy(robot)
    np_params = PlannerParams()
    _, ref_cmd, _ = ref_plan_step(np_state, np_obs, np_params, np_robot, cam)
    common = dict(bench="plan_step", device=device_name(), resolution=f"{width}x{height}", case=case, batch=1)
    rows = []
    reference = lambda: ref_plan_step(np_state, np_obs, np_params, np_robot, cam)  # noqa: E731
    if "jit" in calls:
        step = jax.jit(lambda s, o, p: plan_step(s, o, p, robot, cam))
        compiled = time_jitted(step, state, obs, params, n=20, warmup=20)       # compile + warm-up
        call = lambda: jax.block_until_ready(step(state, obs, params))[1:]      # noqa: E731
        rows.append(_timed_row(common, "jit", call, reference, n, n_ref, compiled["compile_s"], threads))
    if "single_step" in calls:
        call, compile_s = _single_call(robot, cam, np_state, np_obs, np_params, ref_cmd)
        rows.append(_timed_row(common, "single_step", call, reference, n, n_ref, compile_s, threads))
    for r in rows:   # both calls do what the reference does on this frame
        assert r["mode"] == int(ref_cmd.mode), (r["call"], r["mode"], int(ref_cmd.mode))
    if parts:
        rows += _bench_parts(width, height, case, robot, params, cam, state, obs, n)
    return rows


def _single_call(robot, cam, np_state, np_obs, np_params, ref_cmd):
    """(call, compile_s) of the robot loop's call (``ariojax.hw.loop.compile_step``:
    ``ariojax.planner.packed.single_step``): NumPy observation in, NumPy trees out, its state threaded
    from call to call as the loop does (the same frame each time); checked against the reference."""
    import numpy as np

    from ariojax.planner.packed import single_step

    step = single_step(np_params, robot, cam)
    t0 = time.perf_counter()
    state, cmd, _ = step(np_state, np_obs)
    compile_s = time.perf_counter() - t0
    assert int(cmd.mode) == int(ref_cmd.mode) and np.allclose(cmd.qdot, np.asarray(ref_cmd.qdot), atol=2e-4)
    held = [state]

    def call():
        held[0], cmd, info = step(held[0], np_obs)
        return cmd, info
    for _ in range(20):
        call()
    return call, compile_s


def _timed_row(common, name, call, reference, n, n_ref, compile_s, threads) -> dict:
    """One JSON row: ``call()`` (complete on return, -> (Command, StepInfo)) timed interleaved with the
    NumPy ``reference()``: n / n_ref calls, then one reference call, so both see the same machine load."""
    per_round = max(1, n // max(1, n_ref))
    call_t, ref_t = [], []
    for _ in range(max(1, n_ref)):
        for _ in range(per_round):
            t0 = time.perf_counter()
            cmd, info = call()
            call_t.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        reference()
        ref_t.append(time.perf_counter() - t0)
    one, ref = _summary(call_t), _summary(ref_t)
    return emit(**common, call=name, median_ms=one["median_ms"], p10_ms=one["p10_ms"], p90_ms=one["p90_ms"],
                reference_median_ms=ref["median_ms"], speedup_vs_reference=ref["median_ms"] / one["median_ms"],
                compile_s=compile_s, threads=threads, n_calls=one["n_calls"], n_ref_calls=ref["n_calls"],
                load_avg_1m=os.getloadavg()[0], mode=int(cmd.mode), local_minimum=bool(info.local_minimum),
                n_obstacle_px=int(info.n_obstacle_px))


def _bench_parts(width, height, case, robot, params, cam, state, obs, n) -> list[dict]:
    """Time the pieces of plan_step alone (jitted), for profiling."""
    import jax
    import jax.numpy as jnp

    from ariojax.kinematics import forward_kinematics, jacobian
    from ariojax.params import replace
    from ariojax.planner.attractive import attractive_vector
    from ariojax.planner.control import joint_rates
    from ariojax.planner.decision import Attraction, DecisionInputs, Repulsion, decide
    from ariojax.planner.escape import _no_escape, escape
    from ariojax.planner.repulsive import repulsive_vector
    from ariojax.planner.step import plan_step

    out_shape = jax.eval_shape(lambda s, o: plan_step(s, o, params, robot, cam), state, obs)

    kin = forward_kinematics(obs.q, robot)
    r_wrist = kin.r_cam
    e_r = jnp.concatenate([kin.p_grip, jnp.zeros(3)])
    v_repf = r_wrist @ jnp.asarray([0.0, 0.0, -0.2])
    v_attf = r_wrist @ jnp.asarray([0.0, 0.0, 0.2])
    pieces = {
        "kinematics+jacobian": (lambda q: (forward_kinematics(q, robot), jacobian(q, robot)), (obs.q,)),
        "attractive": (lambda t, s: attractive_vector(t, robot.e_cam, r_wrist, e_r, obs.t, s, params, cam),
                       (obs.target, state.att)),
        "repulsive": (lambda d, m: repulsive_vector(d, m, params, cam, robot.e_cam), (obs.depth, obs.target.mask)),
        "escape (local minimum: analysis runs)": (lambda d, t: escape(d, t, v_repf, jnp.concatenate([v_attf, jnp.zeros(3)]), r_wrist, robot.e_cam,
                                       robot.gripper_width, params, cam), (obs.depth, obs.target)),
        "joint_rates": (lambda q: joint_rates(jacobian(q, robot), jnp.ones(6) * 0.1, q, robot, params), (obs.q,)),
        "decide": (lambda s, t, d: decide(s, DecisionInputs(
            obs=replace(obs, target=t, depth=d), kin=kin, esc=_no_escape(), rep=Repulsion(v_repf=v_repf),
            att=Attraction(v_attf=jnp.concatenate([v_attf, jnp.zeros(3)]), s_attf=jnp.zeros(6))), robot, params, cam),
                   (state, obs.target, obs.depth)),
        "floor (same I/O, no work)": (lambda s, o: jax.tree.map(
            lambda x: jnp.zeros(x.shape, x.dtype) + o.t.astype(x.dtype), out_shape), (state, obs)),
    }
    rows = []
    for name, (fn, args) in pieces.items():
        t = time_jitted(jax.jit(fn), *args, n=n)
        rows.append(emit(bench="plan_step_part", part=name, resolution=f"{width}x{height}", case=case,
                         median_ms=t["median_ms"], p10_ms=t["p10_ms"]))
    return rows


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=400, help="jitted calls timed (>= 200)")
    ap.add_argument("--n-ref", type=int, default=40, help="NumPy reference calls timed (interleaved)")
    ap.add_argument("--cores", type=int, default=1, help="pin to this many cores before JAX starts (0: all)")
    ap.add_argument("--resolutions", default="320x240,160x120")
    ap.add_argument("--cases", default="approach,escape")
    ap.add_argument("--calls", default="jit,single_step", help="which calls to time (see the module docstring)")
    ap.add_argument("--parts", action="store_true", help="also time the pieces of plan_step")
    args = ap.parse_args(argv)
    threads = setup_cpu(args.cores)
    os.environ.setdefault("JAX_PLATFORMS", "cpu")
    for res in args.resolutions.split(","):
        w, h = (int(x) for x in res.lower().split("x"))
        for case in args.cases.split(","):
            bench(w, h, case, max(args.n, 200), args.n_ref, threads, args.parts, tuple(args.calls.split(",")))


if __name__ == "__main__":
    main()
