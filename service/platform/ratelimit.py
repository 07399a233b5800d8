"""Per-key request rate limit: an in-process token bucket per API key (429 + Retry-After).

`settings.rate_limit_per_min` tokens are added per minute, up to `rate_limit_burst` (0 means
the per-minute figure); every authenticated HTTP request takes one, and so does every
stream start (after its key is authenticated), from the same bucket: one budget per key,
whatever the key spends it on, so a fleet reconnecting at once is held to the same rate as
a client polling, and no second knob is needed. Frames of an open stream take none (open
streams are bounded by `max_streams_per_key`). A refused start gets an error message with
status 429 and `retry_after_s`, then close code 1013. The buckets live in the process:
with several replicas each enforces the limit on its own share of the traffic.
"""

from __future__ import annotations

import math
import threading
import time
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from service.platform.auth import Principal


def limit_key(principal: Principal) -> str:
    """The bucket of a principal: its stored key's id, or the admin token's name."""
    return f"id:{principal.key_id}" if principal.key_id is not None else principal.name


class RateLimiter:
    """Token buckets keyed by API key id (thread-safe)."""

    def __init__(self, per_min: float, burst: int = 0, max_keys: int = 100_000) -> None:
        self.rate = float(per_min) / 60.0  # tokens per second
        self.capacity = float(burst if burst > 0 else max(per_min, 1.0))
        self.max_keys = max_keys
        self._buckets: dict[str, tuple[float, float]] = {}  # key -> (tokens, updated)
        self._lock = threading.Lock()

    @property
    def enabled(self) -> bool:
        return self.rate > 0

    def take(self, key: str) -> float:
        """0.0 when a request of `key` may go ahead (one token taken), else the seconds until
        the next token."""
        if not self.enabled:
            return 0.0
        now = time.monotonic()
        with self._lock:
            tokens, updated = self._buckets.get(key, (self.capacity, now))
            tokens = min(self.capacity, tokens + (now - updated) * self.rate)
            if tokens >= 1.0:
                self._buckets[key] = (tokens - 1.0, now)
                return 0.0
            self._buckets[key] = (tokens, now)
            if len(self._buckets) > self.max_keys:  # forget the fullest buckets' owners
                self._buckets = {k: v for k, v in self._buckets.items() if v[0] < self.capacity}
            return (1.0 - tokens) / self.rate

    def refuse(self, principal: Principal) -> int | None:
        """Whole seconds `principal` must wait before its next request or stream start, or
        None when it may go ahead (a token taken; always, with the limit off)."""
        if not self.enabled:
            return None
        wait_s = self.take(limit_key(principal))
        return self.retry_after_s(wait_s) if wait_s > 0 else None

    def detail(self) -> str:
        """What a refusal says of the limit."""
        return f"rate limit of {self.rate * 60:g} requests per minute for this key reached"

    @staticmethod
    def retry_after_s(wait_s: float) -> int:
        """Whole seconds to wait, at least 1 (rounded up: retrying then finds a token)."""
        return max(1, math.ceil(wait_s))
