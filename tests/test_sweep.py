"""Sweeps: determinism, resume after an interruption, one vs two devices, manifest protection.

Tiny settings (8x6 depth, 1 s episodes, 4 scenes a family) keep the compile and run short on CPU;
every test shares one compiled rollout through the session's persistent compilation cache.
"""

import json
import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

from ariojax.sweep import SweepConfig, run_sweep, sweep_runner

FAMS = ("scenarios/static_target.toml", "scenarios/gap.toml")


def _cfg(seed=0, n=4, chunk=2):
    return SweepConfig(families=FAMS, n=n, seed=seed, width=8, height=6, chunk=chunk, horizon_s=1.0)


@pytest.fixture(scope="module")
def baseline(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep_a")
    df = run_sweep(_cfg(), out, progress=False)
    return out, df


def _read(out):
    return pq.read_table(out / "episodes.parquet").to_pandas()


def test_rows_and_columns(baseline):
    out, df = baseline
    assert len(df) == 8 and sorted(df.family.unique()) == ["gap", "static_target"]
    for col in ("success", "t_grasp", "gripper_contact", "robot_contact", "min_clearance", "final_mode",
                "s_target_x", "p_gamma", "scene", "seed"):
        assert col in df.columns
    assert df.groupby("family").scene.apply(list).to_dict() == {"gap": [0, 1, 2, 3], "static_target": [0, 1, 2, 3]}
    assert np.all(df.p_gamma == 4.0)
    # scene parameters come from the family's ranges
    st = df[df.family == "static_target"]
    assert st.s_target_x.between(0.64, 0.70).all()
    assert (df[df.family == "gap"].s_n_obstacles == 2).all() and (st.s_n_obstacles == 0).all()


def test_same_seed_identical_other_seed_differs(baseline, tmp_path):
    out_a, _ = baseline
    built = sweep_runner.cache_info().misses
    run_sweep(_cfg(), tmp_path / "b", progress=False)
    assert sweep_runner.cache_info().misses == built          # the same model: no second compile
    pd.testing.assert_frame_equal(_read(out_a), _read(tmp_path / "b"))
    run_sweep(_cfg(seed=1), tmp_path / "c", progress=False)
    assert not np.allclose(_read(out_a).s_target_x, _read(tmp_path / "c").s_target_x)


def test_interrupted_sweep_resumes_to_the_same_result(baseline, tmp_path):
    out_a, _ = baseline
    out = tmp_path / "r"
    assert run_sweep(_cfg(), out, progress=False, stop_after_chunks=1, log=lambda s: None) is None
    chunks = sorted(p.name for p in (out / "chunks").glob("*.parquet"))
    assert len(chunks) == 1 and not (out / "episodes.parquet").exists()
    mtime = (out / "chunks" / chunks[0]).stat().st_mtime_ns
    run_sweep(_cfg(), out, progress=False)
    assert (out / "chunks" / chunks[0]).stat().st_mtime_ns == mtime  # the finished chunk was skipped
    pd.testing.assert_frame_equal(_read(out_a), _read(out))


def test_api_doc_sweep_and_parquet_examples(baseline, tmp_path, capsys):
    """docs/api.md's sweep and Parquet examples run as written (the baseline's compiled rollout: same
    families, settings and seed) and give the baseline's rows; the plot is written."""
    import docblocks

    ns = docblocks.run(["sweep", "parquet"], tmp_path)
    pd.testing.assert_frame_equal(ns["df"].reset_index(drop=True), baseline[1].reset_index(drop=True))
    assert (tmp_path / "runs" / "success_vs_target_x.png").stat().st_size > 0
    assert "success" in capsys.readouterr().out


def test_the_command_line_sweeps_shipped_families_by_name(baseline, tmp_path):
    """``ariojax sweep static_target gap`` (shipped names, the baseline's settings) gives the baseline's rows."""
    from ariojax.cli import main

    out = tmp_path / "cli"
    assert main(["sweep", "static_target", "gap", "--n", "4", "--resolution", "8x6", "--chunk", "2", "--horizon",
                 "1.0", "--no-progress", "--out", str(out)]) == 0
    pd.testing.assert_frame_equal(_read(baseline[0]), _read(out))
    assert (out / "report.md").exists()


@pytest.mark.slow  # a second batch size is a second compile
def test_chunk_size_does_not_change_rows(baseline, tmp_path):
    out_a, _ = baseline
    run_sweep(_cfg(chunk=4), tmp_path / "c4", progress=False)
    pd.testing.assert_frame_equal(_read(out_a), _read(tmp_path / "c4"))


def test_other_configuration_in_same_dir_is_refused(baseline):
    out_a, _ = baseline
    with pytest.raises(ValueError, match="another configuration"):
        run_sweep(_cfg(seed=7), out_a, progress=False)
    manifest = json.loads((out_a / "manifest.json").read_text())
    assert manifest["config"]["seed"] == 0
    # the contact-pair limit changes the physics, so it is part of the configuration too
    lean = SweepConfig(families=FAMS, n=4, seed=0, width=8, height=6, chunk=2, horizon_s=1.0, max_geom_pairs=8)
    with pytest.raises(ValueError, match="another configuration"):
        run_sweep(lean, out_a, progress=False)
    assert "max_geom_pairs" not in manifest["config"]
    capped = SweepConfig(families=FAMS, n=4, seed=0, width=8, height=6, chunk=2, horizon_s=1.0, max_contact_points=16)
    with pytest.raises(ValueError, match="another configuration"):
        run_sweep(capped, out_a, progress=False)
    assert "max_contact_points" not in manifest["config"]


def test_contact_caps_reach_the_scene_model_and_are_checked():
    from ariojax import scenario as sc
    from ariojax.sweep import sweep_spec

    fams = sc.load_families(FAMS, "sweep")
    lean = sweep_spec(SweepConfig(families=FAMS, n=1, max_geom_pairs=8), fams)
    assert lean.max_geom_pairs == 8
    assert lean.obstacle_shapes == sc.merged_spec(fams).obstacle_shapes
    assert sweep_spec(SweepConfig(families=FAMS, n=1), fams).max_geom_pairs == 0
    with pytest.raises(ValueError, match="--max-geom-pairs"):
        SweepConfig(families=FAMS, n=1, max_geom_pairs=-1)
    capped = sweep_spec(SweepConfig(families=FAMS, n=1, max_geom_pairs=8, max_contact_points=16), fams)
    assert (capped.max_geom_pairs, capped.max_contact_points) == (8, 16)
    assert sweep_spec(SweepConfig(families=FAMS, n=1), fams).max_contact_points == 0
    with pytest.raises(ValueError, match="--max-contact-points"):
        SweepConfig(families=FAMS, n=1, max_contact_points=-2)


def test_contact_caps_are_on_by_default_on_a_gpu_only():
    from ariojax.sweep import GPU_CAPS, sweep_caps

    auto = SweepConfig(families=FAMS, n=1)
    assert sweep_caps(auto, "gpu") == GPU_CAPS == (8, 16) and sweep_caps(auto, "cpu") == (0, 0)
    off = SweepConfig(families=FAMS, n=1, max_geom_pairs=0, max_contact_points=0)
    assert sweep_caps(off, "gpu") == (0, 0)
    assert sweep_caps(SweepConfig(families=FAMS, n=1, max_contact_points=24), "gpu") == (8, 24)
    assert sweep_caps(SweepConfig(families=FAMS, n=1, max_geom_pairs=4), "cpu") == (4, 0)


def test_auto_contact_caps_resume_with_the_run_directorys_caps():
    """A sweep begun on a GPU (auto caps on) resumes on a CPU with the same caps, and the other way
    round, instead of failing on a manifest mismatch; explicit options still win."""
    from ariojax.sweep import sweep_caps

    auto = SweepConfig(families=FAMS, n=1)
    gpu_run = {"config": {"max_geom_pairs": 8, "max_contact_points": 16, "chunk": 64}}
    cpu_run = {"config": {"chunk": 64}}   # caps absent: off
    assert sweep_caps(auto, "cpu", gpu_run) == (8, 16)
    assert sweep_caps(auto, "gpu", cpu_run) == (0, 0)
    assert sweep_caps(SweepConfig(families=FAMS, n=1, max_geom_pairs=0), "cpu", gpu_run) == (0, 16)


@pytest.mark.slow  # a fresh process compiles the sharded program (minutes on 2 cores)
def test_two_host_devices_give_the_same_rows(baseline, tmp_path):
    out_a, _ = baseline
    out = tmp_path / "two"
    code = textwrap.dedent(f"""
        import jax
        assert len(jax.devices()) == 2, jax.devices()
        from ariojax.sweep import SweepConfig, run_sweep
        cfg = SweepConfig(families={FAMS!r}, n=4, seed=0, width=8, height=6, chunk=2, horizon_s=1.0)
        run_sweep(cfg, {str(out)!r}, progress=False)
    """)
    env = dict(os.environ)
    env["XLA_FLAGS"] = env.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2"
    subprocess.run([sys.executable, "-c", code], check=True, env=env, timeout=900)
    pd.testing.assert_frame_equal(_read(out_a), _read(out))


def _ray_workers_running(task: bytes = b"ray::ray_chunk") -> list[int]:
    """PIDs of the Ray worker processes executing a chunk task now (Ray titles a busy worker ``ray::<task>``)."""
    pids = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                if (d / "cmdline").read_bytes().startswith(task):
                    pids.append(int(d.name))
            except OSError:
                pass
    return pids


@pytest.mark.slow                                                 # a Ray cluster and its workers' compiles
@pytest.mark.filterwarnings("ignore:os.fork:RuntimeWarning")   # Ray starts its daemons (fork + exec)
def test_a_ray_sweep_equals_the_local_one_and_survives_a_killed_worker(baseline, tmp_path):
    """A real local Ray cluster: the sweep's chunks run as Ray tasks (the workers load the compiled rollout
    from the persistent cache); the worker is killed with SIGKILL while it computes a chunk; its task is
    rerun on a new worker and the sweep finishes with every row, equal to the local sweep's, with the same
    manifest and chunk files. (One CPU: one worker at a time, so the test costs one worker's trace of the
    rollout after the kill, not one a core.)"""
    import signal
    import threading

    import jax
    import ray

    out_a, _ = baseline
    env = {"ARIOJAX_CACHE": jax.config.jax_compilation_cache_dir, "XLA_FLAGS": os.environ.get("XLA_FLAGS", ""),
           "JAX_PLATFORMS": "cpu"}
    ray.init(num_cpus=1, include_dashboard=False, object_store_memory=100 * 2**20, log_to_driver=False,
             runtime_env={"env_vars": env})
    try:
        out, got, logs = tmp_path / "ray", {}, []
        th = threading.Thread(target=lambda: got.setdefault("df", run_sweep(
            _cfg(), out, progress=False, ray_address="auto", log=logs.append)))
        th.start()
        deadline, killed = time.monotonic() + 300, None
        while killed is None and time.monotonic() < deadline and th.is_alive():
            busy = _ray_workers_running()
            if busy:
                killed = busy[0]
                os.kill(killed, signal.SIGKILL)
            time.sleep(0.1)
        th.join(600)
        assert killed is not None, "no Ray worker was seen computing a chunk"
        assert not th.is_alive() and len(got["df"]) == 8
    finally:
        ray.shutdown()
    assert any("Ray cluster with 1 CPUs, 0 GPUs" in s for s in logs)
    pd.testing.assert_frame_equal(_read(out_a), _read(out))                # every row, the local sweep's
    ma, mb = (json.loads((d / "manifest.json").read_text()) for d in (out_a, out))
    assert (ma["digest"], ma["config"], ma["schemas"]) == (mb["digest"], mb["config"], mb["schemas"])
    assert sorted(p.name for p in (out / "chunks").iterdir()) == sorted(p.name for p in (out_a / "chunks").iterdir())


def test_a_sweep_into_a_pyarrow_filesystem_uri(baseline, tmp_path):
    """--out as a URI (file:// here: pyarrow's local filesystem through the URI code path): the same chunk
    files, manifest and rows; a resume skips the finished chunks; the report lands beside them."""
    from ariojax.sweep import summarize

    out_a, _ = baseline
    uri = (tmp_path / "uri").as_uri()
    assert run_sweep(_cfg(), uri, progress=False, stop_after_chunks=1, log=lambda s: None) is None
    df = run_sweep(_cfg(), uri, progress=False, log=lambda s: None)
    pd.testing.assert_frame_equal(_read(out_a), _read(tmp_path / "uri"))
    assert sorted(p.name for p in (tmp_path / "uri" / "chunks").iterdir()) == \
        sorted(p.name for p in (out_a / "chunks").iterdir())
    summarize(df, uri, log=lambda s: None)
    assert (tmp_path / "uri" / "report.md").stat().st_size > 0 and (tmp_path / "uri" / "rates.png").exists()
    with pytest.raises(ValueError, match="--out nosuchfs://x: not a pyarrow filesystem URI"):
        run_sweep(_cfg(), "nosuchfs://x", progress=False)


RESULTS = os.path.join(os.path.dirname(__file__), os.pardir, "benchmarks", "results")


def _measured(bench, key):
    rows = []
    for name in sorted(os.listdir(RESULTS)):
        if name.startswith("gpu_") and name.endswith(".jsonl"):
            with open(os.path.join(RESULTS, name)) as f:
                rows += [json.loads(x) for x in f if x.startswith("{")]
    return [r for r in rows if r.get("bench") == bench and key in r]


def test_per_scene_bytes_covers_the_measured_gpu_memory():
    """The auto chunk's memory model is at least the measured peak of every committed GPU row (so a
    chunk fits) and at most 4x it (so chunks are not needlessly small)."""
    from ariojax.sweep import per_scene_bytes

    rows = [r for r in _measured("batch", "peak_mem_per_scene_mb") if r.get("render_method", "fused") == "fused"]
    assert rows, "no committed GPU batch rows"
    for r in rows:
        w, h = (int(x) for x in r["resolution"].split("x"))
        model = per_scene_bytes(w, h, 28) / 2**20
        assert r["peak_mem_per_scene_mb"] <= model <= 4 * r["peak_mem_per_scene_mb"], (r, model)
    mjx_rows = [r for r in _measured("batch_profile", "exec_mem_per_scene_mb") if r.get("part") == "render_mjx"]
    for r in mjx_rows:
        w, h = (int(x) for x in r["resolution"].split("x"))
        assert per_scene_bytes(w, h, 28, "mjx") / 2**20 >= r["exec_mem_per_scene_mb"], r


def test_auto_chunk_on_cpu_is_a_device_multiple():
    from ariojax.sweep import CPU_CHUNK, auto_chunk

    assert auto_chunk(1000, 1, 160, 120, 28) == CPU_CHUNK
    assert auto_chunk(3, 1, 160, 120, 28) == 3
    assert auto_chunk(1000, 3, 160, 120, 28) % 3 == 0


def test_a_chunk_that_does_not_fit_is_split_and_gives_the_same_rows():
    """run_chunk with a stand-in runner that runs out of memory above 2 scenes: the chunk is halved
    until it fits, every episode is run once, in order; other errors are not swallowed."""
    import jax.numpy as jnp

    from ariojax.sweep import run_chunk

    calls, logs = [], []

    def runner(scenes, keys):
        calls.append(int(keys.shape[0]))
        if keys.shape[0] > 2:
            raise RuntimeError("RESOURCE_EXHAUSTED: Out of memory while trying to allocate 123 bytes")
        return {"v": scenes["x"] * 2.0 + 1.0, "k": keys}

    scenes, keys = {"x": jnp.arange(5.0)}, jnp.arange(10, 15)
    out = run_chunk(runner, (scenes, keys), 8, 1, lambda t: t, logs.append)
    np.testing.assert_array_equal(out["v"], np.arange(5.0) * 2.0 + 1.0)
    np.testing.assert_array_equal(out["k"], np.arange(10, 15))
    assert calls == [8, 4, 2, 2, 4, 2]
    assert logs and "did not fit" in logs[0] and "--chunk" in logs[0]
    with pytest.raises(RuntimeError, match="RESOURCE_EXHAUSTED"):    # cannot split below the device count
        run_chunk(runner, (scenes, keys), 8, 4, lambda t: t, logs.append)

    def broken(scenes, keys):
        raise ValueError("not memory")
    with pytest.raises(ValueError, match="not memory"):
        run_chunk(broken, (scenes, keys), 8, 1, lambda t: t, logs.append)


def test_recheck_reruns_only_the_flagged_episodes_in_batches_of_its_size():
    """recheck_flagged with a stand-in exact runner (it returns scene index + 1000 and no flags): the
    flagged rows, and only they, carry its values; it is called on batches of the recheck size."""
    import jax.numpy as jnp

    from ariojax.params import replace
    from ariojax.sim.metrics import initial_metrics
    from ariojax.sweep import recheck_flagged

    n = 10
    flags = np.array([0, 3, 0, 0, 1, 0, 7, 2, 0, 5], np.int32)
    met = jax_tree_stack([initial_metrics()] * n)
    met = replace(met, contact_cap_substeps=jnp.asarray(flags), path_length=jnp.arange(n, dtype=jnp.float32))
    scenes, keys = jnp.arange(n, dtype=jnp.float32), jnp.arange(n)
    calls = []

    def exact(s, k):
        calls.append(int(s.shape[0]))
        return replace(jax_tree_stack([initial_metrics()] * s.shape[0]), path_length=s + 1000.0,
                       contact_cap_substeps=jnp.zeros(s.shape[0], jnp.int32))

    out, rerun = recheck_flagged(met, (scenes, keys), exact, size=2, n_dev=1, put=lambda t: t, log=lambda s: None)
    assert rerun.tolist() == [bool(f) for f in flags]
    want = np.where(flags > 0, np.arange(n) + 1000.0, np.arange(n))
    np.testing.assert_array_equal(out.path_length, want)
    assert np.all(out.contact_cap_substeps == 0)
    assert calls == [2, 2, 2]            # 5 flagged rows, batches of 2 (the last one padded)
    _, none = recheck_flagged(replace(met, contact_cap_substeps=jnp.zeros(n, jnp.int32)), (scenes, keys), exact,
                                 size=2, n_dev=1, put=lambda t: t)
    assert not none.any() and calls == [2, 2, 2]


def jax_tree_stack(trees):
    import jax
    import jax.numpy as jnp
    return jax.tree.map(lambda *xs: jnp.stack(xs), *trees)


@pytest.mark.slow  # two more compiles (the capped model, the uncapped one at the recheck size)
def test_capped_sweep_with_recheck_gives_the_uncapped_rows(baseline, tmp_path, monkeypatch):
    """The sweep's recheck wiring, end to end: with a cap check that flags every step, every episode is
    rerun on the uncapped model, so every row is the uncapped sweep's; without the recheck the flags
    stay in the rows. (What the real check flags: tests/sim/test_contact_caps.py.)"""
    import dataclasses

    from ariojax.sim import contact_caps

    monkeypatch.setattr(contact_caps, "cap_check", lambda m: (lambda model, d: True))
    out_a, df_a = baseline
    cfg = dataclasses.replace(_cfg(), max_geom_pairs=8, max_contact_points=16)
    df = run_sweep(cfg, tmp_path / "capped", progress=False)
    assert df.contact_cap_rechecked.all() and (df.contact_cap_substeps == 0).all()
    for col in df_a.columns:   # floats: the rerun batch has another size, XLA rounds a few ulp apart
        a, b = df[col].to_numpy(), df_a[col].to_numpy()
        if a.dtype.kind == "f":
            np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6, err_msg=col)
        else:
            np.testing.assert_array_equal(a, b, err_msg=col)
    raw = run_sweep(dataclasses.replace(cfg, recheck=False), tmp_path / "raw", progress=False)
    assert "contact_cap_rechecked" not in raw and (raw.contact_cap_substeps > 0).all()
    manifest = json.loads((tmp_path / "raw" / "manifest.json").read_text())
    assert manifest["config"]["recheck"] is False and manifest["config"]["max_contact_points"] == 16


# ----------------------------------------------------------------------------- integrity

def _copy_run(baseline, tmp_path, name="copy"):
    import shutil
    out = tmp_path / name
    shutil.copytree(baseline[0], out)
    return out


def test_manifest_records_versions_and_a_resume_across_versions_is_refused(baseline, tmp_path):
    from ariojax import results

    out = _copy_run(baseline, tmp_path)
    manifest = json.loads((out / "manifest.json").read_text())
    v = manifest["versions"]
    assert set(results.VERSIONED) <= set(v) and v["ariojax"] == "0.1.0" and v["jax"] and v["mujoco"] == "3.17.0"
    assert v["git"] is None or len(v["git"]["revision"]) == 40      # a checkout records its revision
    manifest["versions"] = dict(v, jax="0.0.1")                     # a run begun before an upgrade
    (out / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ValueError, match=r"other code versions \(jax: 0\.0\.1 -> .*--allow-version-change"):
        run_sweep(_cfg(), out, progress=False)
    logs = []
    df = run_sweep(_cfg(), out, progress=False, allow_version_change=True, log=logs.append)
    pd.testing.assert_frame_equal(df.reset_index(drop=True), baseline[1].reset_index(drop=True))
    resumed = json.loads((out / "manifest.json").read_text())
    assert len(resumed["resumes"]) == 1 and resumed["resumes"][0]["versions"]["jax"] == v["jax"]
    assert any("resuming with other code versions" in s for s in logs)
    del resumed["versions"]                                          # a run directory from before versions
    (out / "manifest.json").write_text(json.dumps(resumed))
    with pytest.raises(ValueError, match="not recorded"):
        run_sweep(_cfg(), out, progress=False)


def test_resume_checks_each_chunk_for_schema_rows_and_pages(baseline, tmp_path):
    """Three chunks that pass the old check (a valid footer): another schema, a corrupt data page, a
    missing row. The resume check moves each aside (``*.bad``) and redoes it; the rows are the baseline's."""
    import pyarrow as pa

    out = _copy_run(baseline, tmp_path)
    chunks = out / "chunks"
    t = pq.read_table(chunks / "gap-00000.parquet")
    pq.write_table(t.rename_columns(["success_rate" if c == "success" else c for c in t.column_names]),
                   chunks / "gap-00000.parquet")
    path = chunks / "gap-00001.parquet"
    col = pq.ParquetFile(path).metadata.row_group(0).column(t.column_names.index("min_clearance"))
    data = bytearray(path.read_bytes())
    at = col.data_page_offset + col.total_compressed_size - 6          # inside the page's values
    data[at] ^= 0xFF
    path.write_bytes(bytes(data))
    pq.read_metadata(path)                                             # the footer is still valid
    st = pq.read_table(chunks / "static_target-00000.parquet")
    pq.write_table(st.slice(0, 1), chunks / "static_target-00000.parquet")
    assert pa.concat_tables([st.slice(0, 1), st]).num_rows == 3        # (same schema: only the count is wrong)
    logs = []
    df = run_sweep(_cfg(), out, progress=False, log=logs.append)
    pd.testing.assert_frame_equal(df.reset_index(drop=True), baseline[1].reset_index(drop=True))
    text = "\n".join(logs)
    assert "gap-00000.parquet: another schema than the run's (missing ['success']; extra ['success_rate'])" in text
    assert "gap-00001.parquet: unreadable" in text
    assert "static_target-00000.parquet: 1 rows, expected 2" in text
    assert sorted(p.name for p in chunks.glob("*.bad")) == ["gap-00000.parquet.bad", "gap-00001.parquet.bad",
                                                            "static_target-00000.parquet.bad"]


def test_chunks_are_fsynced_before_the_rename(tmp_path, monkeypatch):
    from ariojax import results

    ops = []
    real_fsync, real_replace = os.fsync, os.replace

    def fsync(fd):
        ops.append(("fsync", os.readlink(f"/proc/self/fd/{fd}") if os.path.exists("/proc/self/fd") else fd))
        real_fsync(fd)

    def replace(a, b):
        ops.append(("replace", str(a), str(b)))
        real_replace(a, b)
    monkeypatch.setattr(results.os, "fsync", fsync)
    monkeypatch.setattr(results.os, "replace", replace)
    path = tmp_path / "chunks" / "x-00000.parquet"
    results.write_chunk(path, {"a": np.arange(3)})
    assert [o[0] for o in ops] == ["fsync", "replace", "fsync"]
    if os.path.exists("/proc/self/fd"):
        assert ops[0][1] == str(path) + ".tmp" and ops[1][1:] == (str(path) + ".tmp", str(path))
        assert ops[2][1] == str(path.parent)                           # the directory entry too


def test_the_run_directory_is_locked(tmp_path):
    """A second process is refused while one holds the run directory; the lock goes with the holder,
    also when it is killed with SIGKILL."""
    import signal

    from ariojax import results

    out = tmp_path / "run"
    cfg = {"n": 1}
    probe = textwrap.dedent(f"""
        from ariojax import results
        try:
            results.open_run_dir({str(out)!r}, {cfg!r})
        except ValueError as e:
            print("refused:", e)
        else:
            print("opened")
    """)

    def other():   # run from tmp_path: the probe imports the same installed ariojax as this process
        return subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120,
                              cwd=tmp_path).stdout

    results.open_run_dir(out, cfg)
    assert other().startswith("refused:") and "in use by another process" in other()
    results.release_run_dir(out)
    assert other().strip() == "opened"
    holder = subprocess.Popen([sys.executable, "-c", probe.replace('print("opened")', 'print("opened", flush=True)\n'
                                                                   '    import time; time.sleep(600)')],
                              stdout=subprocess.PIPE, text=True, cwd=tmp_path)
    try:
        assert holder.stdout.readline().strip() == "opened"
        with pytest.raises(ValueError, match="in use by another process"):
            results.open_run_dir(out, cfg)
        os.kill(holder.pid, signal.SIGKILL)
        holder.wait(30)
    finally:
        if holder.poll() is None:
            holder.kill()
    results.open_run_dir(out, cfg)                                     # released with the killed holder
    results.release_run_dir(out)


def test_family_names_are_limited_before_anything_is_written(tmp_path):
    from ariojax import results

    text = (Path(FAMS[1]).read_text()).replace('name = "gap"', 'name = "../../x"')
    fam = tmp_path / "evil.toml"
    fam.write_text(text)
    out = tmp_path / "run"
    with pytest.raises(ValueError, match=r"evil.toml: family name '\.\./\.\./x': only letters, digits"):
        run_sweep(SweepConfig(families=(str(fam),), n=1, width=8, height=6, horizon_s=1.0), out, progress=False)
    assert not out.exists()
    with pytest.raises(ValueError, match="only letters"):
        results.chunk_file(tmp_path, "a/b", 0)


@pytest.mark.parametrize("kw, message", [({"horizon_s": float("nan")}, "--horizon"), ({"horizon_s": 0.0}, "--horizon"),
                                         ({"horizon_s": float("inf")}, "--horizon"), ({"n": 0}, "--n"),
                                         ({"seed": -1}, "--seed"), ({"chunk": 0}, "--chunk"),
                                         ({"width": 0}, "too small")])
def test_sweep_config_refuses_bad_numbers(kw, message):
    with pytest.raises(ValueError, match=message):
        SweepConfig(**{"families": FAMS, "n": 1, **kw})
