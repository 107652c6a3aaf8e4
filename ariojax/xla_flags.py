"""XLA flags, set in the environment before JAX creates its first backend (it reads XLA_FLAGS then)."""

from __future__ import annotations

import os

CPU_SCHEDULER = "--xla_cpu_enable_concurrency_optimized_scheduler=false"   # vmapped mjx.step hangs on CPU without it


def add_xla_flags(*flags: str) -> str:
    """Append each ``--name=value`` to XLA_FLAGS unless XLA_FLAGS already sets that name; -> the new XLA_FLAGS."""
    current = os.environ.get("XLA_FLAGS", "")
    for flag in flags:
        if flag.split("=")[0] not in current:
            current = (current + " " + flag).strip()
    os.environ["XLA_FLAGS"] = current
    return current
