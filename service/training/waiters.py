"""Requests waiting for a training job to finish (`POST …/models?wait=true`), woken when it
does instead of polling the database.

A worker that finishes a job tells its process's `JobWaiters` at once (the in-process
worker); on PostgreSQL the finish also sends a `JobFinished` notice
(`service.serving.notify`), which every API process's listener passes here, so a job
trained by a `drift worker` elsewhere wakes the request too. Where neither can reach a
waiter (a job claimed by another process on SQLite), the waiter reads the job again every
`recheck_s`: a bound on the delay, not the way it is told.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager


class JobWaiters:
    """Thread-safe: one event per job that somebody waits for."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._events: dict[str, tuple[threading.Event, int]] = {}

    @contextmanager
    def watching(self, job_id: str) -> Iterator[threading.Event]:
        """An event set when `job_id` finishes, for the duration of the block (check the
        job after entering it: a job that finished before is not announced again)."""
        with self._lock:
            event, count = self._events.get(job_id, (threading.Event(), 0))
            self._events[job_id] = (event, count + 1)
        try:
            yield event
        finally:
            with self._lock:
                event, count = self._events[job_id]
                if count == 1:
                    del self._events[job_id]
                else:
                    self._events[job_id] = (event, count - 1)

    def finished(self, job_id: str) -> None:
        """`job_id` has finished (succeeded or failed): wake whoever waits for it."""
        with self._lock:
            found = self._events.get(job_id)
        if found is not None:
            found[0].set()

    @property
    def waiting(self) -> int:
        """Jobs somebody waits for (for tests and metrics)."""
        with self._lock:
            return len(self._events)
