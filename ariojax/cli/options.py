"""Shared pieces of the ``ariojax`` subcommands: numeric option types, exit codes, common options.

Every numeric option is parsed by one of these ``argparse`` types, so a bad value (``--horizon nan``,
``--duration 0``, ``--pext-port 99999``) is refused at parse time, with the option named, before any
directory or file is made. Exit codes of every subcommand:

========  ======================================================================================
0         success
1         any other error (a failing disk, a bug: a one-line message, the traceback with --debug)
2         bad input: an option, file, path, port or device that cannot be used as given
3         robot fault: the loop stopped the robot on a watchdog rule (``ariojax robot``)
4         a replay that did not reproduce the recorded commands bit for bit
130       interrupted (Ctrl-C / SIGTERM)
========  ======================================================================================
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

EXIT_OK = 0
EXIT_ERROR = 1
EXIT_BAD_INPUT = 2
EXIT_FAULT = 3
EXIT_REPLAY_MISMATCH = 4
EXIT_INTERRUPTED = 130

SEED_MAX = 2**32 - 1


def _number(text: str, kind):
    try:
        return kind(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {'an integer' if kind is int else 'a number'}, got {text!r}") \
            from None


def _float(text: str, lo: float, strict: bool) -> float:
    v = _number(text, float)
    if not math.isfinite(v) or (v <= lo if strict else v < lo):
        raise argparse.ArgumentTypeError(f"expected a finite number {'>' if strict else '>='} {lo:g}, got {text!r}")
    return v


def _int(text: str, lo: int, hi: int | None = None) -> int:
    v = _number(text, int)
    if v < lo or (hi is not None and v > hi):
        raise argparse.ArgumentTypeError(f"expected an integer {'>= ' + str(lo) if hi is None else f'{lo}-{hi}'}, "
                                         f"got {text!r}")
    return v


def positive_float(text: str) -> float:
    """A finite number > 0 (durations, horizons)."""
    return _float(text, 0.0, strict=True)


def nonneg_float(text: str) -> float:
    """A finite number >= 0."""
    return _float(text, 0.0, strict=False)


def positive_int(text: str) -> int:
    """An integer >= 1 (counts, sizes)."""
    return _int(text, 1)


def nonneg_int(text: str) -> int:
    """An integer >= 0 (0 often meaning 'off' or 'never')."""
    return _int(text, 0)


def seed(text: str) -> int:
    """A random seed: an integer 0 .. 2**32 - 1."""
    return _int(text, 0, SEED_MAX)


def port(text: str) -> int:
    """A TCP port 0-65535 (0: any free port)."""
    return _int(text, 0, 65535)


def resolution(text: str, example: str = "160x120") -> tuple[int, int]:
    """``WxH`` (e.g. ``160x120``) -> (width, height); a ValueError naming ``--resolution`` otherwise."""
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise ValueError(f"--resolution: expected WxH like {example}, got {text!r}") from None
    return w, h


def add_params_argument(p: argparse.ArgumentParser) -> None:
    """``--params P.toml``: PlannerParams overrides."""
    p.add_argument("--params", type=Path, default=None, help="PlannerParams overrides (TOML)")


def add_live_arguments(p: argparse.ArgumentParser) -> None:
    """``--live``, ``--live-host``, ``--live-port`` (``ariojax robot`` and ``ariojax run``)."""
    p.add_argument("--live", action="store_true",
                   help="serve the session's channels on Foxglove's WebSocket protocol while it runs "
                        "(open ws://HOST:PORT in Foxglove; docs/robot.md)")
    p.add_argument("--live-host", default="127.0.0.1", metavar="HOST",
                   help="address the --live server binds (default 127.0.0.1: this machine only)")
    p.add_argument("--live-port", type=port, default=8765, metavar="PORT", help="--live port (default 8765; 0: any "
                                                                               "free port)")
