"""``ariojax tune``: parameter search over PlannerParams (grid or Optuna), every trial batched against the
same scenes (``ariojax.tune``)."""

from __future__ import annotations

import argparse
from pathlib import Path

from ariojax.cli import options as opt

HELP = "parameter search over PlannerParams (grid or Optuna), batched"


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``ariojax tune``."""
    # ariojax.tune (JAX, pandas) names the strategies and samplers; imported when the parser is built, which
    # ariojax.cli.main() does after configuring JAX, so that importing ariojax.cli stays light
    from ariojax.tune import SAMPLERS, STRATEGIES
    p.add_argument("families", nargs="+", help="family TOML files (or names of shipped families)")
    p.add_argument("--n", type=opt.positive_int, default=16, help="scenes per family (every trial sees the same ones)")
    p.add_argument("--trials", type=opt.positive_int, default=None,
                   help="trials to finish (grid: default the whole grid)")
    p.add_argument("--out", type=Path, required=True, help="output directory (resumable)")
    p.add_argument("--space", default=None, help="search-space TOML (default: the shipped default_space)")
    p.add_argument("--strategy", choices=STRATEGIES, default="optuna")
    p.add_argument("--sampler", choices=SAMPLERS, default="tpe", help="Optuna sampler")
    p.add_argument("--batch", type=opt.positive_int, default=None, help="trials per batched evaluation (ask/tell batch)")
    p.add_argument("--objective", default=None,
                   help="scalar objective weights, e.g. clean_success=1,collision=-1,time=-0.01 (default: multi-objective)")
    p.add_argument("--params", type=Path, default=None, help="base PlannerParams (TOML); the space overrides it")
    p.add_argument("--resolution", default="80x60", help="depth resolution WxH")
    p.add_argument("--horizon", type=opt.positive_float, default=None, help="episode length override, s")
    p.add_argument("--seed", type=opt.seed, default=0)
    p.add_argument("--chunk", type=opt.positive_int, default=None,
                   help="episodes per compiled call (default: sized to the device)")
    p.add_argument("--heatmap-y", default=None, help="threshold on the heatmap's y axis (default: the space's first "
                                                     "dimension other than gamma)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--no-validate", action="store_true", help="skip the host-side scene checks")
    p.add_argument("--allow-version-change", action="store_true",
                   help="resume a search begun with other code versions (the manifest records both)")
    p.add_argument("--storage", default=None, metavar="URL",
                   help="Optuna RDB storage (sqlite:///study.db, postgresql://user:pw@host/db): hosts running the "
                        "same command share one study (docs/tuning.md)")


def command(args: argparse.Namespace) -> int:
    """``ariojax tune FAMILY.toml... --n N --trials T --out DIR``: parameter search (grid or Optuna) with
    every trial batched against the same scenes -> best_params.toml, trials.parquet, report; resumable."""
    # JAX, pandas and Optuna are imported when a search runs, not at start-up (``--help`` stays quick)
    from ariojax import scenario as sc
    from ariojax import search_space as ss
    from ariojax.params import load_params
    from ariojax.tune import TuneConfig, parse_weights, resolve_space_path, run_tune

    w, h = opt.resolution(args.resolution, example="80x60")
    cfg = TuneConfig(families=tuple(str(sc.resolve_family_path(f)) for f in args.families), n=args.n,
                     space=str(resolve_space_path(args.space)), trials=args.trials, strategy=args.strategy,
                     sampler=args.sampler, batch=args.batch,
                     objective=parse_weights(args.objective) if args.objective else None, seed=args.seed,
                     width=w, height=h, horizon_s=args.horizon, chunk=args.chunk, storage=args.storage)
    ss.load_space(cfg.space)  # fail on a bad space before anything compiles
    df = run_tune(cfg, args.out, load_params(args.params), progress=not args.no_progress,
                  validate=not args.no_validate, heatmap_y=args.heatmap_y,
                  allow_version_change=args.allow_version_change)
    if df is None:
        return opt.EXIT_ERROR
    print(f"trials:      {args.out / 'trials.parquet'}")
    print(f"best params: {args.out / 'best_params.toml'}  (use with --params)")
    print(f"report:      {args.out / 'report.md'}")
    return opt.EXIT_OK
