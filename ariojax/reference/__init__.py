"""Plain vectorised NumPy implementations of the planner's equations (float64).

Written from the paper, DESIGN.md section 3 and the docstrings of ``ariojax.planner``, independently of
the JAX code (only its types and enums are shared): they are the test oracles and the speed baseline of
``benchmarks/``. Plain Python control flow, NumPy / OpenCV; no per-pixel Python loops, no JAX.
"""
