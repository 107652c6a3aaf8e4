"""``ariojax run``: one closed-loop episode in the MJX world (``ariojax.sim.episode``)."""

from __future__ import annotations

import argparse

from ariojax.cli import options as opt

HELP = "one closed-loop episode in the MJX world: metrics, plot, optional video"


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``ariojax run``."""
    p.add_argument("scenario", help="family TOML or shipped family name (one scene is sampled; fixed values: that scene)")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--seed", type=opt.seed, default=0, help="episode seed: the family's scene and the sensor noise")
    p.add_argument("--params", default=None, help="PlannerParams overrides (TOML)")
    p.add_argument("--video", action="store_true", help="also write episode.gif")
    p.add_argument("--width", type=opt.positive_int, default=None, help="depth image width (default 80)")
    p.add_argument("--height", type=opt.positive_int, default=None,
                   help="depth image height (default 60)")
    p.add_argument("--horizon", type=opt.positive_float, default=None,
                   help="episode length, s (default: the family's horizon_s)")
    p.add_argument("--no-frames", action="store_true",
                   help="do not record the wrist camera's frames (episode.mcap then has no images)")
    opt.add_live_arguments(p)
    p.add_argument("--live-speed", type=opt.positive_float, default=1.0, metavar="X",
                   help="--live: play the episode back at X times real time (default 1)")


def command(args: argparse.Namespace) -> int:
    """``ariojax run FAMILY --out DIR``: one closed-loop episode in the MJX world (ariojax.sim):
    prints the metrics, writes metrics.json, trajectory.npz, trajectory.png, episode.mcap (the Foxglove
    view of every tick) and, with --video, episode.gif (wrist depth | wrist RGB | external view);
    --live serves the episode on Foxglove's WebSocket protocol."""
    # the simulator (JAX, MJX) and the Foxglove server are imported when the command runs, not at start-up
    from ariojax.hw.session import start_live
    from ariojax.sim.episode import EPISODE_SCHEMAS, run_episode

    live = start_live(args, EPISODE_SCHEMAS)
    try:
        result = run_episode(args.scenario, args.out, seed=args.seed, params_path=args.params, video=args.video,
                             width=args.width, height=args.height, horizon_s=args.horizon,
                             frames=not args.no_frames, live=live, live_speed=args.live_speed)
    finally:
        if live is not None:
            live.close()
    m = result["metrics"]
    print(f"clean_success: {m['clean_success']}  success: {m['success']}")
    return opt.EXIT_OK
