"""The package's import rules (docs/architecture.md, "Data flow and dependencies"), in fresh interpreters:
the planner imports neither the simulator, the robot side, MuJoCo nor OpenCV; no module of the core
(everything but ``ariojax.cli`` and ``ariojax.hw``) imports the robot side."""

import os
import pkgutil
import subprocess
import sys
from pathlib import Path

import ariojax

ROOT = Path(__file__).resolve().parents[1]
PKG = Path(ariojax.__file__).parent


def _loaded_after(modules: list[str], prefixes: tuple[str, ...]) -> list[str]:
    code = ("import importlib, sys\n"
            f"for m in {modules!r}: importlib.import_module(m)\n"
            f"print('\\n'.join(sorted(m for m in sys.modules if m.startswith({prefixes!r}))))\n")
    env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONPATH=str(ROOT))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=ROOT, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    return [line for line in out.stdout.splitlines() if line]


def _modules(package: str) -> list[str]:
    path = PKG.joinpath(*package.split(".")[1:])
    return [f"{package}.{m.name}" for m in pkgutil.iter_modules([str(path)])]


def test_the_planner_imports_no_simulator_robot_side_mujoco_or_opencv():
    assert _loaded_after(_modules("ariojax.planner"), ("ariojax.sim", "ariojax.hw", "mujoco", "cv2")) == []


def test_the_core_never_imports_the_robot_side():
    core = [f"ariojax.{m.name}" for m in pkgutil.iter_modules([str(PKG)]) if m.name not in ("cli", "hw")]
    core += [m for p in ("ariojax.planner", "ariojax.reference", "ariojax.sim") for m in _modules(p)]
    assert "ariojax.sim.mujoco_c" in core and "ariojax.sim.step" in core
    assert _loaded_after(core, ("ariojax.hw",)) == []
