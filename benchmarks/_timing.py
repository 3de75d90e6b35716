"""Timing shared by the benchmark scripts."""

from __future__ import annotations

import time


def best_of(repeats: int, fn, *args) -> float:
    """The shortest wall time (seconds) of ``repeats`` calls of ``fn(*args)``: the least disturbed by other jobs."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn(*args)
        times.append(time.perf_counter() - start)
    return min(times)
