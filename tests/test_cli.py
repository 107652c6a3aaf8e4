"""The ``ariojax`` command as a user starts it: a fresh process, the help of every subcommand."""

import os
import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
COMMANDS = ("sweep", "demo", "run", "tune", "robot")


def test_help_is_clean():
    """Every subcommand's help works and carries no import noise: MJX prints 'Failed to import warp' when
    the optional MuJoCo Warp backend is missing, and the CLI swallows it before any parser imports MJX.
    One fresh process (the notice comes only with the first import of MJX) asks for each help in turn."""
    script = textwrap.dedent(f"""
        import contextlib, io, sys
        from ariojax.cli import main
        for cmd in {COMMANDS!r}:
            buf = io.StringIO()
            with contextlib.redirect_stdout(buf):
                try:
                    main([cmd, "--help"])
                except SystemExit as e:
                    assert e.code == 0, (cmd, e.code)
            assert buf.getvalue().startswith("usage: ariojax " + cmd), buf.getvalue()[:200]
        print("helps ok")
    """)
    env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONPATH=str(ROOT))
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env, timeout=300,
                         cwd=ROOT)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == "helps ok", out.stdout[-2000:]
    assert "Failed to import" not in out.stderr
