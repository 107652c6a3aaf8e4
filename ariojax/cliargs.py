"""Numeric option types and exit codes of the ``ariojax`` command.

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
