"""The ``ariojax`` command: argparse subcommands, one function per subcommand (DESIGN.md section 2).

Each subcommand registers its parser in :func:`build_parser` and is run by a ``cmd_<name>(args) -> int``
function; :func:`main` turns a ``ValueError`` (bad input, named by the code that raised it) into a
one-line error and exit status 2.
"""

from __future__ import annotations

import argparse
import sys


def cmd_robot(args: argparse.Namespace) -> int:
    """``ariojax robot``: the on-robot loop against a simulated, recorded or real robot (code in hw/)."""
    from hw.session import run_robot_command
    return run_robot_command(args)


def build_parser() -> argparse.ArgumentParser:
    """The ``ariojax`` argument parser with every subcommand registered."""
    parser = argparse.ArgumentParser(prog="ariojax", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)

    from hw.session import add_robot_arguments
    p = sub.add_parser("robot", help="run the on-robot loop (--driver sim|replay|realsense)",
                       description=cmd_robot.__doc__)
    add_robot_arguments(p)
    p.set_defaults(func=cmd_robot)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``ariojax`` console script."""
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except ValueError as e:
        print(f"ariojax {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
