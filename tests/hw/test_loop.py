"""ariojax.hw.loop against MujocoDriver: it grasps (static and moving target), keeps the planner and execution periods (10 Hz / 8.3 Hz by default),
compiles plan_step once before the robot moves, and takes P_ext from the loopback socket."""

import json
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from ariojax.params import PlannerParams
from ariojax.planner.types import Mode
from ariojax.sim.scene import build_world, make_body, make_scene
from ariojax.hw import log as hwlog
from ariojax.hw.faults import Faults, FaultyDriver
from ariojax.hw.loop import LoopConfig, compiled_variants, run_loop
from ariojax.hw.mujoco_driver import MujocoDriver
from ariojax.hw.perceive import ground_truth_perception
from ariojax.hw import pext_server as ps
from ariojax.hw.pext_server import PextServer, send_lines
from ariojax.hw.replay import load_session
from ariojax.hw.session import load_robot_scenario

REPO = Path(__file__).resolve().parents[2]


def _grasp_session(world, scenario, robot, camera, log_dir, duration=12.0, perception=None):
    drv = FaultyDriver(MujocoDriver(world, scenario.scene, camera), Faults())   # no faults: records calls
    variants = []
    res = run_loop(drv, PlannerParams(), robot, camera, perception or ground_truth_perception(),
                   LoopConfig(duration=duration, stop_after_grasp_s=3.0), log_dir=log_dir, driver_name="sim",
                   on_cycle=lambda k, rec: variants.append(compiled_variants()))
    return res, drv, load_session(log_dir), variants


@pytest.fixture(scope="module")
def static_run(tmp_path_factory, static_world, static_scenario, robot, camera):
    return _grasp_session(static_world, static_scenario, robot, camera, tmp_path_factory.mktemp("static"))


def test_grasps_the_static_target(static_run):
    res, drv, session, _ = static_run
    assert res.status == "done" and res.reason == "grasped"
    assert res.grasped and drv.inner.grasped
    assert session.complete and len(session.cycles) == res.cycles
    modes = [c.record["command"]["mode"] for c in session.cycles]
    assert Mode.GRASP_APPROACH in modes and modes[-1] == Mode.GRASPED
    # the target was lifted with the gripper (simulator truth logged with every cycle)
    z = [c.record["sim"]["target"][2] for c in session.cycles]
    assert max(z) - z[0] >= float(static_run[1].inner.scene.lift_height)


def test_grasps_the_static_target_with_camshift(tmp_path, static_world, static_scenario, robot, camera):
    """CamShift on the rendered colour image (what the robot runs) reports phi in the same convention as
    the simulator's ground truth (the major axis), so the wrist rolls the jaws across the upright
    target and it is grasped too."""
    from ariojax.hw.perceive import camshift_perception
    from ariojax.hw.session import color_model_for_rgba
    perception = camshift_perception(color_model_for_rgba(np.asarray(static_scenario.scene.target.rgba)))
    res, drv, session, _ = _grasp_session(static_world, static_scenario, robot, camera, tmp_path,
                                          perception=perception)
    assert res.status == "done" and res.reason == "grasped", res.reason
    assert res.grasped and drv.inner.grasped
    found = [c.record["target"] for c in session.cycles if c.record["target"] and c.record["target"]["found"]]
    assert len(found) >= 3
    assert all(abs(abs(t["phi"]) - np.pi / 2) < 0.35 for t in found[:3])   # upright: major axis along v


def test_grasps_the_moving_target_with_the_base_driving(tmp_path, robot, camera):
    """Exp. I: the target slides and turns from t = 0, beyond the workspace radius (tests/hw/data)."""
    sc = load_robot_scenario(REPO / "tests" / "hw" / "data" / "moving_target_exp1.toml", robot)
    world = build_world(sc.spec)
    res, drv, session, _ = _grasp_session(world, sc, robot, camera, tmp_path, duration=sc.horizon_s)
    assert res.grasped and res.reason == "grasped", res.reason
    sims = [c.record["sim"] for c in session.cycles]
    first_attached = next(i for i, s in enumerate(sims) if s["attached"])
    moved = np.linalg.norm(np.subtract(sims[first_attached]["target"], sims[0]["target"]))
    assert moved > 0.03                                   # it was caught moving
    assert sims[first_attached]["base"][0] > 0.05         # the base drove toward it


def test_schedule_plan_and_exec_periods_commands_held(static_run):
    res, drv, session, _ = static_run
    t0 = session.header["config"]["t0"]
    dt_plan, dt_exec = session.header["config"]["dt_plan"], session.header["config"]["dt_exec"]
    assert (dt_plan, dt_exec) == pytest.approx((float(PlannerParams().dt_plan), float(PlannerParams().dt_exec)))
    ticks = [c.record["t_tick"] - t0 for c in session.cycles]
    np.testing.assert_allclose(ticks, dt_plan * np.arange(len(ticks)), atol=1e-9)
    execs = [e for e in session.execs if not e["stop"]]
    np.testing.assert_allclose([e["t"] - t0 for e in execs], dt_exec * np.arange(len(execs)), atol=1e-9)
    # each execution sends the newest command planned at or before it, held until the next one
    for e in execs:
        newest = [c for c in session.cycles if c.record["t_tick"] <= e["t"] + 1e-9][-1].record["command"]
        assert e["qdot"] == newest["qdot"] and e["wheels"] == newest["wheels"] and e["gripper"] == newest["gripper"]
    assert len({tuple(e["qdot"]) for e in execs}) > 3      # the commands change over the session


def test_compiled_before_the_robot_moves_and_never_again(static_run):
    res, drv, session, variants = static_run
    assert res.compile_s > 0
    assert drv.calls[0] == "stop"                                  # first act: make sure it stands still
    assert drv.calls.index("send_joint_rates") > drv.calls.index("read_frame[0]")
    assert len(set(variants)) == 1                                 # no recompilation during the session
    start = [m for m in session.events if m["kind"] == "start"][0]
    assert start["data"]["compile_s"] == pytest.approx(res.compile_s)


def test_p_ext_from_the_socket_is_followed(tmp_path, static_world, robot, camera):
    """Target out of view: SEARCH follows P_ext (eq 9); poses arrive on the owner-only Unix socket while
    running. Every bad input of tests/hw/test_pext_server.py, a connection over the cap and a flood over
    the rate limit are fired at it mid-session: each is rejected and logged, the session runs on; of two
    poses in one tick the newest wins."""
    import test_pext_server as tps  # tests/hw is on sys.path (pytest rootdir-relative import)
    target = make_body("capsule", [0.025, 0.06], rgba=(0.9, 0.1, 0.1, 1.0), pos=(-3.0, 0.0, 0.5))
    # the table in view: a moving camera sees its pixels change (an empty view is identical frame to frame,
    # which the watchdog takes for a frozen camera while the robot moves)
    table = make_body("box", [0.30, 0.60, 0.35], rgba=(0.55, 0.42, 0.30, 1.0), pos=(0.92, 0.0, 0.35))
    scene = make_scene(static_world.spec, robot, target=target, table=table, q_arm=[0.0, -1.5, 2.4, -0.6, 0.0])
    drv = MujocoDriver(static_world, scene, camera)
    server = PextServer(robot)
    first, pose = [0.40, -0.10, 0.90, 0.0, 0.0, 0.0], [0.50, 0.15, 0.95, 0.0, 0.0, 0.0]
    replies = {}

    def on_cycle(k, rec):
        if k == 1:
            def client():
                replies["bad"] = [send_lines(server.path, [line]) for line, _, _ in tps.BAD_LINES]

                def drained():     # a closed connection is uncounted when its thread ends, just after its reply
                    t_end = time.time() + 5
                    while server.connections and time.time() < t_end:
                        time.sleep(0.01)
                drained()
                held = [ps._connect(server.path, 5.0) for _ in range(ps.MAX_CONNECTIONS)]
                replies["held"] = []
                for c in held:                 # each one served (so counted) before the one too many
                    c.sendall(b'{"clear": true}\n')
                    replies["held"].append(json.loads(c.recv(4096).decode().splitlines()[0]))
                replies["cap"] = send_lines(server.path, [b'{"clear": true}\n'])
                for c in held:
                    c.close()
                drained()
                replies["flood"] = send_lines(server.path, [b'{"clear": true}\n'] * 30)
                replies["pair"] = send_lines(server.path, [(json.dumps({"p_ext": p}) + "\n").encode()
                                                           for p in (first, pose)])
            t = threading.Thread(target=client)
            t.start()
            t.join(10.0)
            time.sleep(0.05)
    try:
        res = run_loop(drv, PlannerParams(), robot, camera, ground_truth_perception(), LoopConfig(duration=4.0),
                       log_dir=tmp_path, pext_server=server, on_cycle=on_cycle)
    finally:
        server.close()
    assert res.status == "done" and res.reason == "duration", res.reason  # the loop unharmed
    assert all(r["ok"] for r in replies["held"]), replies["held"]
    assert all(not r[0]["ok"] for r in replies["bad"]) and not replies["cap"][0]["ok"]
    assert [r["ok"] for r in replies["flood"]] == [True] * int(ps.MAX_RATE) + [False]
    assert [r["ok"] for r in replies["pair"]] == [True, True]
    s = load_session(tmp_path)
    ev = [e for e in s.events if e["kind"].startswith("p_ext_")]
    rejected = [e["detail"] for e in ev if e["kind"] == "p_ext_rejected"]
    assert len(rejected) == len(tps.BAD_LINES) + 1                         # + the flood's cut-off
    for (_, message, _), detail in zip(tps.BAD_LINES, rejected):
        assert message in detail
    assert "rate limit" in rejected[-1]
    assert [e["detail"] for e in ev if e["kind"] == "p_ext_refused"] == [
        f"too many connections (at most {ps.MAX_CONNECTIONS})"]
    accepted = [e for e in ev if e["kind"] == "p_ext_accepted"]
    assert [e["data"]["applied"] for e in accepted] == [False, True]     # newest pose of the tick wins
    assert np.allclose(accepted[1]["data"]["pose"], pose)
    assert sum(e["data"]["applied"] for e in ev) == 1
    cyc = [c.record for c in s.cycles]
    assert not cyc[0]["has_p_ext"] and not cyc[1]["has_p_ext"]
    assert all(c["has_p_ext"] and np.allclose(c["p_ext"], pose) for c in cyc[2:])
    assert all(c["command"]["mode"] == Mode.SEARCH for c in cyc)
    # the gripper centre converges on the commanded position (base at the origin, yaw ~0: B0 ~ world)
    d = [np.linalg.norm(np.subtract(c["sim"]["grip"], pose[:3]) - [c["sim"]["base"][0], c["sim"]["base"][1], 0])
         for c in cyc]
    assert d[-1] < 0.5 * d[2] and d[-1] < 0.06


def test_realsense_camera_in_the_loop(tmp_path, robot):
    """A software RealSense device streaming at 30 Hz drives the loop in real time (dry-run actuators)."""
    pytest.importorskip("pyrealsense2")
    import test_realsense as trs  # tests/hw is on sys.path (pytest rootdir-relative import)
    if trs.SKIP:
        pytest.skip(trs.SKIP)
    from ariojax.hw.realsense import RealSenseCamera, realsense_driver
    from ariojax.hw.perceive import camshift_perception
    from ariojax.perception.color import red_range
    from ariojax.perception.tracker import make_color_model
    w, h = camera_size = (80, 60)  # the other loop tests' size: plan_step is already compiled for it
    sw = trs.SoftwareCamera(size=camera_size)
    stop = threading.Event()
    z16, color = trs._scene(w, h)

    def stream():  # the device clock is the host's monotonic clock (ms), as a hardware clock would tick
        while not stop.is_set():
            sw.push(z16, color, 1e3 * time.monotonic())
            time.sleep(1 / 30)
    th = threading.Thread(target=stream, daemon=True)
    th.start()
    try:
        cam = RealSenseCamera(sw, depth_scale=trs.UNITS)
        t_end = time.monotonic() + 5.0
        while cam.intrinsics is None and time.monotonic() < t_end:
            cam.read_frame()
        camera = cam.camera_params(d_min=0.15, d_max=1.0)
        drv = realsense_driver(cam, robot)
        res = run_loop(drv, PlannerParams(), robot, camera, camshift_perception(make_color_model(hsv_range=red_range())),
                       LoopConfig(duration=1.5), log_dir=tmp_path, driver_name="realsense")
    finally:
        stop.set()
        th.join(2.0)
        sw.close()
    assert res.status == "done", res.reason
    log = hwlog.read_log(tmp_path)
    cycles = [m.payload for m in log.topic(hwlog.TOPIC_CYCLE)]
    assert len(cycles) >= 5 and all(c["planned"] for c in cycles[1:])
    assert any(c["target"] is not None and c["target"]["found"] for c in cycles)  # the synthetic red box
    assert not drv.actuators.commanded[0].any()                   # stopped at the end


@pytest.mark.slow  # follows the wall clock: a loaded machine misses deadlines and the watchdog stops it
def test_realtime_simulation_keeps_the_schedule(tmp_path, static_world, static_scenario, robot, camera):
    """--realtime: the simulation follows the wall clock; computation costs simulated time."""
    drv = MujocoDriver(static_world, static_scenario.scene, camera, realtime=True)
    w0 = time.monotonic()
    res = run_loop(drv, PlannerParams(), robot, camera, ground_truth_perception(), LoopConfig(duration=1.5),
                   log_dir=tmp_path)
    wall = time.monotonic() - w0
    dt = float(PlannerParams().dt_plan)
    assert res.status == "done" and res.reason == "duration" and res.skipped == 0
    assert res.planned == int(1.5 / dt + 1e-6) + 1     # ticks at 0, dt, ..., up to 1.5 s
    assert wall >= 1.5                                  # real time, not faster (set-up and compile on top;
    # not slower either: every tick below starts within its deadline)
    s = load_session(tmp_path)
    lat = [c.record["now"] - c.record["t_tick"] for c in s.cycles]
    assert max(lat) < 0.5 * dt                           # every tick started within its deadline
    ages = [c.record["now"] - c.record["frame"]["t_depth"] for c in s.cycles]
    assert min(ages) >= 0.0 and max(ages) < 0.05         # frames rendered at the current simulated time
