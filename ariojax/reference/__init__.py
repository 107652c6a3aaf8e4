"""Plain vectorised NumPy implementations of the planner's equations (float64).

They follow the paper, the readings in docs/architecture.md ("Reading the paper") and the docstrings
of ``ariojax.planner``, independently of the JAX code (shared with it: only the parameters, the
planner's types and enums, and the NumPy helpers of ``ariojax.npmath``): they are the test oracles and
the speed baseline of ``benchmarks/``. Plain Python control flow, NumPy / OpenCV; no per-pixel Python loops, no JAX.
"""
