"""Benchmark: jitted ``repulsive_vector`` (eqs 4-6) vs its NumPy reference, single calls on the CPU.

Prints one JSON line per resolution with the keys of docs/architecture.md ("Benchmark output"): bench, device, resolution,
batch, median_ms (>= 200 jitted calls, each ``block_until_ready``), reference_median_ms (the NumPy
reference on the same inputs, same run), speedup_vs_reference, compile_s, plus p10/p90, threads,
the number of obstacle pixels in C and the 1-minute load average (the machine may be shared).

Frames (``--frames``):
- ``standard``: a table plane sloping away below the image centre, a target (masked) at 0.45 m, an
  obstacle block beside the gripper inside C, depth noise and 1 % dropped pixels;
- ``all_near``: the worst case of the one-call culling (ariojax.planner.repulsive): an obstacle
  surface at 0.2 m over the whole view, every tile near, so the pass falls back to one dense pass.
E = ARIO's grip centre [0, 0, 0.1] in the camera frame. Each row also gives ``dense_median_ms``, the
unculled pass (``repulsive_vector_dense``, what a vmapped call runs) on the same frame, and the
fraction of near tiles.

Run: ``python benchmarks/bench_repulsive.py`` (all cores; ``--cores 1`` pins one core first).
"""

from __future__ import annotations

import argparse
import os

from _common import device_name, emit, setup_cpu, time_host, time_jitted

E_CAM = (0.0, 0.0, 0.1)


def make_frame(width: int, height: int, seed: int = 0, frame: str = "standard"):
    """(depth (H, W) float32, target mask (H, W) bool) of a benchmark frame (module docstring)."""
    import numpy as np
    if frame == "all_near":
        rng = np.random.default_rng(seed)
        depth = 0.2 + rng.normal(0.0, 0.002, (height, width))
        return depth.astype(np.float32), np.zeros((height, width), bool)
    if frame != "standard":
        raise ValueError(f"--frames: unknown frame {frame!r} (standard, all_near)")
    rng = np.random.default_rng(seed)
    vv, uu = np.mgrid[0:height, 0:width].astype(np.float32)
    sx, sy = width / 320.0, height / 240.0
    depth = np.where(vv > 0.45 * height, 0.85 - 0.3 * (vv / height - 0.45), 0.0)
    depth = depth + rng.normal(0.0, 0.002, depth.shape) * (depth > 0)
    mask = (np.abs(uu - 0.55 * width) < 18 * sx) & (np.abs(vv - 0.5 * height) < 28 * sy)
    depth = np.where(mask, 0.45, depth)
    block = (uu > 0.25 * width) & (uu < 0.42 * width) & (np.abs(vv - 0.5 * height) < 40 * sy)
    depth = np.where(block, 0.22, depth)
    depth[rng.random(depth.shape) < 0.01] = 0.0
    return depth.astype(np.float32), mask


def bench(width: int, height: int, n: int, n_ref: int, threads: int, frame: str = "standard") -> dict:
    import jax
    import jax.numpy as jnp
    import numpy as np

    from ariojax.params import PlannerParams, camera_params
    from ariojax.planner.repulsive import near_tiles, repulsive_vector, repulsive_vector_dense, tile_grid
    from ariojax.reference.repulsive import repulsive_vector as reference

    cam, params = camera_params(width, height), PlannerParams()
    depth, mask = make_frame(width, height, frame=frame)
    e = np.asarray(E_CAM, np.float32)
    args = (jnp.asarray(depth), jnp.asarray(mask), params, cam, jnp.asarray(e))
    fn = jax.jit(repulsive_vector)
    jit = time_jitted(fn, *args, n=n)
    dense = time_jitted(jax.jit(repulsive_vector_dense), *args, n=n)
    near = near_tiles(*args, tile_grid(height, width))
    ref = time_host(reference, depth, mask, params, cam, e, n=n_ref)
    v, d_min, n_px = fn(*args)
    v_ref, _, n_ref_px = reference(depth, mask, params, cam, e)
    assert int(n_px) == n_ref_px and np.allclose(np.asarray(v), v_ref, rtol=1e-4, atol=1e-7), "mismatch"
    return emit(bench="repulsive_vector", device=device_name(), resolution=f"{width}x{height}", batch=1,
                frame=frame, median_ms=jit["median_ms"], p10_ms=jit["p10_ms"], p90_ms=jit["p90_ms"],
                dense_median_ms=dense["median_ms"], near_tile_fraction=float(np.mean(np.asarray(near))),
                reference_median_ms=ref["median_ms"],
                speedup_vs_reference=ref["median_ms"] / jit["median_ms"], compile_s=jit["compile_s"],
                n_calls=n, threads=threads, n_obstacle_px=int(n_px), d_min=float(d_min),
                load_avg_1m=os.getloadavg()[0])


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=500, help="jitted calls timed (at least 200)")
    ap.add_argument("--n-ref", type=int, default=50, help="NumPy reference calls timed")
    ap.add_argument("--cores", type=int, default=0, help="pin to this many cores before JAX starts (0: all)")
    ap.add_argument("--resolutions", default="320x240,160x120")
    ap.add_argument("--frames", default="standard,all_near", help="standard, all_near (module docstring)")
    args = ap.parse_args(argv)
    threads = setup_cpu(args.cores)
    os.environ.setdefault("JAX_PLATFORMS", "cpu")
    for frame in args.frames.split(","):
        for res in args.resolutions.split(","):
            w, h = (int(x) for x in res.lower().split("x"))
            bench(w, h, max(args.n, 200), args.n_ref, threads, frame)


if __name__ == "__main__":
    main()
