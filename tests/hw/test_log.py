"""ariojax.hw.log: MCAP session files (written through the Foxglove SDK) round-trip bit-exactly, survive a
crashed writer (a child killed with SIGKILL mid-session, a disk that fails mid-commit), and read with
the stock reader, every message decoded by its schema."""

import json
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from ariojax import viz
from ariojax.params import PlannerParams
from ariojax.hw import log as hwlog

# the persistent compilation cache of the test session (tests/conftest.py): a child loop loads plan_step from it
JAX_CACHE = Path(os.environ.get("ARIOJAX_TEST_CACHE", Path(__file__).parents[2] / ".pytest_cache" / "jax"))


def _special_depth(h=6, w=8):
    rng = np.random.default_rng(1)
    d = rng.uniform(0.1, 1.2, (h, w)).astype(np.float32)
    d[0, 0], d[0, 1], d[0, 2], d[0, 3] = np.nan, np.inf, -0.0, 0.0
    d[1, 0] = np.float32(1e-42)  # a denormal
    return d


def test_images_round_trip_bit_exact(tmp_path):
    depth = _special_depth()
    color = np.random.default_rng(2).integers(0, 256, (12, 16, 3), dtype=np.uint8)
    mask = np.zeros((6, 8), np.uint8)
    mask[2:4, 3:6] = 255
    w = hwlog.SessionWriter(tmp_path, fsync=False)
    w.image(hwlog.TOPIC_DEPTH, 1.25, depth, "32FC1")
    w.image(hwlog.TOPIC_COLOR, 1.25, color, "bgr8")
    w.image(hwlog.TOPIC_MASK, 1.25, mask, "mono8")
    w.close()
    c = hwlog.read_log(tmp_path)
    assert c.complete and c.error is None
    got = {m.topic: m for m in c.messages}
    d2 = hwlog.decode_image(got[hwlog.TOPIC_DEPTH].payload)
    assert d2.dtype == np.float32 and d2.view(np.uint32).tobytes() == depth.view(np.uint32).tobytes()
    assert np.array_equal(hwlog.decode_image(got[hwlog.TOPIC_COLOR].payload), color)
    assert np.array_equal(hwlog.decode_image(got[hwlog.TOPIC_MASK].payload), mask)
    p = got[hwlog.TOPIC_DEPTH].payload
    assert got[hwlog.TOPIC_DEPTH].schema == "foxglove.RawImage"
    assert (p.width, p.height, p.encoding, p.step, p.frame_id) == (8, 6, "32FC1", 32, "wrist_cam")
    assert (p.timestamp.seconds, p.timestamp.nanos) == (1, 250_000_000)
    assert got[hwlog.TOPIC_DEPTH].log_time == 1_250_000_000


def test_json_floats_exact_and_nonfinite_listed(tmp_path):
    q = (np.arange(6, dtype=np.float32) + np.float32(1 / 3)) * np.float32(0.7)
    q64 = np.array([np.pi, np.e, 1e-300, -2.5, 0.1, 1 / 3])
    w = hwlog.SessionWriter(tmp_path, fsync=False)
    w.write(hwlog.TOPIC_CYCLE, 0.5, {"cycle": 0, "q": q, "odom": q64, "info": {"d_min": np.float32(np.nan)},
                                     "t": float("inf")})
    w.close()
    (m,) = hwlog.read_log(tmp_path).messages
    assert np.array_equal(np.asarray(m.payload["q"], np.float32), q)
    assert np.array_equal(np.asarray(m.payload["odom"]), q64)
    assert m.payload["info"]["d_min"] is None and m.payload["t"] is None
    assert m.payload["nonfinite"] == ["info.d_min", "t"]


def _write_cycles_then_die(path, n, die):
    """A child process writes n flushed cycles, then dies without closing (os._exit) if die."""
    code = textwrap.dedent(f"""
        import os, numpy as np
        from ariojax.hw import log as hwlog
        w = hwlog.SessionWriter({str(path)!r})
        w.write(hwlog.TOPIC_SESSION, 0.0, {{"driver": "test"}})
        for k in range({n}):
            w.write(hwlog.TOPIC_CYCLE, 0.25 * k, {{"cycle": k}})
            w.image(hwlog.TOPIC_DEPTH, 0.25 * k, np.full((6, 8), k, np.float32), "32FC1")
            w.flush()
        if {die}:
            w.write(hwlog.TOPIC_CYCLE, 99.0, {{"cycle": -1}})  # unflushed: may be lost
            os._exit(3)
        w.close()
    """)
    env = dict(os.environ, PYTHONPATH=os.getcwd())
    return subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)


def test_crashed_writer_keeps_every_flushed_cycle(tmp_path):
    r = _write_cycles_then_die(tmp_path, 7, die=True)
    assert r.returncode == 3, r.stderr
    c = hwlog.read_log(tmp_path)
    assert not c.complete
    cycles = [m.payload["cycle"] for m in c.topic(hwlog.TOPIC_CYCLE)]
    assert cycles[:7] == list(range(7))
    depths = c.topic(hwlog.TOPIC_DEPTH)
    assert [float(hwlog.decode_image(m.payload)[0, 0]) for m in depths] == [float(k) for k in range(7)]


def test_truncated_file_reads_up_to_the_damage(tmp_path):
    r = _write_cycles_then_die(tmp_path, 5, die=False)
    assert r.returncode == 0, r.stderr
    full = (tmp_path / hwlog.SESSION_FILE).read_bytes()
    c_full = hwlog.read_log(tmp_path)
    assert c_full.complete and len(c_full.topic(hwlog.TOPIC_CYCLE)) == 5
    for cut in (len(full) - 10, len(full) // 2, 40):
        p = tmp_path / f"cut{cut}.mcap"
        p.write_bytes(full[:cut])
        c = hwlog.read_log(p)
        assert not c.complete and c.error
        got = [m.payload["cycle"] for m in c.topic(hwlog.TOPIC_CYCLE)]
        assert got == list(range(len(got)))  # a prefix, in order, nothing garbled
    assert len(hwlog.read_log(tmp_path / f"cut{len(full) - 10}.mcap").topic(hwlog.TOPIC_CYCLE)) == 5


def test_stock_mcap_reader_and_foxglove_schemas(tmp_path):
    """The SDK's schemas: the images are foxglove.RawImage in Protobuf, the project's records JSON with their
    JSON schema; the stock reader decodes both (``viz.decoder_factories``)."""
    w = hwlog.SessionWriter(tmp_path, fsync=False)
    w.write(hwlog.TOPIC_SESSION, 0.0, {"driver": "x"})
    w.image(hwlog.TOPIC_DEPTH, 0.0, np.ones((2, 3), np.float32), "32FC1")
    w.write(hwlog.TOPIC_CYCLE, 0.0, {"cycle": 0})
    w.close()
    with open(tmp_path / hwlog.SESSION_FILE, "rb") as f:
        reader = make_reader(f, decoder_factories=viz.decoder_factories())
        summary = reader.get_summary()
        assert summary.statistics.message_count == 3
        seen = {ch.topic: (schema, ch, dec) for schema, ch, _, dec in reader.iter_decoded_messages()}
    schema, ch, img = seen[hwlog.TOPIC_DEPTH]
    assert (schema.name, schema.encoding, ch.message_encoding) == ("foxglove.RawImage", "protobuf", "protobuf")
    assert np.array_equal(hwlog.decode_image(img), np.ones((2, 3), np.float32))
    schema, ch, cyc = seen[hwlog.TOPIC_CYCLE]
    assert (schema.name, schema.encoding, ch.message_encoding) == ("ariojax.Cycle", "jsonschema", "json")
    assert json.loads(schema.data)["title"] == "ariojax.Cycle" and cyc == {"cycle": 0}


def test_raw_image_rejects_wrong_channels():
    with pytest.raises(ValueError, match="bgr8"):
        hwlog.raw_image(np.zeros((4, 4), np.uint8), "bgr8", 0.0)


DT_PLAN, DT_EXEC = float(PlannerParams().dt_plan), float(PlannerParams().dt_exec)


def test_a_session_killed_with_sigkill_reads_with_the_stock_readers(tmp_path):
    """A child process runs the loop (synthetic camera, dry-run actuators, a clock that advances in
    wait_until) and is killed with SIGKILL while it waits for its 8th tick; the mcap library's own
    readers read the file to its end, without an error: every cycle before the kill, in order."""
    from mcap.reader import NonSeekingReader
    code = textwrap.dedent(f"""
        import os, sys, time
        import jax
        jax.config.update("jax_compilation_cache_dir", {str(JAX_CACHE)!r})
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
        import numpy as np
        from ariojax.params import PlannerParams
        from ariojax.robot import load_camera_params, load_robot_params
        from ariojax.hw.driver import CameraRobotDriver, KinematicRobot
        from ariojax.hw.faults import SyntheticCamera
        from ariojax.hw.loop import LoopConfig, run_loop
        from ariojax.hw.perceive import logged_perception, not_found

        class Clock:
            t = 0.0
            def __call__(self):
                return self.t
        clock = Clock()

        class Driver(CameraRobotDriver):
            def wait_until(self, t):
                if t >= 7 * {DT_PLAN!r} - 1e-9:   # everything before is committed: say so, then hang here
                    print("waiting", flush=True)
                    time.sleep(600)
                clock.t = max(clock.t, t)

        robot, camera = load_robot_params(), load_camera_params(width=80, height=60)
        act = KinematicRobot(np.asarray(robot.q_home), np.asarray(robot.q_min), np.asarray(robot.q_max),
                             float(robot.wheel_radius), float(robot.track), clock)
        drv = Driver(SyntheticCamera(camera, clock), act)
        run_loop(drv, PlannerParams(), robot, camera, logged_perception(lambda: not_found(camera)),
                 LoopConfig(duration=60.0, color_every=1), log_dir={str(tmp_path)!r},
                 p_ext=np.array([0.45, 0.2, 0.7, 0.0, 0.0, 0.0]))
    """)
    env = dict(os.environ, PYTHONPATH=os.getcwd())
    child = subprocess.Popen([sys.executable, "-c", code], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True)
    try:
        line = child.stdout.readline()
        assert line.strip() == "waiting", child.stderr.read()[-3000:]
        os.kill(child.pid, signal.SIGKILL)
        assert child.wait(30) == -signal.SIGKILL
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
    path = tmp_path / hwlog.SESSION_FILE
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=viz.decoder_factories())
        assert reader.get_summary() is None                      # no summary (the writer never finished) ...
        seeking = [(ch.topic, viz.as_dict(d)) for _, ch, _, d in reader.iter_decoded_messages()]   # ... no error
    with open(path, "rb") as f:
        streamed = [(ch.topic, viz.as_dict(d)) for _, ch, _, d in
                    NonSeekingReader(f, decoder_factories=viz.decoder_factories()).iter_decoded_messages()]
    assert seeking == streamed
    cycles = [p["cycle"] for t, p in streamed if t == hwlog.TOPIC_CYCLE]
    assert cycles == list(range(7))                              # ticks 0-6: every one before the kill
    assert [p for t, p in streamed if t == hwlog.TOPIC_SESSION][0]["driver"] == ""
    colors = [p for t, p in streamed if t == hwlog.TOPIC_COLOR]
    assert len(colors) == 7 and (colors[-1]["height"], colors[-1]["width"], colors[-1]["encoding"]) == (120, 160, "bgr8")
    execs = [p for t, p in streamed if t == hwlog.TOPIC_EXEC]
    n_exec = sum(1 for m in range(100) if m * DT_EXEC < 7 * DT_PLAN - 1e-9)   # executions at 0, dt_exec, ...
    assert len(execs) == n_exec and any(any(e["qdot"]) for e in execs)
    assert {t for t, _ in streamed} >= {hwlog.TOPIC_TF, hwlog.TOPIC_CALIBRATION, hwlog.TOPIC_MARKERS,
                                        hwlog.TOPIC_PLANNER_LOG, hwlog.TOPIC_DEPTH}   # the Foxglove view too
    c = hwlog.read_log(path)
    assert not c.complete and c.error is None and len(c.messages) == len(streamed)


def test_a_failed_commit_leaves_the_file_as_its_last_commit(tmp_path):
    """The disk fails half way through a commit's write: the file is put back to the last commit (with
    its provisional end), so the stock reader reads it without an error, and the writer refuses more."""
    w = hwlog.SessionWriter(tmp_path, fsync=False)
    w.write(hwlog.TOPIC_SESSION, 0.0, {"driver": "x"})
    w.write(hwlog.TOPIC_CYCLE, 0.0, {"cycle": 0})
    w.flush()
    real = w._file._pwrite
    calls = []

    def half(data, offset):   # the first write stops half way (the truncation then frees the space)
        calls.append(len(data))
        if len(calls) > 1:
            return real(data, offset)
        real(data[: len(data) // 2], offset)
        raise OSError(28, "No space left on device")
    w._file._pwrite = half
    w.write(hwlog.TOPIC_CYCLE, 0.25, {"cycle": 1})
    with pytest.raises(OSError, match="No space"):
        w.flush()
    assert len(calls) == 2            # the failed commit, then the provisional end put back
    assert w.broken and "No space" in w.broken
    with pytest.raises(OSError, match="failed earlier"):
        w.write(hwlog.TOPIC_CYCLE, 0.5, {"cycle": 2})
    w.abort()
    with open(tmp_path / hwlog.SESSION_FILE, "rb") as f:
        got = [d for _, _, _, d in make_reader(f, decoder_factories=viz.decoder_factories()).iter_decoded_messages()]
    assert got == [{"driver": "x"}, {"cycle": 0}]
