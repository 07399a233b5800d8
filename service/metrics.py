"""Prometheus metrics, on a per-app registry kept on `app.state.metrics`."""

from __future__ import annotations

from dataclasses import dataclass

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, generate_latest
from prometheus_client.exposition import CONTENT_TYPE_LATEST

__all__ = ["CONTENT_TYPE_LATEST", "Metrics", "make_metrics"]


@dataclass
class Metrics:
    """The service's metrics (S2 increments the stream, compensation and job ones)."""

    registry: CollectorRegistry
    requests: Counter
    request_seconds: Histogram
    stream_frames: Counter
    stream_samples: Counter
    streams_open: Gauge
    compensation_seconds: Histogram
    jobs: Counter
    runs_ingested: Counter
    samples_ingested: Counter

    def render(self) -> bytes:
        """The Prometheus text exposition of every metric."""
        return generate_latest(self.registry)


def make_metrics() -> Metrics:
    """A fresh set of metrics on its own registry (one per app, so tests do not collide)."""
    r = CollectorRegistry(auto_describe=True)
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
        stream_frames=Counter("drift_stream_frames", "WebSocket data frames answered", registry=r),
        stream_samples=Counter(
            "drift_stream_samples", "samples compensated over WebSockets", registry=r
        ),
        streams_open=Gauge("drift_streams_open", "open compensation streams", registry=r),
        compensation_seconds=Histogram(
            "drift_compensation_seconds",
            "time to compensate one request or frame",
            buckets=(1e-4, 2.5e-4, 5e-4, 1e-3, 2.5e-3, 5e-3, 0.01, 0.025, 0.05, 0.1, 0.25, 1, 5),
            registry=r,
        ),
        jobs=Counter(
            "drift_training_jobs", "training jobs by status reached", ["status"], registry=r
        ),
        runs_ingested=Counter("drift_runs_ingested", "runs stored", registry=r),
        samples_ingested=Counter("drift_samples_ingested", "samples stored", registry=r),
    )
