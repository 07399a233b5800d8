"""A serving process's background tasks: the model cache's activation poller and, on
PostgreSQL, its change listener (`service.serving.listener`); the registry of its open
streams and the requests waiting for training jobs."""

from __future__ import annotations

import logging

from fastapi import FastAPI

from service.platform.db import is_postgres
from service.serving.cache import ModelCache
from service.serving.listener import ChangeListener, connect_params
from service.streaming.registry import StreamRegistry
from service.training.waiters import JobWaiters

log = logging.getLogger(__name__)


async def start(app: FastAPI) -> None:
    """Create app.state.model_cache and app.state.streams; start the poller and the
    listener."""
    settings = app.state.settings
    cache = ModelCache(
        app.state.session_factory,
        size=settings.model_cache_size,
        poll_s=settings.activation_poll_s,
        listening_poll_s=settings.activation_poll_listening_s,
    )
    app.state.model_cache = cache
    app.state.streams = StreamRegistry()
    app.state.job_waiters = JobWaiters()
    await cache.start()
    app.state.change_listener = None
    if settings.activation_listen and is_postgres(app.state.engine):
        listener = ChangeListener(
            cache,
            connect_params(app.state.engine, settings.db_connect_timeout_s),
            app.state.job_waiters,
        )
        await listener.start()
        app.state.change_listener = listener


async def stop(app: FastAPI) -> None:
    """Stop what `start` started."""
    listener = getattr(app.state, "change_listener", None)
    if listener is not None:
        await listener.stop()
    cache = getattr(app.state, "model_cache", None)
    if cache is not None:
        await cache.stop()
