"""The ``ariojax`` command as a user starts it: a fresh process, the help of every subcommand."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("command", ["sweep", "demo", "run", "tune", "robot"])
def test_help_is_clean(command):
    """Help works and carries no import noise (MJX prints 'Failed to import warp' when the optional
    MuJoCo Warp backend is missing; the CLI swallows it before any parser imports MJX)."""
    env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONPATH=str(ROOT))
    out = subprocess.run([sys.executable, "-m", "ariojax.cli", command, "--help"], capture_output=True, text=True,
                         env=env, timeout=300, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-2000:]
    assert f"usage: ariojax {command}" in out.stdout
    assert "Failed to import" not in out.stdout + out.stderr
