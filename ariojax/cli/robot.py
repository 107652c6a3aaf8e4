"""``ariojax robot``: the on-robot loop against a simulated, recorded or real robot (``ariojax.hw``)."""

from __future__ import annotations

import argparse

from ariojax.cli import options as opt

HELP = "run the on-robot loop (--driver sim|replay|realsense)"
# the loop's end status -> exit code (anything else: EXIT_ERROR)
EXIT_CODES = {"done": opt.EXIT_OK, "fault": opt.EXIT_FAULT, "interrupted": opt.EXIT_INTERRUPTED}


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``ariojax robot``."""
    # the driver registry lives with the robot side (OpenCV, JAX); imported when the parser is built, which
    # ariojax.cli.main() does after configuring JAX, so that importing ariojax.cli stays light
    from ariojax.hw.session import DRIVERS
    p.add_argument("--driver", choices=tuple(DRIVERS), default="sim",
                   help="sim: MuJoCo C simulation of scenarios/ario.xml; replay: a recorded session; "
                        "realsense: a RealSense camera (pyrealsense2, the [hw] extra)")
    p.add_argument("--scenario", help="family TOML or shipped family name for --driver sim (and P_ext for others)")
    p.add_argument("--replay", metavar="LOG", help="recorded session (directory or session.mcap) for --driver replay")
    p.add_argument("--log", metavar="DIR", help="write the session log (MCAP) to DIR/session.mcap")
    p.add_argument("--params", metavar="P.toml", help="PlannerParams overrides ([planner] table)")
    p.add_argument("--p-ext", metavar="x,y,z,rx,ry,rz", help="external gripper pose command in B0 (m, rotvec rad)")
    pext = p.add_mutually_exclusive_group()
    pext.add_argument("--pext-socket", nargs="?", const="", default=None, metavar="PATH",
                      help="accept P_ext poses as JSON lines on a Unix socket only this user can use (default "
                           "path: a fresh private directory, printed at start)")
    pext.add_argument("--pext-port", type=opt.port, metavar="PORT",
                      help="accept P_ext poses on 127.0.0.1:PORT instead (0: any free port); clients must send the "
                           "token printed at start (a file readable by this user only) as their first line")
    p.add_argument("--duration", type=opt.positive_float, help="session length, s > 0 (default: the scenario's "
                                                              "horizon; realsense 60 s)")
    rt = p.add_mutually_exclusive_group()
    rt.add_argument("--realtime", dest="realtime", action="store_true", default=None,
                    help="step the simulation in real time (compute costs simulated time)")
    rt.add_argument("--fast", dest="realtime", action="store_false",
                    help="simulate as fast as possible, computation takes no simulated time (default for sim)")
    p.add_argument("--perception", choices=("camshift", "ground_truth"), default=None,
                   help="target perception: host CamShift (default; the only one for realsense) or the "
                        "simulator's ground-truth segmentation")
    p.add_argument("--width", type=opt.positive_int,
                   help="depth image width (default: sim 80; realsense 320)")
    p.add_argument("--height", type=opt.positive_int,
                   help="depth image height (default: sim 60; realsense 240)")
    p.add_argument("--seed", type=opt.seed, default=0, help="scene sample of a family file and sensor noise seed")
    p.add_argument("--stop-after-grasp", type=opt.nonneg_float, default=None, metavar="S",
                   help="end the session S seconds after the gripper closes (default 3 for sim)")
    p.add_argument("--color-every", type=opt.nonneg_int, default=None, metavar="N",
                   help="log the colour image every N cycles (0 never; default 1 with CamShift, else 0)")
    opt.add_live_arguments(p)


def command(args: argparse.Namespace) -> int:
    """``ariojax robot``: the on-robot loop against a simulated, recorded or real robot (code in hw/)."""
    # the robot side (JAX, MuJoCo, OpenCV, the drivers) is imported when the command runs, not at start-up
    from ariojax.hw import session

    result, same = session.run_session(args)
    print(session.summary(result))
    if same is None:
        return EXIT_CODES.get(result.status, opt.EXIT_ERROR)
    print(f"replay: {same['equal']} of {same['compared']} recorded commands reproduced bit for bit"
          + ("" if same["first_mismatch"] is None else f"; first mismatch at cycle {same['first_mismatch']}"))
    return EXIT_CODES.get(result.status, opt.EXIT_ERROR) if same["equal"] == same["compared"] \
        else opt.EXIT_REPLAY_MISMATCH
