"""``ariojax sweep``: a batch robustness sweep over scenario families -> Parquet + report (``ariojax.sweep``)."""

from __future__ import annotations

import argparse

from ariojax.cli import options as opt

HELP = "batch robustness sweep over scenario families"


def add_sweep_arguments(p: argparse.ArgumentParser, default_n: int, default_res: str) -> None:
    """The options ``ariojax sweep`` and ``ariojax demo`` share (defaults: scenes per family, resolution)."""
    p.add_argument("--n", type=opt.positive_int, default=default_n, help="scenes per family")
    p.add_argument("--out", default=None, help="output directory (resumable): a path, or a pyarrow filesystem URI "
                                              "(s3://bucket/run, gs://..., hdfs://..., file:///...)")
    p.add_argument("--seed", type=opt.seed, default=0)
    p.add_argument("--resolution", default=default_res, help="depth resolution WxH, e.g. 160x120")
    p.add_argument("--chunk", type=opt.positive_int, default=None,
                   help="scenes per chunk (default: sized to the device)")
    p.add_argument("--horizon", type=opt.positive_float, default=None, help="episode length override, s")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--no-validate", action="store_true", help="skip the host-side scene checks")
    p.add_argument("--max-geom-pairs", type=opt.nonneg_int, default=None,
                   help="MJX broad phase: keep the K nearest contact pairs of each geom-type pair (faster; "
                        "episodes where a dropped pair may have touched are flagged and rerun uncapped); "
                        "0 = every pair; default: a resumed run's, else 8 on a GPU, 0 on a CPU")
    p.add_argument("--max-contact-points", type=opt.nonneg_int, default=None,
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
    opt.add_params_argument(p)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``ariojax sweep``."""
    p.add_argument("families", nargs="+", help="family TOML files (or names of shipped families)")
    add_sweep_arguments(p, default_n=64, default_res="160x120")


def run_sweep_command(args: argparse.Namespace, families, title: str) -> int:
    """Run (or resume) the sweep the options describe over ``families``, then write its summary."""
    # JAX, pandas and the sweep's compiled code are imported here, when a sweep runs, not at start-up
    # (the parser is built before JAX is configured; ``--help`` stays quick).
    from ariojax.params import load_params
    from ariojax.results import run_path
    from ariojax.scenario import resolve_family_path
    from ariojax.sweep import SweepConfig, run_sweep, summarize

    w, h = opt.resolution(args.resolution)
    paths = tuple(str(resolve_family_path(f)) for f in families)
    cfg = SweepConfig(families=paths, n=args.n, seed=args.seed, width=w, height=h, chunk=args.chunk,
                      horizon_s=args.horizon, max_geom_pairs=args.max_geom_pairs,
                      max_contact_points=args.max_contact_points, recheck=not args.no_recheck)
    out = run_path(args.out)
    df = run_sweep(cfg, out, load_params(args.params), progress=not args.no_progress,
                   validate=not args.no_validate, allow_version_change=args.allow_version_change,
                   ray_address=args.ray)
    if df is None:
        return opt.EXIT_ERROR
    summarize(df, out, title=title)
    return opt.EXIT_OK


def command(args: argparse.Namespace) -> int:
    """``ariojax sweep FAMILY.toml... --n N --out DIR``: batch robustness sweep -> Parquet + report; resumable."""
    if args.out is None:
        raise ValueError("--out DIR is required")
    return run_sweep_command(args, args.families, "ariojax sweep")
