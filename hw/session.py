"""``ariojax robot``: scenario loading, driver and perception set-up, the loop, the summary.

``ariojax.cli.robot`` registers the subcommand's options (``--driver`` from :data:`DRIVERS`, the
driver constructors by name) and calls :func:`run_session`, then prints :func:`summary` and turns the
status into the exit code. ``--scenario`` is a family file or a shipped family's name (``ariojax.scenario``):
one scene is sampled with ``--seed``; a family of fixed values is that one scene.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path
from typing import Any, Callable

import cv2
import numpy as np

from ariojax.params import PlannerParams, load_params

# The robot side's other modules (the loop, the drivers, the simulator, a camera SDK) are imported in the
# functions that use them, to keep start-up light: the ``ariojax`` parser imports this module for DRIVERS
# (no import cycle is behind these imports; nothing here is imported by the modules they name).


@dataclasses.dataclass(frozen=True)
class RobotScenario:
    """One scene for the robot loop: SceneSpec, Scene, horizon (s), image size, P_ext (6,) or None, source
    path, kind 'fixed' (a family of fixed values: one scene) | 'family' (one scene sampled with the seed)."""

    spec: object
    scene: object
    horizon_s: float
    width: int
    height: int
    p_ext: np.ndarray | None
    source: str
    kind: str


def load_robot_scenario(path: str | Path, robot, seed: int = 0) -> RobotScenario:
    """A family file or shipped family name -> RobotScenario, through the simulator's own loader
    (``ariojax.sim.episode.load_scenario``: scene 0 of ``seed``, as ``ariojax run``)."""
    from ariojax.sim.episode import load_scenario
    from ariojax.hw.pext_server import validate_pose
    sc = load_scenario(path, robot, seed)
    p_ext = validate_pose(np.asarray(sc.scene.p_ext, np.float64).tolist(), robot, f"{sc.source}: [p_ext] pose") \
        if bool(sc.scene.has_p_ext) else None
    return RobotScenario(sc.spec, sc.scene, float(sc.config.horizon_s), sc.width, sc.height, p_ext, sc.source,
                         "fixed" if sc.family.is_fixed else "family")


def color_model_for_rgba(rgba):
    """An HSV-box colour model around a flat target colour (rgba in [0, 1]) for CamShift in the simulator."""
    from ariojax.perception.color import ColorRange
    from ariojax.perception.tracker import make_color_model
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


@dataclasses.dataclass
class DriverSetup:
    """What a driver constructor (:data:`DRIVERS`) hands the loop: the driver (the loop closes it), the
    parameters and camera it runs with, the perception stage, the loop's config, further ``run_loop``
    arguments (P_ext, the scenario's name, the session header's extras) and, for a replay, what the
    result is compared with (``compare(records) -> dict``, ``ariojax.hw.replay.compare_commands``)."""

    driver: Any
    params: PlannerParams
    robot: Any
    camera: Any
    perception: Any
    config: Any
    loop_kwargs: dict
    compare: Callable[[list[dict]], dict] | None = None


def _p_ext(args, robot, scenario):
    """The fixed P_ext of the options: --p-ext, else the scenario's, else None (the socket's poses go first)."""
    from ariojax.hw.pext_server import parse_p_ext
    return parse_p_ext(args.p_ext, robot) if args.p_ext else (scenario.p_ext if scenario else None)


def _loop_config(args, duration: float, stop_after: float | None, perception_name: str):
    from ariojax.hw.loop import LoopConfig
    from ariojax.hw.watchdog import WatchdogConfig
    color_every = args.color_every if args.color_every is not None else (1 if perception_name == "camshift" else 0)
    return LoopConfig(duration=duration, stop_after_grasp_s=stop_after, color_every=color_every,
                      watchdog=WatchdogConfig())


def _scenario_and_params(args, robot, need_scenario: str | None = None):
    scenario = load_robot_scenario(args.scenario, robot, args.seed) if args.scenario else None
    if need_scenario and scenario is None:
        raise ValueError(f"--scenario: {need_scenario} needs a scenario file")
    return scenario, load_params(args.params)


def sim_driver(args: argparse.Namespace, robot, start_servers: Callable[[], Any]) -> DriverSetup:
    """``--driver sim``: the MuJoCo C simulation of the scenario (``ariojax.sim.mujoco_c`` through
    ``ariojax.hw.mujoco_driver``)."""
    from ariojax.hw.mujoco_driver import MujocoDriver
    from ariojax.robot import load_camera_params
    from ariojax.sim.scene import build_world
    scenario, params = _scenario_and_params(args, robot, need_scenario="--driver sim")
    p_ext = _p_ext(args, robot, scenario)
    perception_name = args.perception or "camshift"
    server = start_servers()
    width = args.width or scenario.width
    height = args.height or scenario.height
    camera = load_camera_params(width=width, height=height)
    perception = _perception(perception_name, np.asarray(scenario.scene.target.rgba))
    driver = MujocoDriver(build_world(scenario.spec), scenario.scene, camera, realtime=bool(args.realtime),
                          seed=args.seed)
    duration = args.duration if args.duration is not None else scenario.horizon_s
    stop_after = 3.0 if args.stop_after_grasp is None else args.stop_after_grasp
    return DriverSetup(driver, params, robot, camera, perception,
                       _loop_config(args, duration, stop_after, perception_name),
                       {"p_ext": p_ext, "pext_server": server, "scenario": args.scenario,
                        "session_extra": {"seed": args.seed, "realtime": bool(args.realtime)}})


def realsense_driver(args: argparse.Namespace, robot, start_servers: Callable[[], Any]) -> DriverSetup:
    """``--driver realsense``: a RealSense camera (``ariojax.hw.realsense``) with dry-run actuators."""
    from ariojax.hw.realsense import open_pipeline, realsense_driver as make_driver
    scenario, params = _scenario_and_params(args, robot)
    p_ext = _p_ext(args, robot, scenario)
    perception_name = args.perception or "camshift"
    if perception_name != "camshift":
        raise ValueError("--perception: a real camera has no ground truth; use camshift")
    if args.realtime is False:
        raise ValueError("--fast: a real camera runs in real time")
    server = start_servers()
    perception = _perception(perception_name, None)
    cam, camera = open_pipeline(args.width or 320, args.height or 240)
    driver = make_driver(cam, robot)
    print("realsense: dry run (no ARIO arm/base interface here): commands are integrated open-loop")
    duration = args.duration if args.duration is not None else 60.0
    return DriverSetup(driver, params, robot, camera, perception,
                       _loop_config(args, duration, args.stop_after_grasp, perception_name),
                       {"p_ext": p_ext, "pext_server": server, "scenario": args.scenario,
                        "session_extra": {"seed": args.seed, "realtime": bool(args.realtime)}})


def replay_driver(args: argparse.Namespace, robot, start_servers: Callable[[], Any]) -> DriverSetup:
    """``--driver replay``: a recorded session played back (``ariojax.hw.replay``); parameters, robot,
    camera, P_ext and the loop's config are the recording's, the commands are compared with it."""
    from ariojax.hw.log import log_path
    from ariojax.hw.replay import compare_commands, prepare_replay
    if not args.replay:
        raise ValueError("--replay: --driver replay needs a recorded session (directory or session.mcap)")
    if not log_path(args.replay).is_file():
        raise ValueError(f"--replay {args.replay}: no session log there (expected a directory with session.mcap, "
                         "or the file)")
    start_servers(p_ext=False)
    driver, session, params, robot, camera, stage, cfg = prepare_replay(args.replay, args.perception or "logged")
    return DriverSetup(driver, params, robot, camera, stage, cfg,
                       {"p_ext_fn": driver.recorded_p_ext, "scenario": session.header.get("scenario"),
                        "session_extra": {"replay_of": str(log_path(args.replay))}},
                       compare=lambda records: compare_commands(session, records))


# --driver NAME -> its constructor: (options, RobotParams, start_servers) -> DriverSetup. A constructor checks
# its options, calls start_servers() (the P_ext socket -> it or None, and the --live server) before it
# builds the driver, and hands the driver over in the DriverSetup.
DRIVERS: dict[str, Callable[..., DriverSetup]] = {"sim": sim_driver, "replay": replay_driver,
                                                  "realsense": realsense_driver}


def run_session(args: argparse.Namespace):
    """``ariojax robot``: set up the ``--driver`` (:data:`DRIVERS`), run the loop -> (LoopResult, for a
    replay the comparison of its commands with the recorded ones, else None)."""
    from ariojax.hw.loop import run_loop
    from ariojax.robot import load_robot_params
    robot = load_robot_params()
    make = DRIVERS.get(args.driver)
    if make is None:
        raise ValueError(f"--driver: expected one of {', '.join(DRIVERS)}, got {args.driver!r}")
    if args.log is not None and Path(args.log).exists() and not Path(args.log).is_dir():
        raise ValueError(f"--log {args.log}: exists and is not a directory")
    server = setup = live = None

    def start_servers(p_ext: bool = True):
        nonlocal server, live
        server = _pext_server(args, robot) if p_ext else None
        live = start_live(args)
        return server

    records: list[dict] = []
    try:
        setup = make(args, robot, start_servers)
        owned, setup.driver = setup.driver, None      # run_loop closes it, whatever happens
        kwargs = dict(setup.loop_kwargs)
        if setup.compare is not None:
            kwargs["on_cycle"] = lambda k, rec: records.append(rec)
        result = run_loop(owned, setup.params, setup.robot, setup.camera, setup.perception, setup.config,
                          log_dir=args.log, driver_name=args.driver, live=live, **kwargs)
    finally:
        if setup is not None and setup.driver is not None:   # set up but never handed to the loop
            setup.driver.close()
        if server is not None:
            server.close()
        if live is not None:
            live.close()
    return result, (setup.compare(records) if setup.compare is not None else None)


def _perception(name: str, rgba):
    from ariojax.hw.perceive import camshift_perception, ground_truth_perception
    from ariojax.perception.color import red_range
    from ariojax.perception.tracker import make_color_model
    if name == "ground_truth":
        return ground_truth_perception()
    model = color_model_for_rgba(rgba) if rgba is not None else make_color_model(hsv_range=red_range())
    return camshift_perception(model)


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
