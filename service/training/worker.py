"""The training worker inside an API process: one thread running `run_worker`, when
configured (`settings.in_process_worker`, None = auto: yes with SQLite, where no separate
`drift worker` can share the queue)."""

from __future__ import annotations

import asyncio
import logging
import threading

from fastapi import FastAPI

from service.training.jobs import run_worker

log = logging.getLogger(__name__)


def start(app: FastAPI) -> None:
    """Start the in-process worker thread if wanted (app.state.worker_thread, else None)."""
    settings = app.state.settings
    app.state.worker_stop = None
    app.state.worker_thread = None
    if not settings.use_in_process_worker:
        return
    stop_event = threading.Event()
    thread = threading.Thread(
        target=run_worker,
        args=(settings, stop_event),
        kwargs={
            "session_factory": app.state.session_factory,
            "metrics": getattr(app.state, "metrics", None),
            "on_finished": app.state.job_waiters.finished,
        },
        name="drift-worker",
        daemon=True,
    )
    thread.start()
    app.state.worker_stop, app.state.worker_thread = stop_event, thread
    log.info("in-process training worker started")


async def stop(app: FastAPI) -> None:
    """Stop the thread `start` started (a fit in progress is abandoned; its lease expires)."""
    stop_event = getattr(app.state, "worker_stop", None)
    thread = getattr(app.state, "worker_thread", None)
    if stop_event is None:
        return
    stop_event.set()
    await asyncio.to_thread(thread.join, 10)
    if thread.is_alive():
        log.warning("in-process worker still training at shutdown; its lease will expire")
