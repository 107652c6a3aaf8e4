"""docs/api.md runs as written: every python block is named and executed by a test (the plan_step loop
here; the sweep and its Parquet in tests/test_sweep.py, the search in tests/test_tune.py, beside the
compiled rollouts they reuse); importing ariojax prints nothing (MJX's optional-backend note)."""

import subprocess
import sys
import textwrap

import numpy as np

import docblocks


def test_every_example_is_named_and_has_a_test():
    names = set(docblocks.blocks())
    assert names == set(docblocks.RUNNERS), names ^ set(docblocks.RUNNERS)
    root = docblocks.API_DOC.parents[1]
    for name, where in docblocks.RUNNERS.items():          # the named test file runs it
        assert f'"{name}"' in (root / where).read_text(), (name, where)


def test_plan_step_in_your_own_loop(tmp_path, capsys):
    ns = docblocks.run(["plan_step"], tmp_path)
    out = capsys.readouterr().out.splitlines()
    assert len(out) == 4 and out[0].split()[0] in {"SEARCH", "APPROACH", "ESCAPE", "GRASP_APPROACH", "GRASPED"}
    assert ns["step"].jitted._cache_size() == 1              # compiled once for the whole loop
    assert np.any(ns["q"] != np.asarray(ns["robot"].q_home, np.float32))   # the commands moved the joints


def test_importing_ariojax_prints_nothing():
    """In a fresh interpreter, importing the package's modules (MJX among them) writes nothing to stdout
    or stderr; where Warp is not installed, MJX's note went to the ``ariojax`` logger instead (so it was
    there to print, and the import hook is what kept it off the console)."""
    code = textwrap.dedent("""
        import importlib.util, io, logging
        buf = io.StringIO()
        log = logging.getLogger("ariojax")
        log.addHandler(logging.StreamHandler(buf))
        log.setLevel(logging.DEBUG)
        import ariojax.scenario, ariojax.sim.rollout, ariojax.sweep, ariojax.viz, ariojax.hw.loop
        assert importlib.util.find_spec("warp") is not None or "Failed to import warp" in buf.getvalue(), buf.getvalue()
    """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert r.stdout == "" and r.stderr == "", (r.stdout, r.stderr)
