"""The ``ariojax`` command: argparse subcommands, one function per subcommand (DESIGN.md section 2).

Each subcommand registers its parser in :func:`build_parser` and is run by a ``cmd_<name>(args) -> int``
function. :func:`main` turns a ``ValueError`` (bad input, named by the code that raised it) and an OS
error (a path, port or device that cannot be used, a missing optional SDK) into a one-line error
(``--debug``: with the traceback). Exit codes (``ariojax.cliargs``): 0 success, 1 other errors, 2 bad
input, 3 robot fault, 4 a replay that did not reproduce, 130 interrupted.
"""

from __future__ import annotations

import argparse
import errno
import os
import sys
import traceback
from pathlib import Path

from ariojax import cliargs as ca

_CPU_FLAG = "--xla_cpu_enable_concurrency_optimized_scheduler=false"  # vmapped mjx.step hang on CPU


def _setup_jax() -> None:
    """XLA flags and the persistent compilation cache (set before JAX is first imported)."""
    if _CPU_FLAG not in os.environ.get("XLA_FLAGS", ""):
        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + _CPU_FLAG).strip()
    import jax

    cache = Path(os.environ.get("ARIOJAX_CACHE", Path.home() / ".cache" / "ariojax" / "jax"))
    jax.config.update("jax_compilation_cache_dir", str(cache))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    import contextlib
    import io

    with contextlib.redirect_stdout(io.StringIO()):  # mjx prints "Failed to import warp" (optional backend)
        from mujoco import mjx  # noqa: F401


def _add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--params", type=Path, default=None, help="PlannerParams overrides (TOML)")


def _add_sweep_arguments(p: argparse.ArgumentParser, default_n: int, default_res: str) -> None:
    p.add_argument("--n", type=ca.positive_int, default=default_n, help="scenes per family")
    p.add_argument("--out", default=None, help="output directory (resumable): a path, or a pyarrow filesystem URI "
                                              "(s3://bucket/run, gs://..., hdfs://..., file:///...)")
    p.add_argument("--seed", type=ca.seed, default=0)
    p.add_argument("--resolution", default=default_res, help="depth resolution WxH, e.g. 160x120")
    p.add_argument("--chunk", type=ca.positive_int, default=None, help="scenes per chunk (default: sized to the device)")
    p.add_argument("--horizon", type=ca.positive_float, default=None, help="episode length override, s")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--no-validate", action="store_true", help="skip the host-side scene checks")
    p.add_argument("--max-geom-pairs", type=ca.nonneg_int, default=None,
                   help="MJX broad phase: keep the K nearest contact pairs of each geom-type pair (faster; "
                        "episodes where a dropped pair may have touched are flagged and rerun uncapped); "
                        "0 = every pair; default: a resumed run's, else 8 on a GPU, 0 on a CPU")
    p.add_argument("--max-contact-points", type=ca.nonneg_int, default=None,
                   help="MJX: keep the K contacts of least distance as solver rows (faster; checked and "
                        "rerun the same way); 0 = every contact; default: a resumed run's, else 16 on a GPU, 0 on a CPU")
    p.add_argument("--no-recheck", action="store_true",
                   help="with contact caps: keep the flagged episodes as capped (default: rerun them uncapped)")
    p.add_argument("--allow-version-change", action="store_true",
                   help="resume a run begun with other code versions (the manifest records both)")
    p.add_argument("--ray", default=None, metavar="ADDRESS",
                   help="run the chunks as Ray tasks on the Ray cluster at ADDRESS (host:port, ray://host:port, "
                        "'auto': the cluster this host belongs to; one GPU a task where there are GPUs; the "
                        "[cluster] extra; docs/sweeps.md)")
    _add_common(p)


def _resolution(text: str) -> tuple[int, int]:
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise ValueError(f"--resolution: expected WxH like 160x120, got {text!r}") from None
    return w, h


def _run_sweep(args, families, title: str) -> int:
    from ariojax.params import load_params
    from ariojax.results import run_path
    from ariojax.scenario import resolve_family_path
    from ariojax.sweep import SweepConfig, run_sweep, summarize

    w, h = _resolution(args.resolution)
    paths = tuple(str(resolve_family_path(f)) for f in families)
    cfg = SweepConfig(families=paths, n=args.n, seed=args.seed, width=w, height=h, chunk=args.chunk,
                      horizon_s=args.horizon, max_geom_pairs=args.max_geom_pairs,
                      max_contact_points=args.max_contact_points, recheck=not args.no_recheck)
    out = run_path(args.out)
    df = run_sweep(cfg, out, load_params(args.params), progress=not args.no_progress,
                   validate=not args.no_validate, allow_version_change=args.allow_version_change,
                   ray_address=args.ray)
    if df is None:
        return 1
    summarize(df, out, title=title)
    return 0


def cmd_sweep(args: argparse.Namespace) -> int:
    """``ariojax sweep FAMILY.toml... --n N --out DIR``: batch robustness sweep -> Parquet + report; resumable."""
    if args.out is None:
        raise ValueError("--out DIR is required")
    return _run_sweep(args, args.families, "ariojax sweep")


def cmd_demo(args: argparse.Namespace) -> int:
    """``ariojax demo``: a small CPU sweep of the paper's four experiment families (the README's main job)."""
    from ariojax.sweep import default_demo_families

    if args.out is None:
        args.out = "ariojax-demo"
    print(f"ariojax demo: {args.n} scenes x 4 families (the paper's experiments I-III) at "
          f"{args.resolution}, {args.horizon} s episodes; first run compiles for a few minutes")
    return _run_sweep(args, [str(p) for p in default_demo_families()], "ariojax demo")


def cmd_tune(args: argparse.Namespace) -> int:
    """``ariojax tune FAMILY.toml... --n N --trials T --out DIR``: parameter search (grid or Optuna) with
    every trial batched against the same scenes -> best_params.toml, trials.parquet, report; resumable."""
    from ariojax.tune import run_tune_command
    return run_tune_command(args)


def cmd_robot(args: argparse.Namespace) -> int:
    """``ariojax robot``: the on-robot loop against a simulated, recorded or real robot (code in hw/)."""
    from hw.session import run_robot_command
    return run_robot_command(args)


def cmd_run(args: argparse.Namespace) -> int:
    """``ariojax run SCENARIO.toml --out DIR``: one closed-loop episode in the MJX world (ariojax.sim):
    prints the metrics, writes metrics.json, trajectory.npz, trajectory.png, episode.mcap (the Foxglove
    view of every tick) and, with --video, episode.gif (wrist depth | wrist RGB | external view);
    --live serves the episode on Foxglove's WebSocket protocol."""
    from ariojax.sim.episode import EPISODE_SCHEMAS, run_episode
    from hw.session import start_live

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
    return 0


def add_run_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``ariojax run``."""
    p.add_argument("scenario", help="scenario TOML (fixed values, or a family file: one scene is sampled)")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--seed", type=ca.seed, default=None, help="episode seed (sensor noise; family sampling)")
    p.add_argument("--params", default=None, help="PlannerParams overrides (TOML)")
    p.add_argument("--video", action="store_true", help="also write episode.gif")
    p.add_argument("--width", type=ca.positive_int, default=None, help="depth image width (default: the scenario's)")
    p.add_argument("--height", type=ca.positive_int, default=None, help="depth image height (default: the scenario's)")
    p.add_argument("--horizon", type=ca.positive_float, default=None, help="episode length, s (default: the scenario's)")
    p.add_argument("--no-frames", action="store_true",
                   help="do not record the wrist camera's frames (episode.mcap then has no images)")
    from hw.session import add_live_arguments
    add_live_arguments(p)
    p.add_argument("--live-speed", type=ca.positive_float, default=1.0, metavar="X",
                   help="--live: play the episode back at X times real time (default 1)")


def build_parser() -> argparse.ArgumentParser:
    """The ``ariojax`` argument parser with every subcommand registered."""
    parser = argparse.ArgumentParser(prog="ariojax", description=__doc__.splitlines()[0])
    parser.add_argument("--debug", action="store_true", help="print the traceback of an error")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("sweep", help="batch robustness sweep over scenario families", description=cmd_sweep.__doc__)
    p.add_argument("families", nargs="+", help="family TOML files (or names of shipped families)")
    _add_sweep_arguments(p, default_n=64, default_res="160x120")
    p.set_defaults(func=cmd_sweep)

    p = sub.add_parser("demo", help="small CPU sweep of the paper's scenarios (the README's main job)",
                       description=cmd_demo.__doc__)
    _add_sweep_arguments(p, default_n=4, default_res="40x30")
    p.set_defaults(func=cmd_demo, horizon=12.0)

    from ariojax.tune import add_tune_arguments
    p = sub.add_parser("tune", help="parameter search over PlannerParams (grid or Optuna), batched",
                       description=cmd_tune.__doc__)
    add_tune_arguments(p)
    p.set_defaults(func=cmd_tune)

    p = sub.add_parser("run", help="one closed-loop episode in the MJX world: metrics, plot, optional video",
                       description=cmd_run.__doc__)
    add_run_arguments(p)
    p.set_defaults(func=cmd_run)

    from hw.session import add_robot_arguments
    p = sub.add_parser("robot", help="run the on-robot loop (--driver sim|replay|realsense)",
                       description=cmd_robot.__doc__)
    add_robot_arguments(p)
    p.set_defaults(func=cmd_robot)
    for p in sub.choices.values():   # also after the subcommand (the top-level value stays when absent)
        p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help="print the traceback of an error")
    return parser


_ENVIRONMENT_ERRNOS = {errno.ENOSPC, errno.EIO, errno.EDQUOT, errno.ENOMEM}   # not the input's fault: exit 1


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``ariojax`` console script (exit codes: module docstring)."""
    _setup_jax()   # first: the parsers of tune and robot import JAX and MJX
    args = build_parser().parse_args(argv)

    def fail(e: BaseException, code: int, what: str = "error") -> int:
        if args.debug:
            traceback.print_exc()
        print(f"ariojax {args.command}: {what}: {e}" if str(e) else f"ariojax {args.command}: {what}", file=sys.stderr)
        return code
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        return fail(KeyboardInterrupt(), ca.EXIT_INTERRUPTED, "interrupted")
    except ValueError as e:
        return fail(e, ca.EXIT_BAD_INPUT)
    except ImportError as e:   # an optional SDK that is not installed (e.g. pyrealsense2)
        return fail(e, ca.EXIT_BAD_INPUT)
    except OSError as e:
        return fail(e, ca.EXIT_ERROR if e.errno in _ENVIRONMENT_ERRNOS else ca.EXIT_BAD_INPUT)


if __name__ == "__main__":
    sys.exit(main())
