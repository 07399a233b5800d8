"""Queries of training jobs (one place for the SQL of this resource)."""

from __future__ import annotations

from datetime import datetime

from sqlalchemy import and_, or_, select, update
from sqlalchemy.orm import Session

from service.platform.tables import Device, Job
from service.serving.notify import JobFinished, publish

ACTIVE_STATUSES = ("queued", "running")


def get_job(session: Session, job_id: str) -> tuple[Job, str] | None:
    """(job, device serial) or None."""
    row = session.execute(
        select(Job, Device.serial).join(Device, Device.id == Job.device_id).where(Job.id == job_id)
    ).first()
    return None if row is None else (row[0], row[1])


def active_job(session: Session, device_id: int) -> Job | None:
    """The device's queued or running job, if any (at most one: partial unique index)."""
    return session.scalars(
        select(Job).where(Job.device_id == device_id, Job.status.in_(ACTIVE_STATUSES))
    ).first()


def claimable(now: datetime):
    """SQL condition: queued, or running with an expired lease."""
    return or_(
        Job.status == "queued",
        and_(Job.status == "running", Job.lease_until.is_not(None), Job.lease_until < now),
    )


def next_claimable(session: Session, now: datetime, *, skip_locked: bool) -> Job | None:
    """The oldest claimable job; with `skip_locked` its row is locked FOR UPDATE SKIP LOCKED."""
    stmt = select(Job).where(claimable(now)).order_by(Job.created_at, Job.id).limit(1)
    if skip_locked:
        stmt = stmt.with_for_update(skip_locked=True)
    return session.scalars(stmt).first()


def take(session: Session, job_id: str, now: datetime, worker_id: str, lease_until: datetime):
    """Conditionally mark `job_id` running for `worker_id`; returns True if this call won it."""
    result = session.execute(
        update(Job)
        .where(Job.id == job_id, claimable(now))
        .values(
            status="running",
            worker_id=worker_id,
            lease_until=lease_until,
            attempts=Job.attempts + 1,
            started_at=now,
        )
        .execution_options(synchronize_session=False)
    )
    return result.rowcount == 1


def _update_held(session: Session, job_id: str, worker_id: str, **values) -> bool:
    """Set `values` on a running job this worker holds; False if it lost it."""
    result = session.execute(
        update(Job)
        .where(Job.id == job_id, Job.worker_id == worker_id, Job.status == "running")
        .values(**values)
        .execution_options(synchronize_session=False)
    )
    return result.rowcount == 1


def renew(session: Session, job_id: str, worker_id: str, lease_until: datetime) -> bool:
    """Extend the lease of a job this worker holds; False if it lost it."""
    return _update_held(session, job_id, worker_id, lease_until=lease_until)


def report_progress(session: Session, job_id: str, worker_id: str, progress: dict) -> bool:
    """Record how far a job this worker holds is; False if it lost it."""
    return _update_held(session, job_id, worker_id, progress=progress)


def finish(
    session: Session,
    job_id: str,
    worker_id: str,
    now: datetime,
    *,
    status: str,
    error: str | None = None,
    model_version: int | None = None,
) -> bool:
    """Set the final status of a job this worker holds; False if it lost the lease."""
    result = session.execute(
        update(Job)
        .where(Job.id == job_id, Job.worker_id == worker_id, Job.status == "running")
        .values(
            status=status,
            error=error,
            model_version=model_version,
            finished_at=now,
            lease_until=None,
            progress={"stage": status, "fraction": 1.0} if status == "succeeded" else Job.progress,
        )
        .execution_options(synchronize_session=False)
    )
    if result.rowcount != 1:
        return False
    publish(session, JobFinished(job_id))  # wakes ?wait=true requests, on commit
    return True
