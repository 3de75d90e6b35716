"""Timing shared by the benchmark scripts."""

from __future__ import annotations

import statistics
import time


def best_of(repeats: int, fn, *args) -> float:
    """The shortest wall time (seconds) of ``repeats`` calls of ``fn(*args)``: the least disturbed by other jobs."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn(*args)
        times.append(time.perf_counter() - start)
    return min(times)


def median_s(fn, *args, repeats: int, warmup: int = 2) -> float:
    """The median wall time (seconds) of ``repeats`` calls of a JAX function, each waited for
    (``block_until_ready``), after ``warmup`` calls (the first compiles)."""
    import jax  # here, not at the top: the numpy-only benchmarks (io, geodesic) share this module

    for _ in range(warmup):
        jax.block_until_ready(fn(*args))
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - start)
    return statistics.median(times)
