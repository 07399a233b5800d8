"""The open streams of this process, in total and per API key."""

from __future__ import annotations

import threading
from collections import Counter


class StreamRegistry:
    """Open streams of this process, in total and per API key (thread-safe)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.total = 0
        self.per_key: Counter[str] = Counter()

    def try_open(self, key: str, max_total: int, max_per_key: int) -> bool:
        with self._lock:
            if self.total >= max_total or self.per_key[key] >= max_per_key:
                return False
            self.total += 1
            self.per_key[key] += 1
            return True

    def close(self, key: str) -> None:
        with self._lock:
            self.total -= 1
            self.per_key[key] -= 1
            if self.per_key[key] <= 0:
                del self.per_key[key]
