"""Smoke tests of the batch benchmarks (benchmarks/bench_batch.py, bench_cpu_baseline.py) at tiny sizes.

They run the scripts as a user would (subprocess, CPU) and check the JSON lines: the keys of
DESIGN.md section 6, sane values, and that the GPU table picks up the CPU baseline of the same
family and resolution. The bench_batch run compiles a full MJX rollout on the CPU (minutes on two
cores): marked slow. The CPU baseline runs MuJoCo C with the NumPy reference planner (no plan_step
compile), 0.5 s episodes.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "benchmarks"


def _run(script: str, *args: str, timeout: int = 900) -> list[dict]:
    env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONPATH=str(ROOT))
    out = subprocess.run([sys.executable, str(BENCH / script), *args], capture_output=True, text=True, env=env,
                         timeout=timeout, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-3000:]
    return [json.loads(line) for line in out.stdout.splitlines() if line.startswith("{")]


@pytest.fixture(scope="module")
def baseline_rows(tmp_path_factory):
    rows = _run("bench_cpu_baseline.py", "--families", "dynamic_obstacle", "--procs", "2", "--episodes", "1",
                "--horizon", "0.5", "--resolution", "16x12", "--planner", "reference")
    path = tmp_path_factory.mktemp("cpu") / "cpu.jsonl"
    path.write_text("\n".join(json.dumps(r) for r in rows) + "\n")
    return rows, path


def test_cpu_baseline_json(baseline_rows):
    rows, _ = baseline_rows
    (row,) = [r for r in rows if r["bench"] == "cpu_baseline"]
    for key in ("device", "family", "resolution", "procs", "episodes", "episodes_per_s", "seconds_per_episode",
                "part_s", "planner", "compile_s", "horizon_s"):
        assert key in row, key
    assert row["family"] == "dynamic_obstacle" and row["resolution"] == "16x12"
    assert row["procs"] == 2 and row["episodes"] == 2 and row["planner"] == "reference"
    assert row["episodes_per_s"] > 0 and row["seconds_per_episode"] > 0
    # episodes_per_s sums the workers: about procs / seconds_per_episode
    assert 0.5 < row["episodes_per_s"] * row["seconds_per_episode"] / row["procs"] < 2.0
    # the parts are timed inside the episode: each > 0, together no more than the episode
    assert all(v > 0 for v in row["part_s"].values())
    assert sum(row["part_s"].values()) <= row["seconds_per_episode"] * 1.05


@pytest.mark.slow
def test_bench_batch_json_and_speedup(baseline_rows):
    _, path = baseline_rows
    rows = _run("bench_batch.py", "--families", "dynamic_obstacle", "--resolutions", "16x12", "--batches", "2",
                "--horizon", "1", "--reps", "1", "--cpu-baseline", str(path), timeout=1800)
    (row,) = [r for r in rows if r["bench"] == "batch"]
    for key in ("bench", "device", "resolution", "batch", "episodes_per_s", "seconds_for_10k_episodes",
                "peak_mem_per_scene_mb", "compile_s", "cpu_baseline_episodes_per_s", "speedup_vs_cpu_baseline"):
        assert key in row, key
    assert row["device"] == "cpu" and row["resolution"] == "16x12" and row["batch"] == 2
    assert row["n_ticks"] == 4 and row["n_sub"] == 25
    assert abs(row["seconds_for_10k_episodes"] * row["episodes_per_s"] - 1e4) < 1.0
    assert row["speedup_vs_cpu_baseline"] == pytest.approx(row["episodes_per_s"] / row["cpu_baseline_episodes_per_s"],
                                                           rel=1e-3)
    assert row["peak_mem_per_scene_mb"] > 0 and row["compile_s"] > 0
