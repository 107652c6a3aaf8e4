"""``ariojax demo``: a small CPU sweep of the paper's four experiment families (the README's main job)."""

from __future__ import annotations

import argparse

from ariojax.cli.sweep import add_sweep_arguments, run_sweep_command

HELP = "small CPU sweep of the paper's scenarios (the README's main job)"
DEFAULTS = {"horizon": 20.0}   # the families' own episode length: Exp. II's approach takes most of it


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``ariojax demo``: those of ``ariojax sweep`` without the families, smaller defaults."""
    add_sweep_arguments(p, default_n=4, default_res="40x30")


def command(args: argparse.Namespace) -> int:
    """``ariojax demo``: a small CPU sweep of the paper's four experiment families (the README's main job)."""
    from ariojax.sweep import default_demo_families   # JAX: when the command runs (ariojax.cli.sweep)

    if args.out is None:
        args.out = "ariojax-demo"
    print(f"ariojax demo: {args.n} scenes x 4 families (the paper's experiments I-III) at "
          f"{args.resolution}, {args.horizon} s episodes; first run compiles for a few minutes")
    return run_sweep_command(args, [str(p) for p in default_demo_families()], "ariojax demo")
