"""The axes of one fit on threads, their results taken in order.

Each axis's `models.selection.AxisEngine` (denoising, σ searches) is independent of the
others'. On long runs most of it is numpy and FFT work that runs without the GIL, so two
axes on two threads finish sooner than one after the other (`python -m bench.parallel_axes`).
On short runs it is many small array operations, each holding the GIL, and two threads
only contend for it: those fits run one axis after the other (`threads_for`). The
caller still takes the engines in axis order, so whatever it does with them (fitting,
evaluating, writing the results) happens in the same order as without threads.
"""

from __future__ import annotations

import itertools
import os
import threading
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from typing import TypeVar

__all__ = [
    "MAX_PARALLEL_SAMPLES",
    "MIN_PARALLEL_SAMPLES",
    "THREADS",
    "AxisProgress",
    "in_order",
    "threads_for",
]

T = TypeVar("T")
Item = TypeVar("Item")

#: Threads for the axes of one fit: one per core (and at most one per axis).
THREADS = max(1, os.cpu_count() or 1)
#: Below this many samples (every run of a fit together) the axes are built one at a time:
#: two threads made such fits slower, ×1.24 at 5 runs × 2,000 samples and ×1.18 at
#: 5 × 10,000, and faster in every case measured from 86,400 on (×0.78 for one 86,400-sample
#: run, ×0.83 at 3 × 30,000, ×0.87 at 5 × 20,000), measured in process on two cores.
MIN_PARALLEL_SAMPLES = 80_000
#: Above this many samples (every run of a fit together) the axes are built one at a
#: time: an engine peaks at about 80 bytes a sample (490 MB for 6 runs of a million), and
#: two at once would add as much again to a large job's memory.
MAX_PARALLEL_SAMPLES = 2_000_000


def threads_for(n_samples: int) -> int:
    """Threads for the axes of a fit of `n_samples` samples: `THREADS` from
    `MIN_PARALLEL_SAMPLES` to `MAX_PARALLEL_SAMPLES`, else 1."""
    return THREADS if MIN_PARALLEL_SAMPLES <= n_samples <= MAX_PARALLEL_SAMPLES else 1


def in_order(
    work: Callable[[int, Item], T], items: Sequence[Item], threads: int | None = None
) -> Iterator[T]:
    """work(i, item) for every item, up to `threads` (default `THREADS`) at once, yielded
    in item order.

    At most `threads` results exist at a time, counting the one the caller holds: the
    next item starts when the caller comes back for another result (an engine of a
    million-sample run weighs a few hundred MB). The first exception raised by `work` is
    raised here, in order, and the items not yet started are not started.
    """
    threads = THREADS if threads is None else threads
    if threads <= 1 or len(items) <= 1:
        for i, item in enumerate(items):
            yield work(i, item)
        return
    with ThreadPoolExecutor(max_workers=min(threads, len(items))) as pool:
        queue = iter(enumerate(items))
        pending: deque[Future] = deque(
            pool.submit(work, i, x) for i, x in itertools.islice(queue, threads)
        )
        try:
            while pending:
                result = pending.popleft().result()
                yield result
                del result
                for i, x in itertools.islice(queue, 1):
                    pending.append(pool.submit(work, i, x))
        finally:
            for future in pending:
                future.cancel()


class AxisProgress:
    """A fit's progress from several axes at once: the mean of each axis's fraction, with
    the stage of the axis that reported last, passed on one call at a time."""

    def __init__(self, progress: Callable[[str, float], None] | None, axes: Sequence[str]):
        self._progress = progress
        self._axes = list(axes)
        self._fractions = [0.0] * len(self._axes)
        self._lock = threading.Lock()

    def of(self, i: int) -> Callable[[str, float], None]:
        """The progress callback of axis number `i` (a fraction of that axis's work)."""

        def report(stage: str, fraction: float) -> None:
            if self._progress is None:
                return
            with self._lock:
                self._fractions[i] = fraction
                overall = sum(self._fractions) / len(self._fractions)
                self._progress(f"{stage} [{self._axes[i]}]", overall)

        return report
