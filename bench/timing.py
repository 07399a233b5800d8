"""Timing helpers shared by the benchmarks."""

from __future__ import annotations

import time
from collections.abc import Callable


def best_of_s(work: Callable[[], object], passes: int = 3) -> float:
    """Best of `passes` runs of `work()`, in seconds (the least disturbed by the machine)."""
    best = float("inf")
    for _ in range(passes):
        started = time.perf_counter()
        work()
        best = min(best, time.perf_counter() - started)
    return best
