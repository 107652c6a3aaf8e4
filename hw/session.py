"""``ariojax robot``: scenario loading, driver and perception set-up, the loop, the summary.

``ariojax.cli.robot`` registers the subcommand's options and calls :func:`run_session` (or, for
``--driver replay``, :func:`replay_session`), then prints :func:`summary` and turns the status into
the exit code. Scenario files of both kinds work: a *family* (``[family]`` table,
``ariojax.scenario``; one scene is sampled with ``--seed``) and a *fixed* scenario
(``[episode]``/``[target]`` tables, ``ariojax.sim.scenario``).
"""

from __future__ import annotations

import argparse
import dataclasses
import tomllib
from pathlib import Path

import cv2
import numpy as np

from ariojax.params import PlannerParams, load_params


@dataclasses.dataclass(frozen=True)
class RobotScenario:
    """One scene for the robot loop: SceneSpec, Scene, the file's PlannerParams (or None), horizon (s),
    image size (or None), P_ext (6,) or None, source path, kind 'family' | 'fixed'."""

    spec: object
    scene: object
    params: PlannerParams | None
    horizon_s: float
    width: int | None
    height: int | None
    p_ext: np.ndarray | None
    source: str
    kind: str


def load_robot_scenario(path: str | Path, robot, seed: int = 0) -> RobotScenario:
    """A scenario file or shipped family name -> RobotScenario, through the simulator's own loader
    (``ariojax.sim.episode.load_any_scenario``: a family is sampled once with ``seed``, as ``ariojax run``)."""
    from ariojax.scenario import resolve_family_path
    from ariojax.sim.episode import load_any_scenario
    from ariojax.hw.pext_server import validate_pose
    path = resolve_family_path(path)
    sc = load_any_scenario(path, robot, seed)
    p_ext = validate_pose(np.asarray(sc.scene.p_ext, np.float64).tolist(), robot, f"{path}: [p_ext] pose") \
        if bool(sc.scene.has_p_ext) else None
    with open(path, "rb") as f:
        kind = "family" if "family" in tomllib.load(f) else "fixed"
    return RobotScenario(sc.spec, sc.scene, sc.params, float(sc.config.horizon_s), sc.width, sc.height, p_ext,
                         str(path), kind)


def color_model_for_rgba(rgba):
    """An HSV-box colour model around a flat target colour (rgba in [0, 1]) for CamShift in the simulator."""
    from ariojax.perception import ColorRange, make_color_model
    bgr = np.uint8(np.rint(np.clip(np.asarray(rgba, float)[:3][::-1], 0, 1) * 255)).reshape(1, 1, 3)
    h, s, v = (float(x) for x in cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV)[0, 0])
    if s < 60:
        raise ValueError(f"target rgba {list(rgba)}: too grey for colour tracking (saturation {s:.0f} < 60)")
    rng = ColorRange(h_lo=(h - 8.0) % 180.0, h_hi=(h + 8.0) % 180.0, s_lo=max(s - 80.0, 50.0), s_hi=255.0,
                     v_lo=max(v - 120.0, 30.0), v_hi=255.0)
    return make_color_model(hsv_range=rng)


# ----------------------------------------------------------------------------- sessions

def start_live(args, json_schemas=None):
    """The --live server the options ask for (None without --live), its address printed."""
    if not getattr(args, "live", False):
        return None
    from ariojax.viz import LiveServer
    from ariojax.hw.log import SCHEMAS
    server = LiveServer(SCHEMAS if json_schemas is None else json_schemas, host=args.live_host, port=args.live_port)
    print(f"Foxglove live: {server.url} (in Foxglove: Open connection -> Foxglove WebSocket; layout "
          "docs/foxglove_layout.json)", flush=True)
    return server


def _pext_server(args, robot):
    """The P_ext socket the options ask for (None: none), its address printed."""
    from ariojax.hw.pext_server import PextServer
    if args.pext_socket is not None:
        server = PextServer(robot, path=args.pext_socket or None)
        print(f"P_ext socket: {server.path} (this user only; JSON lines: {{\"p_ext\": [x, y, z, rx, ry, rz]}})",
              flush=True)
        return server
    if args.pext_port is not None:
        server = PextServer(robot, port=args.pext_port)
        print(f"P_ext socket: {server.address}; send {{\"token\": \"...\"}} first, the token is in "
              f"{server.token_path}", flush=True)
        return server
    return None


def run_session(args: argparse.Namespace):
    """``ariojax robot`` with ``--driver sim`` or ``realsense``: set up, run the loop -> its LoopResult."""
    from ariojax.robot import load_camera_params, load_robot_params
    from ariojax.hw.loop import LoopConfig, run_loop
    from ariojax.hw.pext_server import parse_p_ext
    from ariojax.hw.watchdog import WatchdogConfig
    robot = load_robot_params()
    if args.driver == "replay":
        raise ValueError("--driver replay: a recorded session is run by replay_session")
    if args.log is not None and Path(args.log).exists() and not Path(args.log).is_dir():
        raise ValueError(f"--log {args.log}: exists and is not a directory")
    scenario = load_robot_scenario(args.scenario, robot, args.seed) if args.scenario else None
    if args.driver == "sim" and scenario is None:
        raise ValueError("--scenario: --driver sim needs a scenario file")
    params = load_params(args.params, base=scenario.params if scenario and scenario.params else None)
    p_ext = parse_p_ext(args.p_ext, robot) if args.p_ext else (scenario.p_ext if scenario else None)
    perception_name = args.perception or "camshift"
    color_every = args.color_every if args.color_every is not None else (1 if perception_name == "camshift" else 0)
    if args.driver == "realsense":
        if perception_name != "camshift":
            raise ValueError("--perception: a real camera has no ground truth; use camshift")
        if args.realtime is False:
            raise ValueError("--fast: a real camera runs in real time")
    server = driver = live = None
    try:
        server = _pext_server(args, robot)
        live = start_live(args)
        if args.driver == "sim":
            from ariojax.sim.scene import build_world
            from ariojax.hw.mujoco_driver import MujocoDriver
            width = args.width or scenario.width or 320
            height = args.height or scenario.height or 240
            camera = load_camera_params(width=width, height=height)
            rgba = np.asarray(scenario.scene.target.rgba)
            perception = _perception(perception_name, rgba)
            driver = MujocoDriver(build_world(scenario.spec), scenario.scene, camera,
                                  realtime=bool(args.realtime), seed=args.seed)
            duration = args.duration if args.duration is not None else scenario.horizon_s
            stop_after = 3.0 if args.stop_after_grasp is None else args.stop_after_grasp
        else:
            from ariojax.hw.realsense import open_pipeline, realsense_driver
            perception = _perception(perception_name, None)
            cam, camera = open_pipeline(args.width or 320, args.height or 240)
            driver = realsense_driver(cam, robot)
            print("realsense: dry run (no ARIO arm/base interface here): commands are integrated open-loop")
            duration = args.duration if args.duration is not None else 60.0
            stop_after = args.stop_after_grasp
        cfg = LoopConfig(duration=duration, stop_after_grasp_s=stop_after, color_every=color_every,
                         watchdog=WatchdogConfig())
        owned, driver = driver, None      # run_loop closes it, whatever happens
        result = run_loop(owned, params, robot, camera, perception, cfg, log_dir=args.log, p_ext=p_ext,
                          pext_server=server, scenario=args.scenario, driver_name=args.driver,
                          session_extra={"seed": args.seed, "realtime": bool(args.realtime)}, live=live)
    finally:
        if driver is not None:            # set up but never handed to the loop
            driver.close()
        if server is not None:
            server.close()
        if live is not None:
            live.close()
    return result


def _perception(name: str, rgba):
    from ariojax.perception import make_color_model, red_range
    from ariojax.hw.perceive import camshift_perception, ground_truth_perception
    if name == "ground_truth":
        return ground_truth_perception()
    model = color_model_for_rgba(rgba) if rgba is not None else make_color_model(hsv_range=red_range())
    return camshift_perception(model)


def replay_session(args: argparse.Namespace):
    """``ariojax robot --driver replay``: rerun the loop on a recorded session -> (LoopResult, the
    comparison of its commands with the recorded ones: ``ariojax.hw.replay.compare_commands``)."""
    from ariojax.hw.log import log_path
    from ariojax.hw.replay import compare_commands, replay
    if not args.replay:
        raise ValueError("--replay: --driver replay needs a recorded session (directory or session.mcap)")
    if not log_path(args.replay).is_file():
        raise ValueError(f"--replay {args.replay}: no session log there (expected a directory with session.mcap, "
                         "or the file)")
    live = start_live(args)
    try:
        result, driver, session, records = replay(args.replay, args.perception or "logged", args.log, live=live)
    finally:
        if live is not None:
            live.close()
    return result, compare_commands(session, records)


def summary(result) -> str:
    """The end-of-session summary of a LoopResult: status, reason, cycles, grasp, compile time, latency table."""
    from ariojax.hw.loop import format_latency
    lines = [f"status: {result.status} ({result.reason})",
             f"cycles: {result.cycles} ticks, {result.planned} planned, {result.skipped} skipped; "
             f"plan_step compiled in {result.compile_s:.2f} s",
             f"grasped: {result.grasped}" if result.grasped is not None else "grasped: (unknown to this driver)"]
    if result.log_path is not None:
        lines.append(f"log: {result.log_path}")
    lines.append(format_latency(result.timings))
    return "\n".join(lines)
