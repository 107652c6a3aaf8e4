"""Smoke tests of the batch benchmarks (benchmarks/bench_batch.py, bench_cpu_baseline.py) at tiny sizes.

They run the scripts as a user would (subprocess, CPU) and check the JSON lines: the keys of
docs/architecture.md ("Benchmark output"), sane values, and that the GPU table picks up the CPU baseline of the same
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

from ariojax.params import PlannerParams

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


@pytest.mark.slow   # a subprocess that compiles and runs episodes (the batch benchmark's tests share it)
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
    dt = float(PlannerParams().dt_plan)                 # the shipped period, on the model's 0.01 s timestep
    assert row["n_ticks"] == round(1.0 / dt) and row["n_sub"] == round(dt / 0.01)
    assert abs(row["seconds_for_10k_episodes"] * row["episodes_per_s"] - 1e4) < 1.0
    assert row["speedup_vs_cpu_baseline"] == pytest.approx(row["episodes_per_s"] / row["cpu_baseline_episodes_per_s"],
                                                           rel=1e-3)
    assert row["peak_mem_per_scene_mb"] > 0 and row["compile_s"] > 0


@pytest.mark.slow
def test_bench_batch_compare_pairs_the_same_scenes():
    """A variant compared with itself flips nothing; the dt variant runs fewer substeps a tick; the
    contact-cap check's rates come with every row."""
    rows = _run("bench_batch.py", "--merged", "--families", "dynamic_obstacle,clutter", "--compare",
                "default,default,dt25+cp16", "--resolutions", "16x12", "--batches", "2", "--horizon", "0.5",
                timeout=2400)
    batch = [r for r in rows if r["bench"] == "batch"]
    assert {(r["variant"], r["family"]) for r in batch} == {(v, f) for v in ("default", "dt25+cp16")
                                                           for f in ("dynamic_obstacle", "clutter")}
    assert {r["n_sub"] for r in batch if r["variant"] == "dt25+cp16"} == {round(float(PlannerParams().dt_plan) / 0.025)}
    assert all(r["contact_cap_episode_rate"] == 0.0 for r in batch if r["variant"] == "default")
    assert all(0.0 <= r["contact_cap_episode_rate"] <= 1.0 for r in batch)
    assert all(0.0 <= r["success_rate"] <= 1.0 and "robot_contact_rate" in r for r in batch)
    cmp = [r for r in rows if r["bench"] == "batch_compare"]
    same = [r for r in cmp if r["variant"] == "default"]
    assert len(same) == 2 and all(r[f"flip_{k}"] == 0.0 for r in same
                                  for k in ("success", "gripper_contact", "robot_contact", "table_contact"))
    assert all(r["min_gripper_clearance_median_abs_diff_m"] in (None, 0.0) for r in same)
    assert all(r["cap_flagged_rate"] == 0.0 and r["flip_success_unflagged"] == 0.0 for r in same)
    assert len([r for r in cmp if r["variant"] == "dt25+cp16"]) == 2


def _bench_batch():
    sys.path.insert(0, str(BENCH))
    import bench_batch
    return bench_batch


def test_variant_names_parse_to_model_options():
    bb = _bench_batch()
    assert bb.variant_opts("default") == {}
    assert bb.variant_opts("dt25+lean8") == {"timestep": 0.025, "max_geom_pairs": 8}
    assert bb.variant_opts("lean4+cp16") == {"max_geom_pairs": 4, "max_contact_points": 16}
    assert bb.variant_opts("it4+nocontact") == {"iterations": 4, "ls_iterations": 8, "no_contact": True}
    with pytest.raises(ValueError, match="unknown variant"):
        bb.variant_opts("fast")


def test_render_agreement_separates_hit_miss_from_depth_rounding():
    """Hand-built frames: one pixel hits in a only, one differs by 500 ppm, one by 50 ppm."""
    import types

    import numpy as np

    def frame(depth, seg):
        depth = np.asarray(depth, np.float32)
        return types.SimpleNamespace(depth=depth, seg=np.asarray(seg), rgb=np.zeros(depth.shape + (3,), np.uint8))

    a = frame([[1.0, 0.0], [2.0, 3.0]], [[1, -1], [2, 3]])
    b = frame([[1.0, 0.5], [2.001, 3.00015]], [[1, 4], [2, 3]])
    r = _bench_batch().render_agreement(a, b)
    assert r["seg_equal"] == 0.75 and r["rgb_equal"] == 1.0 and r["depth_exact"] == 0.25
    assert r["hit_miss_differ"] == 0.25
    assert r["depth_rel_gt_100ppm"] == pytest.approx(1 / 3)       # 2 vs 2.001; 3 vs 3.00015 is 50 ppm
    assert r["depth_max_rel_ppm_where_both_hit"] == pytest.approx(1e6 * 0.001 / 2.001, rel=1e-3)


def test_bench_repulsive_rows_per_frame():
    """bench_repulsive.py at 40x30: one row per frame with the section 6 keys; the standard frame is
    culled (some tiles far), the all_near frame has every tile near (the dense fallback), and the
    culled and dense passes agree with the reference there (the script asserts it)."""
    rows = _run("bench_repulsive.py", "--resolutions", "40x30", "--n", "200", "--n-ref", "3", timeout=600)
    by_frame = {r["frame"]: r for r in rows}
    assert set(by_frame) == {"standard", "all_near"}
    for r in rows:
        assert r["bench"] == "repulsive_vector" and r["resolution"] == "40x30" and r["batch"] == 1
        assert r["median_ms"] > 0 and r["dense_median_ms"] > 0 and r["reference_median_ms"] > 0
        assert r["speedup_vs_reference"] == pytest.approx(r["reference_median_ms"] / r["median_ms"], rel=1e-2)
        assert r["n_obstacle_px"] > 0
    assert 0 < by_frame["standard"]["near_tile_fraction"] < 1
    assert by_frame["all_near"]["near_tile_fraction"] == 1.0


@pytest.mark.slow   # a subprocess with its own plan_step compile (test_packed.py checks single_step itself)
def test_bench_plan_step_single_step_row():
    """bench_plan_step.py at 40x30, the robot loop's call: one row with the section 6 keys (one compile;
    the script asserts that every call's command matches the NumPy reference's on the frame)."""
    rows = _run("bench_plan_step.py", "--resolutions", "40x30", "--cases", "approach", "--n", "200",
                "--n-ref", "3", "--calls", "single_step", timeout=600)
    assert [r["call"] for r in rows] == ["single_step"]
    for r in rows:
        assert r["bench"] == "plan_step" and r["resolution"] == "40x30" and r["case"] == "approach"
        assert r["median_ms"] > 0 and r["reference_median_ms"] > 0 and r["threads"] == 1
        assert r["speedup_vs_reference"] == pytest.approx(r["reference_median_ms"] / r["median_ms"], rel=1e-2)
