"""Timing helper of the benchmarks."""
from __future__ import annotations

import time


def best_time(fn, repeats: int = 3) -> float:
    """The shortest of ``repeats`` wall-clock times of ``fn()`` in seconds, after one warm-up call."""
    fn()
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best
