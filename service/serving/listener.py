"""The change listener of an API process (PostgreSQL): LISTEN on `service.serving.notify.CHANNEL`
over a dedicated connection and update the model cache as notices arrive.

One asyncio task per process (started and stopped with the cache's poller, in
`service.background`), on its own psycopg `AsyncConnection` in autocommit mode: not from
the engine's pool, since it stays open for the life of the process and must never be
handed to a request. While it is connected the cache polls only as a fallback
(`ModelCache.set_listening`). When the connection fails it logs a warning, tells the cache
(which polls at its normal pace again) and reconnects with a growing back-off; each
(re)connection makes the cache refresh once, because notices sent while nobody listened
are lost. TCP keepalives make a silently dead connection (a cut network, no reset) fail
within about half a minute instead of waiting forever.
"""

from __future__ import annotations

import asyncio
import logging
import math
from typing import Any

import psycopg
from sqlalchemy import Engine

from service.serving.cache import ModelCache, cancel_task
from service.serving.notify import CHANNEL, Activation, JobFinished, Revocation, decode
from service.training.waiters import JobWaiters

log = logging.getLogger(__name__)

#: Seconds before the first reconnection; doubled after each failure up to the maximum.
BACKOFF_S = 0.5
BACKOFF_MAX_S = 10.0
#: TCP keepalive of the listening connection: idle seconds, interval, probes.
KEEPALIVE = {
    "keepalives": 1,
    "keepalives_idle": 10,
    "keepalives_interval": 5,
    "keepalives_count": 3,
}


def connect_params(engine: Engine, connect_timeout_s: float) -> dict[str, Any]:
    """psycopg connection keywords for the engine's database (the same host, user,
    password, database and options SQLAlchemy would use), with a timeout and keepalives."""
    _args, params = engine.dialect.create_connect_args(engine.url)
    params = {**params, **KEEPALIVE, "connect_timeout": max(1, math.ceil(connect_timeout_s))}
    params.pop("context", None)  # SQLAlchemy's type adapters: the listener reads text only
    return params


class ChangeListener:
    """LISTEN for activations and revocations and note them in `cache`; wake the requests
    waiting for a finished job (`jobs`)."""

    def __init__(
        self, cache: ModelCache, params: dict[str, Any], jobs: JobWaiters | None = None
    ) -> None:
        self.cache = cache
        self.params = params
        self.jobs = jobs
        self.connections = 0  # successful (re)connections (for tests and logs)
        self.notices = 0  # notices received
        self.backend_pid: int | None = None  # the listening backend (tests terminate it)
        self._listened = False  # the current attempt got as far as LISTEN
        self._task: asyncio.Task | None = None

    async def start(self) -> None:
        """Start listening (on the running event loop); returns at once."""
        if self._task is None:
            self._task = asyncio.create_task(self._run(), name="change-listener")

    async def stop(self) -> None:
        """Stop listening and close the connection."""
        await cancel_task(self._task)
        self._task = None

    async def _run(self) -> None:
        delay = 0.0
        while True:
            try:
                await self._listen()
            except asyncio.CancelledError:
                self.cache.listening = False  # stopping: nothing to refresh for
                raise
            except Exception as exc:  # any failure: the connection is gone, try again
                # Back off while connections keep failing; one that got as far as LISTEN
                # starts the next round of attempts from the shortest delay.
                grown = min(max(delay * 2, BACKOFF_S), BACKOFF_MAX_S)
                delay = BACKOFF_S if self._listened else grown
                first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
                log.warning(
                    "change listener disconnected (polling every %.1f s meanwhile; "
                    "reconnecting in %.1f s): %s",
                    self.cache.poll_s,
                    delay,
                    first,
                )
            finally:
                self.backend_pid = None
                if self.cache.listening:
                    self.cache.set_listening(False)
            await asyncio.sleep(delay)

    async def _listen(self) -> None:
        self._listened = False
        conn = await psycopg.AsyncConnection.connect(**self.params, autocommit=True)
        async with conn:
            await conn.execute(f"LISTEN {CHANNEL}")
            self.backend_pid = conn.info.backend_pid
            self.connections += 1
            self._listened = True
            # Listening from here on: the cache's refresh now misses nothing.
            self.cache.set_listening(True)
            log.info(
                "change listener %s: channel=%s backend_pid=%d",
                "connected" if self.connections == 1 else "reconnected",
                CHANNEL,
                self.backend_pid,
            )
            async for notice in conn.notifies():
                self.notices += 1
                self._apply(notice.payload)
        raise ConnectionError("the notice stream ended")

    def _apply(self, payload: str) -> None:
        change = decode(payload)
        if isinstance(change, Activation):
            self.cache.note_activation(change.serial, change.version)
        elif isinstance(change, Revocation):
            self.cache.note_revocation(change.key_id)
        elif isinstance(change, JobFinished):
            if self.jobs is not None:
                self.jobs.finished(change.job_id)
        else:
            log.warning("change notice ignored (unknown payload): %.200s", payload)
