"""The ``ariojax`` command: argparse subcommands, one module per subcommand.

Each subcommand module (:mod:`~ariojax.cli.sweep`, :mod:`~ariojax.cli.demo`, :mod:`~ariojax.cli.tune`,
:mod:`~ariojax.cli.run`, :mod:`~ariojax.cli.robot`) has ``HELP`` (its line in ``ariojax --help``),
``add_arguments(parser)`` and ``command(args) -> int`` (its docstring is the subcommand's description);
:mod:`ariojax.cli.options` holds what they share. :func:`build_parser` registers them, :func:`main` runs
one and turns a ``ValueError`` (bad input, named by the code that raised it) and an OS error (a path,
port or device that cannot be used, a missing optional SDK) into a one-line error (``--debug``: with
the traceback). Exit codes (:mod:`ariojax.cli.options`): 0 success, 1 other errors, 2 bad input,
3 robot fault, 4 a replay that did not reproduce, 130 interrupted.
"""

from __future__ import annotations

import argparse
import errno
import os
import sys
import traceback
from pathlib import Path

from ariojax.cli import demo, options, robot, run, sweep, tune
from ariojax.xla_flags import CPU_SCHEDULER, add_xla_flags

SUBCOMMANDS = {"sweep": sweep, "demo": demo, "tune": tune, "run": run, "robot": robot}


def version() -> str:
    """The installed package's version (importlib.metadata), else the source tree's ``ariojax.__version__``."""
    from importlib import metadata
    try:
        return metadata.version("ariojax")
    except metadata.PackageNotFoundError:
        import ariojax
        return ariojax.__version__


def _setup_jax() -> None:
    """XLA flags and the persistent compilation cache (set before JAX is first imported)."""
    add_xla_flags(CPU_SCHEDULER)
    import jax

    cache = Path(os.environ.get("ARIOJAX_CACHE", Path.home() / ".cache" / "ariojax" / "jax"))
    jax.config.update("jax_compilation_cache_dir", str(cache))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    import contextlib
    import io

    with contextlib.redirect_stdout(io.StringIO()):  # mjx prints "Failed to import warp" (optional backend)
        from mujoco import mjx  # noqa: F401


def build_parser() -> argparse.ArgumentParser:
    """The ``ariojax`` argument parser with every subcommand registered."""
    parser = argparse.ArgumentParser(prog="ariojax", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"%(prog)s {version()}")
    parser.add_argument("--debug", action="store_true", help="print the traceback of an error")
    sub = parser.add_subparsers(dest="command", required=True)
    for name, module in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=module.HELP, description=module.command.__doc__)
        module.add_arguments(p)
        p.set_defaults(func=module.command, **getattr(module, "DEFAULTS", {}))
        # also after the subcommand (the top-level value stays when absent)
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
        return fail(KeyboardInterrupt(), options.EXIT_INTERRUPTED, "interrupted")
    except ValueError as e:
        return fail(e, options.EXIT_BAD_INPUT)
    except ImportError as e:   # an optional SDK that is not installed (e.g. pyrealsense2)
        return fail(e, options.EXIT_BAD_INPUT)
    except OSError as e:
        return fail(e, options.EXIT_ERROR if e.errno in _ENVIRONMENT_ERRNOS else options.EXIT_BAD_INPUT)
