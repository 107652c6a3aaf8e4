"""Test-wide settings: CPU XLA flags (the vmapped-mjx.step hang, compile time) and a shared compilation cache."""

import os

# XLA flags of the test run, each unless XLA_FLAGS already sets it:
# - the concurrency-optimized scheduler off: it hangs vmapped mjx.step (docs/architecture.md, "The
#   simulated world");
# - the compile-lean CPU backend (legacy fusion emitters, LLVM -O0, no expensive LLVM passes): the default
#   run is dominated by one-off compiles of short programs, which these flags make cheaper. The programs
#   compute the same functions, equal up to float rounding:
#   tests compare against references with tolerances, and bit-exact comparisons are between two
#   programs of the same run.
from ariojax.xla_flags import CPU_SCHEDULER, add_xla_flags  # noqa: E402

add_xla_flags(CPU_SCHEDULER, "--xla_cpu_use_fusion_emitters=false", "--xla_backend_optimization_level=0",
              "--xla_llvm_disable_expensive_passes=true")
os.environ.setdefault("JAX_PLATFORMS", "cpu")

# Identical computations compiled by different tests (the rollout, plan_step) are compiled once per
# session: JAX's persistent cache keys on the program, not on the Python closure.
import pathlib  # noqa: E402

import jax  # noqa: E402

_CACHE = pathlib.Path(os.environ.get("ARIOJAX_TEST_CACHE", pathlib.Path(__file__).parent.parent / ".pytest_cache" / "jax"))
jax.config.update("jax_compilation_cache_dir", str(_CACHE))
os.environ["ARIOJAX_CACHE"] = str(_CACHE)   # the CLI called in-process (and its subprocesses) use it too
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


# Files whose tests compile the same program share a worker (pytest-xdist ``--dist loadgroup``), so the
# second file loads it from the persistent cache instead of compiling it concurrently on the other
# worker; every other file is a group of its own (whole files per worker: module fixtures compile once).
import pytest  # noqa: E402

SHARED_PROGRAM_GROUPS = {
    "tests/sim/test_rollout.py": "sim-rollout",   # the session fixture's rollout (tests/sim/conftest.py)
    "tests/sim/test_cli_run.py": "sim-rollout",   # ``ariojax run`` on the same world, camera and horizon
    "tests/sim/test_mujoco_c.py": "sim-rollout",  # the C episode against the session fixture's rollout
    "tests/test_sweep.py": "sweep-program",       # the batched rollout of test_sweep's families and size
    "tests/test_tune.py": "sweep-program",        # make_evaluator on the same families and size
    "tests/planner/test_step.py": "plan-step",    # jax.jit(plan_step) at the planner tests' camera
    "tests/planner/test_packed.py": "plan-step",  # its ``jitted`` fixture: the very same program
    # the robot loop's plan_step on tests/hw/conftest.py's robot, camera and worlds
    "tests/hw/test_faults.py": "hw-loop",
    "tests/hw/test_session.py": "hw-loop",
    "tests/hw/test_replay.py": "hw-loop",
    "tests/hw/test_loop.py": "hw-loop",
    "tests/hw/test_log.py": "hw-loop",
}


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config, items):
    root = pathlib.Path(str(config.rootpath))
    for item in items:
        rel = pathlib.Path(str(item.path)).relative_to(root).as_posix()
        item.add_marker(pytest.mark.xdist_group(SHARED_PROGRAM_GROUPS.get(rel, rel)))
