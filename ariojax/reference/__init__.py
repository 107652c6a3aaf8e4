"""Plain vectorised NumPy implementations of the planner's equations (float64).

Written from the paper and DESIGN.md section 3, independently of the JAX code: they are the test
oracles and the speed baseline of ``benchmarks/``. No per-pixel Python loops, no JAX.
"""
