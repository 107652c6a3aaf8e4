"""ariojax: a reactive grasping planner for a wheeled mobile manipulator, in JAX.

After Wu, Lin, Wang, Fu, "Grasping the Object with Collision Avoidance of Wheeled Mobile
Manipulator in Dynamic Environments". See ``ariojax.planner.step.plan_step``; using it from Python:
docs/api.md.

Importing ariojax installs an import hook for MJX's optional Warp backend (``mujoco.mjx.warp``): when
Warp is not installed, MJX prints "Failed to import warp" to stdout as it is imported; the hook runs
that module's import with those lines sent to the ``ariojax`` logger (debug level) instead of the
console. Everything else the module prints is passed on.
"""

from __future__ import annotations

import contextlib
import importlib.abc
import importlib.machinery
import io
import logging
import sys

__version__ = "0.1.0"

_QUIET_MODULE = "mujoco.mjx.warp"
_QUIET_PREFIXES = ("Failed to import warp", "Failed to import mujoco_warp")


class _QuietLoader(importlib.abc.Loader):
    """Runs the wrapped loader with stdout captured; the optional-backend lines go to the log."""

    def __init__(self, loader):
        self._loader = loader

    def create_module(self, spec):
        return self._loader.create_module(spec)

    def exec_module(self, module):
        buf = io.StringIO()
        try:
            with contextlib.redirect_stdout(buf):
                self._loader.exec_module(module)
        finally:
            for line in buf.getvalue().splitlines():
                if line.startswith(_QUIET_PREFIXES):
                    logging.getLogger("ariojax").debug("mjx: %s", line)
                else:
                    print(line)


class _QuietFinder(importlib.abc.MetaPathFinder):
    """Finds ``mujoco.mjx.warp`` through the other finders and wraps its loader in :class:`_QuietLoader`."""

    def find_spec(self, name, path=None, target=None):
        if name != _QUIET_MODULE:
            return None
        spec = importlib.machinery.PathFinder.find_spec(name, path, target)
        if spec is not None and spec.loader is not None:
            spec.loader = _QuietLoader(spec.loader)
        return spec


if _QUIET_MODULE not in sys.modules and not any(isinstance(f, _QuietFinder) for f in sys.meta_path):
    sys.meta_path.insert(0, _QuietFinder())
