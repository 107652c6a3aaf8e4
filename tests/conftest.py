"""Test-wide settings: CPU XLA flags that avoid the vmapped-mjx.step hang (docs/architecture.md, "The simulated world")."""

import os

_FLAG = "--xla_cpu_enable_concurrency_optimized_scheduler=false"
if _FLAG not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + _FLAG).strip()
os.environ.setdefault("JAX_PLATFORMS", "cpu")

# Identical computations compiled by different tests (the rollout, plan_step) are compiled once per
# session: JAX's persistent cache keys on the program, not on the Python closure.
import pathlib  # noqa: E402

import jax  # noqa: E402

_CACHE = pathlib.Path(os.environ.get("ARIOJAX_TEST_CACHE", pathlib.Path(__file__).parent.parent / ".pytest_cache" / "jax"))
jax.config.update("jax_compilation_cache_dir", str(_CACHE))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
