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


BAD_NUMBERS = [
    (["sweep", "gap", "--horizon", "nan"], "--horizon"), (["sweep", "gap", "--horizon", "0"], "--horizon"),
    (["sweep", "gap", "--horizon", "inf"], "--horizon"), (["sweep", "gap", "--n", "0"], "--n"),
    (["sweep", "gap", "--chunk", "-3"], "--chunk"), (["sweep", "gap", "--seed", "-1"], "--seed"),
    (["sweep", "gap", "--seed", str(2**32)], "--seed"), (["sweep", "gap", "--max-geom-pairs", "-1"], "--max-geom-pairs"),
    (["sweep", "gap", "--max-contact-points", "x"], "--max-contact-points"),
    (["demo", "--horizon", "nan"], "--horizon"), (["demo", "--n", "-4"], "--n"),
    (["tune", "gap", "--horizon", "nan"], "--horizon"), (["tune", "gap", "--trials", "0"], "--trials"),
    (["tune", "gap", "--batch", "0"], "--batch"), (["tune", "gap", "--n", "1.5"], "--n"),
    (["run", "s.toml", "--horizon", "-1"], "--horizon"), (["run", "s.toml", "--width", "0"], "--width"),
    (["robot", "--duration", "nan"], "--duration"), (["robot", "--duration", "0"], "--duration"),
    (["robot", "--duration", "-inf"], "--duration"), (["robot", "--stop-after-grasp", "nan"], "--stop-after-grasp"),
    (["robot", "--color-every", "-1"], "--color-every"), (["robot", "--width", "0"], "--width"),
    (["robot", "--pext-port", "99999"], "--pext-port"), (["robot", "--pext-port", "-1"], "--pext-port"),
    (["robot", "--seed", "-2"], "--seed"),
]


def test_every_numeric_option_is_checked_before_anything_is_made(tmp_path, monkeypatch, capsys):
    """A bad number is refused at parse time, exit 2, naming the option; the output directory is not made."""
    import pytest

    from ariojax import cli
    monkeypatch.setattr(cli, "_setup_jax", lambda: None)   # the test session keeps its JAX set-up
    for argv, option in BAD_NUMBERS:
        out = tmp_path / "out"
        extra = {"sweep": ["--out", str(out)], "demo": ["--out", str(out)], "tune": ["--out", str(out)],
                 "run": ["--out", str(out)], "robot": ["--log", str(out)]}[argv[0]]
        with pytest.raises(SystemExit) as e:
            cli.main(argv + extra)
        assert e.value.code == 2, argv
        err = capsys.readouterr().err
        assert f"argument {option}" in err and "expected" in err, (argv, err)
        assert not out.exists(), argv
    assert cli.build_parser().parse_args(["robot", "--duration", "2.5", "--pext-port", "0"]).duration == 2.5


def test_version_is_the_installed_package_version(capsys):
    """``ariojax --version`` prints the package's version (importlib.metadata) and exits 0, before any
    subcommand is needed."""
    from importlib import metadata

    import pytest

    from ariojax import cli
    with pytest.raises(SystemExit) as e:
        cli.build_parser().parse_args(["--version"])
    assert e.value.code == 0
    assert capsys.readouterr().out.strip() == f"ariojax {metadata.version('ariojax')}"
    assert cli.version() == metadata.version("ariojax")


def test_python_dash_m_runs_the_command():
    """``python -m ariojax.cli`` is the ``ariojax`` command (the benchmark scripts call it that way)."""
    from importlib import metadata
    out = subprocess.run([sys.executable, "-m", "ariojax.cli", "--version"], capture_output=True, text=True,
                         env=dict(os.environ, JAX_PLATFORMS="cpu"), timeout=300, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == f"ariojax {metadata.version('ariojax')}"
