"""Prometheus metrics, on a per-app registry kept on `app.state.metrics`."""

from __future__ import annotations

import bisect
import gc
import threading
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, generate_latest
from prometheus_client.core import CounterMetricFamily, HistogramMetricFamily
from prometheus_client.exposition import CONTENT_TYPE_LATEST

__all__ = [
    "CONTENT_TYPE_LATEST",
    "CompensationStats",
    "FrameTally",
    "GcPauses",
    "Metrics",
    "gc_pauses",
    "make_metrics",
]

#: Upper bounds (s) of the garbage-collection pause histogram.
GC_BUCKETS = (1e-3, 5e-3, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1, 2.5)
#: Upper bounds (s) of the compensation-time histogram.
COMPENSATION_BUCKETS = (1e-4, 2.5e-4, 5e-4, 1e-3, 2.5e-3, 5e-3, 0.01, 0.025, 0.05, 0.1, 0.25, 1, 5)


class FrameTally:
    """One stream's frames not yet added to the process's CompensationStats: plain
    counters, no lock, so counting a frame costs a fraction of a microsecond (a
    prometheus_client counter or histogram takes a lock on every call)."""

    __slots__ = ("frames", "samples", "seconds", "buckets", "_bounds")

    def __init__(self, bounds: Sequence[float] = COMPENSATION_BUCKETS) -> None:
        self._bounds = tuple(bounds)
        self.frames = self.samples = 0
        self.seconds = 0.0
        self.buckets = [0] * (len(self._bounds) + 1)  # the last one: above every bound

    def count(self, samples: int, seconds: float) -> None:
        """One frame of `samples` samples, compensated in `seconds`."""
        self.frames += 1
        self.samples += samples
        self.seconds += seconds
        self.buckets[bisect.bisect_left(self._bounds, seconds)] += 1


class CompensationStats:
    """`drift_compensation_seconds` (requests and stream frames) and the stream frame
    and sample counters, as one Prometheus collector. Requests are observed one by one;
    streams add their FrameTally in batches (`add`), about once a second and at close."""

    def __init__(self, buckets: Sequence[float] = COMPENSATION_BUCKETS) -> None:
        self.bounds = tuple(buckets)
        self._lock = threading.Lock()
        self._total = FrameTally(self.bounds)  # frames and samples: streams only
        self._requests = FrameTally(self.bounds)

    def observe(self, seconds: float) -> None:
        """One compensation request that took `seconds`."""
        with self._lock:
            self._requests.count(0, seconds)

    def add(self, tally: FrameTally) -> None:
        """Add a stream's tally and reset it."""
        if not tally.frames:
            return
        with self._lock:
            total = self._total
            total.frames += tally.frames
            total.samples += tally.samples
            total.seconds += tally.seconds
            for i, c in enumerate(tally.buckets):
                total.buckets[i] += c
        tally.frames = tally.samples = 0
        tally.seconds = 0.0
        tally.buckets = [0] * len(tally.buckets)

    def collect(self) -> Iterator:
        with self._lock:
            frames, samples = self._total.frames, self._total.samples
            pairs = zip(self._total.buckets, self._requests.buckets, strict=True)
            buckets = [a + b for a, b in pairs]
            seconds = self._total.seconds + self._requests.seconds
        yield CounterMetricFamily("drift_stream_frames", "WebSocket data frames answered", frames)
        yield CounterMetricFamily(
            "drift_stream_samples", "samples compensated over WebSockets", samples
        )
        yield HistogramMetricFamily(
            "drift_compensation_seconds",
            "time to compensate one request or frame",
            buckets=_cumulative(self.bounds, buckets),
            sum_value=seconds,
        )


class GcPauses:
    """`drift_gc_pause_seconds`: how long the cyclic garbage collector stopped this
    process, by generation. A full collection visits every tracked object, so with a
    thousand open streams it can stall every stream for tens of milliseconds; this is
    how an operator sees it. One instance per process (`gc_pauses()`), hooked into
    `gc.callbacks`; each app's registry collects from it."""

    def __init__(self, buckets: Sequence[float] = GC_BUCKETS) -> None:
        self.bounds = tuple(buckets)
        # A FrameTally is a plain histogram tally (its sample count stays 0 here).
        self._tallies = [FrameTally(self.bounds) for _ in range(3)]
        self._started = 0.0

    def callback(self, phase: str, info: dict) -> None:
        """The gc.callbacks hook: time from "start" to "stop" of each collection.

        No lock: a collection can start at any allocation, including one made while
        such a lock is held, and the hook would then wait on it forever. Collections
        never overlap, and a scrape that races one simply sees it or not."""
        if phase == "start":
            self._started = time.perf_counter()
            return
        self._tallies[info["generation"]].count(0, time.perf_counter() - self._started)

    def collect(self) -> Iterator:
        family = HistogramMetricFamily(
            "drift_gc_pause_seconds",
            "pauses of the cyclic garbage collector, by generation (2: full)",
            labels=["generation"],
        )
        snapshot = [(list(t.buckets), t.seconds) for t in self._tallies]
        for generation, (buckets, seconds) in enumerate(snapshot):
            family.add_metric([str(generation)], _cumulative(self.bounds, buckets), seconds)
        yield family


_gc_pauses: GcPauses | None = None
_gc_lock = threading.Lock()


def gc_pauses() -> GcPauses:
    """The process's GcPauses, hooked into gc.callbacks on first use."""
    global _gc_pauses
    with _gc_lock:
        if _gc_pauses is None:
            _gc_pauses = GcPauses()
            gc.callbacks.append(_gc_pauses.callback)
        return _gc_pauses


def _cumulative(bounds: Sequence[float], buckets: Sequence[int]) -> list[tuple[str, int]]:
    """(le, cumulative count) pairs of a histogram from its per-bucket counts (the last
    bucket: above every bound)."""
    out, running = [], 0
    for bound, c in zip([*(str(float(b)) for b in bounds), "+Inf"], buckets, strict=True):
        running += c
        out.append((bound, running))
    return out


@dataclass
class Metrics:
    """The service's metrics (S2 increments the stream, compensation and job ones)."""

    registry: CollectorRegistry
    requests: Counter
    request_seconds: Histogram
    streams_open: Gauge
    compensation: CompensationStats
    jobs: Counter
    runs_ingested: Counter
    samples_ingested: Counter

    def render(self) -> bytes:
        """The Prometheus text exposition of every metric."""
        return generate_latest(self.registry)


def make_metrics() -> Metrics:
    """A fresh set of metrics on its own registry (one per app, so tests do not collide)."""
    r = CollectorRegistry(auto_describe=True)
    compensation = CompensationStats()
    r.register(compensation)
    r.register(gc_pauses())
    return Metrics(
        registry=r,
        requests=Counter(
            "drift_http_requests",
            "HTTP requests by method, route template and status",
            ["method", "route", "status"],
            registry=r,
        ),
        request_seconds=Histogram(
            "drift_http_request_duration_seconds",
            "HTTP request duration by route template",
            ["route"],
            registry=r,
        ),
        streams_open=Gauge("drift_streams_open", "open compensation streams", registry=r),
        compensation=compensation,
        jobs=Counter(
            "drift_training_jobs", "training jobs by status reached", ["status"], registry=r
        ),
        runs_ingested=Counter("drift_runs_ingested", "runs stored", registry=r),
        samples_ingested=Counter("drift_samples_ingested", "samples stored", registry=r),
    )
