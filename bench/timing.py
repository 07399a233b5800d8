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


def min_interleaved(a: Callable[[], float], b: Callable[[], float], rounds: int = 5):
    """(the least of `rounds` calls of a, and of b), the calls alternating: a slow spell of
    the machine falls on both alike."""
    best_a = best_b = float("inf")
    for _ in range(rounds):
        best_a = min(best_a, a())
        best_b = min(best_b, b())
    return best_a, best_b
