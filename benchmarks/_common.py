"""Shared benchmark helpers: CPU set-up, timing of jitted and host calls, JSON lines (keys:
docs/architecture.md, "Benchmark output").

Call :func:`setup_cpu` before anything imports JAX (it sets the XLA flag the project uses on CPU and
can pin the process to a few cores); the timing helpers import JAX lazily.
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from ariojax.xla_flags import CPU_SCHEDULER, add_xla_flags  # noqa: E402


def setup_cpu(cores: int = 0) -> int:
    """Pin to the first ``cores`` allowed cores (0: keep all), set the CPU XLA flag; -> cores in use."""
    if cores > 0 and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, set(sorted(os.sched_getaffinity(0))[:cores]))
    add_xla_flags(CPU_SCHEDULER)
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()


def device_name() -> str:
    """The first JAX device's kind, e.g. 'cpu' or 'NVIDIA H100 80GB HBM3'."""
    import jax
    return jax.devices()[0].device_kind


def _percentiles(times_s) -> dict:
    import numpy as np
    t = np.asarray(times_s) * 1e3
    return dict(median_ms=float(np.median(t)), p10_ms=float(np.percentile(t, 10)),
                p90_ms=float(np.percentile(t, 90)))


def time_jitted(fn, *args, n: int = 200, warmup: int = 10) -> dict:
    """Median (and p10/p90) ms of ``n`` single calls of jitted ``fn(*args)`` after compile and warm-up.

    Each call is followed by ``block_until_ready``; ``compile_s`` is the first call's time.
    """
    import jax
    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    compile_s = time.perf_counter() - t0
    for _ in range(warmup):
        jax.block_until_ready(fn(*args))
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
    return dict(_percentiles(times), compile_s=compile_s, n_calls=n)


def time_host(fn, *args, n: int = 30, warmup: int = 2) -> dict:
    """Median (and p10/p90) ms of ``n`` calls of a host (NumPy) function."""
    for _ in range(warmup):
        fn(*args)
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn(*args)
        times.append(time.perf_counter() - t0)
    return dict(_percentiles(times), n_calls=n)


def emit(**row) -> dict:
    """Print one JSON object on a line (floats rounded to 4 significant decimals) and return it."""
    clean = {k: (round(v, 4) if isinstance(v, float) else v) for k, v in row.items()}
    print(json.dumps(clean), flush=True)
    return clean
