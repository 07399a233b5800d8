"""The training queue, kept in the database (table `jobs`).

- `enqueue_training` adds a queued job, or returns the device's queued/running one (one per
  device, enforced by a partial unique index; a concurrent insert that loses the race gets
  an IntegrityError and returns the winner's job).
- `claim_next` takes the oldest queued job, or a running one whose lease expired (its worker
  died). PostgreSQL: `SELECT … FOR UPDATE SKIP LOCKED`, so any number of workers share the
  queue; SQLite: the same query without locking. Both then take the job with a conditional
  UPDATE, so a claim is atomic either way.
- A `Heartbeat` thread renews the lease while a job trains; a worker that lost its lease
  cannot store its result (`persist` checks it in the same transaction).
- `run_worker(settings, stop_event)` is the loop of `drift worker` and of the in-process
  worker thread. Training runs in that thread, never on the event loop.
"""

from __future__ import annotations

import logging
import os
import socket
import threading
import uuid
from collections.abc import Callable
from datetime import UTC, datetime, timedelta
from typing import Any

from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session, sessionmaker

from service.platform.db import is_postgres, session_scope
from service.platform.settings import Settings
from service.platform.tables import Device, Job
from service.queries import jobs as queries
from service.schemas.versions import TrainingRequest
from service.training.fit import LeaseLost, train_job

log = logging.getLogger(__name__)

#: A job whose worker vanished this many times is failed instead of retried again.
MAX_ATTEMPTS = 3


def _now() -> datetime:
    return datetime.now(UTC)


def enqueue_training(
    session: Session, device: Device, request: TrainingRequest
) -> tuple[Job, bool]:
    """(job, created): a new queued job, or the device's queued/running one.

    Flushes but does not commit. On a lost insert race the session is rolled back (the
    caller must not have other pending writes) and the winner's job is returned.
    """
    existing = queries.active_job(session, device.id)
    if existing is not None:
        return existing, False
    job = Job(
        id=uuid.uuid4().hex,
        device_id=device.id,
        status="queued",
        request=request.model_dump(mode="json"),
        created_at=_now(),
        attempts=0,
    )
    session.add(job)
    try:
        session.flush()
    except IntegrityError:
        session.rollback()
        existing = queries.active_job(session, device.id)
        if existing is None:  # the other job finished in between: try once more
            raise
        return existing, False
    log.info("job %s queued: serial=%s", job.id, device.serial)
    return job, True


def claim_next(session: Session, worker_id: str, lease_s: float) -> Job | None:
    """Claim the oldest queued (or lease-expired running) job for `worker_id`, or None.

    The caller commits. PostgreSQL skips rows other workers have locked.
    """
    now = _now()
    skip_locked = is_postgres(session.get_bind())
    for _ in range(5):
        job = queries.next_claimable(session, now, skip_locked=skip_locked)
        if job is None:
            return None
        if queries.take(session, job.id, now, worker_id, now + timedelta(seconds=lease_s)):
            session.refresh(job)
            return job
        # Lost a race (SQLite without row locks): look again.
    return None


def renew_lease(factory: sessionmaker, job_id: str, worker_id: str, lease_s: float) -> bool:
    """Extend the lease of a held job; False when another worker took it over."""
    with session_scope(factory) as session:
        return queries.renew(session, job_id, worker_id, _now() + timedelta(seconds=lease_s))


class Heartbeat(threading.Thread):
    """Renews a job's lease every lease_s / 3 until stopped; notes when the lease is lost."""

    def __init__(self, factory: sessionmaker, job_id: str, worker_id: str, lease_s: float):
        super().__init__(name=f"heartbeat-{job_id[:8]}", daemon=True)
        self.factory, self.job_id, self.worker_id, self.lease_s = (
            factory,
            job_id,
            worker_id,
            lease_s,
        )
        self.lost = False
        self._halt = threading.Event()

    def run(self) -> None:
        while not self._halt.wait(self.lease_s / 3):
            try:
                if not renew_lease(self.factory, self.job_id, self.worker_id, self.lease_s):
                    self.lost = True
                    log.warning("job %s: lease lost by %s", self.job_id, self.worker_id)
                    return
            except Exception:  # a DB hiccup: try again at the next beat
                log.exception("job %s: lease renewal failed", self.job_id)

    def stop(self) -> None:
        self._halt.set()
        self.join(timeout=5)


def fail_job(factory: sessionmaker, job_id: str, worker_id: str, error: str) -> bool:
    """Mark a held job failed with a readable `error` (no version is stored)."""
    with session_scope(factory) as session:
        return queries.finish(session, job_id, worker_id, _now(), status="failed", error=error)


def describe_error(exc: BaseException) -> str:
    """A one-line, readable reason for a failed fit."""
    text = str(exc).strip() or type(exc).__name__
    if isinstance(exc, ValueError):
        return f"training failed: {text}"
    return f"training failed ({type(exc).__name__}): {text}"


def count_job(metrics: Any, status: str) -> None:
    jobs = getattr(metrics, "jobs", None) if metrics is not None else None
    if jobs is None:
        return
    try:
        jobs.labels(status=status).inc()
    except Exception:  # a Gauge fed elsewhere, or another label set
        log.debug("jobs metric not counted", exc_info=True)


def process_one(
    factory: sessionmaker, settings: Settings, worker_id: str, metrics: Any = None
) -> str | None:
    """Claim and run at most one job; returns its id, or None when the queue was empty."""
    with session_scope(factory) as session:
        job = claim_next(session, worker_id, settings.job_lease_s)
        if job is None:
            return None
        job_id, attempts = job.id, job.attempts
    if attempts > MAX_ATTEMPTS:
        fail_job(factory, job_id, worker_id, f"abandoned: its worker was lost {attempts - 1} times")
        count_job(metrics, "failed")
        return job_id
    log.info("job %s claimed by %s (attempt %d)", job_id, worker_id, attempts)
    count_job(metrics, "running")
    beat = Heartbeat(factory, job_id, worker_id, settings.job_lease_s)
    beat.start()
    try:
        train_job(
            factory,
            job_id,
            worker_id,
            lease_ok=lambda: not beat.lost,
            delay_s=settings.training_delay_s,
        )
    except LeaseLost as exc:
        log.warning("job %s: %s; result discarded", job_id, exc)
        return job_id
    except Exception as exc:
        error = describe_error(exc)
        log.warning("job %s failed: %s", job_id, error, exc_info=not isinstance(exc, ValueError))
        if fail_job(factory, job_id, worker_id, error):
            count_job(metrics, "failed")
        return job_id
    finally:
        beat.stop()
    count_job(metrics, "succeeded")
    return job_id


def default_worker_id() -> str:
    """host:pid:random, unique per worker."""
    return f"{socket.gethostname()[:40]}:{os.getpid()}:{uuid.uuid4().hex[:6]}"


def run_worker(
    settings: Settings,
    stop_event: threading.Event,
    *,
    session_factory: sessionmaker | None = None,
    worker_id: str | None = None,
    metrics: Any = None,
    on_finished: Callable[[str], None] | None = None,
) -> None:
    """Claim and train jobs until `stop_event` is set (polls every settings.worker_poll_s).
    `on_finished(job_id)` is told of every job this worker finishes."""
    engine = None
    if session_factory is None:
        from service.platform.db import make_engine, make_session_factory

        engine = make_engine(settings.database_url, settings.db_connect_timeout_s)
        session_factory = make_session_factory(engine)
    worker_id = worker_id or default_worker_id()
    log.info("worker %s started", worker_id)
    try:
        while not stop_event.is_set():
            try:
                done = process_one(session_factory, settings, worker_id, metrics)
            except Exception:
                log.exception("worker %s: claiming a job failed", worker_id)
                done = None
            if done is not None and on_finished is not None:
                on_finished(done)
            if done is None:
                stop_event.wait(settings.worker_poll_s)
    finally:
        log.info("worker %s stopped", worker_id)
        if engine is not None:
            engine.dispose()
