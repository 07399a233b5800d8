"""What a stream uses of its process: settings, the model cache (models, active versions,
revoked keys), the registry of open streams, the metrics, the per-key rate limiter and the
database. One `StreamServices` per app, shared by every port that answers streams, so a
stream is served alike on each: one cache, one count of streams, one budget per key."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from service.platform.db import SessionFactory
    from service.platform.metrics import Metrics
    from service.platform.ratelimit import RateLimiter
    from service.platform.settings import Settings
    from service.serving.cache import ModelCache
    from service.streaming.registry import StreamRegistry


@dataclass(frozen=True)
class StreamServices:
    """The process's parts a stream uses (see the module docstring)."""

    settings: Settings
    cache: ModelCache
    registry: StreamRegistry
    session_factory: SessionFactory
    metrics: Metrics | None = None
    rate_limiter: RateLimiter | None = None

    @classmethod
    def of(cls, state: Any) -> StreamServices:
        """The services of an app's state (after its lifespan started the cache)."""
        return cls(
            settings=state.settings,
            cache=state.model_cache,
            registry=state.streams,
            session_factory=state.session_factory,
            metrics=getattr(state, "metrics", None),
            rate_limiter=getattr(state, "rate_limiter", None),
        )

    @property
    def max_frame_bytes(self) -> int:
        return int(self.settings.max_ws_frame_bytes)
