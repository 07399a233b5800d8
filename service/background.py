"""Background tasks of an API process: the model cache's activation poller, on PostgreSQL
its change listener (`service.listener`), and, when configured
(`settings.in_process_worker`, None = auto: True with SQLite), one in-process training
worker thread."""

from __future__ import annotations

import asyncio
import logging
import threading

from fastapi import FastAPI

from service.cache import ModelCache
from service.db import is_postgres
from service.jobs import run_worker
from service.listener import ChangeListener, connect_params

log = logging.getLogger(__name__)


def _wants_worker(settings) -> bool:
    if settings.in_process_worker is not None:
        return bool(settings.in_process_worker)
    return settings.database_url.startswith("sqlite")


async def start(app: FastAPI) -> None:
    """Create app.state.model_cache, start its poller and the in-process worker if wanted."""
    settings = app.state.settings
    cache = ModelCache(
        app.state.session_factory,
        size=settings.model_cache_size,
        poll_s=settings.activation_poll_s,
        listening_poll_s=settings.activation_poll_listening_s,
    )
    app.state.model_cache = cache
    from service.streaming.registry import StreamRegistry

    app.state.streams = StreamRegistry()
    await cache.start()
    app.state.change_listener = None
    if settings.activation_listen and is_postgres(app.state.engine):
        listener = ChangeListener(
            cache, connect_params(app.state.engine, settings.db_connect_timeout_s)
        )
        await listener.start()
        app.state.change_listener = listener
    app.state.worker_stop = None
    app.state.worker_thread = None
    if _wants_worker(settings):
        stop_event = threading.Event()
        thread = threading.Thread(
            target=run_worker,
            args=(settings, stop_event),
            kwargs={
                "session_factory": app.state.session_factory,
                "metrics": getattr(app.state, "metrics", None),
            },
            name="drift-worker",
            daemon=True,
        )
        thread.start()
        app.state.worker_stop, app.state.worker_thread = stop_event, thread
        log.info("in-process training worker started")


async def stop(app: FastAPI) -> None:
    """Stop what `start` started (a fit in progress is abandoned; its lease expires)."""
    stop_event = getattr(app.state, "worker_stop", None)
    thread = getattr(app.state, "worker_thread", None)
    if stop_event is not None:
        stop_event.set()
        await asyncio.to_thread(thread.join, 10)
        if thread.is_alive():
            log.warning("in-process worker still training at shutdown; its lease will expire")
    listener = getattr(app.state, "change_listener", None)
    if listener is not None:
        await listener.stop()
    cache = getattr(app.state, "model_cache", None)
    if cache is not None:
        await cache.stop()
