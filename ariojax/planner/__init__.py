"""The reactive grasping planner (Secs. III-IV of the paper): pure JAX functions over depth arrays.

Entry points: :func:`plan_step` (one planner step per frame) and :func:`init_state`, from
:mod:`ariojax.planner.step`; the contract types from :mod:`ariojax.planner.types`. ``plan_step`` and
``init_state`` are imported on first access, so importing one planner submodule (e.g.
``ariojax.planner.types``) does not import the whole planner.
"""

from ariojax.planner.types import (NO_OBSTACLE_DIST, AttractiveState, Command, EscapeAction, Mode, Observation,
                                   PivotState, PlannerState, StepInfo, TargetObs, empty_target, make_observation)

__all__ = ["plan_step", "init_state", "AttractiveState", "Command", "EscapeAction", "Mode", "NO_OBSTACLE_DIST",
           "Observation", "PivotState", "PlannerState", "StepInfo", "TargetObs", "empty_target", "make_observation"]


def __getattr__(name):
    """Lazy access to ``plan_step`` / ``init_state`` (PEP 562)."""
    if name in ("plan_step", "init_state"):
        from ariojax.planner import step
        return getattr(step, name)
    raise AttributeError(f"module 'ariojax.planner' has no attribute {name!r}")
