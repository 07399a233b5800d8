"""Run queries: store (deduplicated by content hash), list, get, samples, delete."""

from __future__ import annotations

from datetime import datetime

from sqlalchemy import and_, delete, or_, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from service.platform.tables import Device, RunData, RunRecord, utcnow
from service.queries.devices import get_or_create_device
from service.upload.run_data import ENCODING, CanonicalRun, encode_run_data


def find_run_by_hash(session: Session, serial: str, sha256: str) -> RunRecord | None:
    """The run of device `serial` with content hash `sha256`, or None."""
    return session.scalar(
        select(RunRecord)
        .join(Device, Device.id == RunRecord.device_id)
        .where(Device.serial == serial, RunRecord.sha256 == sha256)
    )


def store_run(session: Session, serial: str, run: CanonicalRun) -> tuple[RunRecord, bool]:
    """Store `run` for device `serial` (created on first use) and commit.

    Returns (record, created): created is False when a run with the same content already
    existed (also when a concurrent upload of the same content won the race).
    """
    existing = find_run_by_hash(session, serial, run.sha256)
    if existing is not None:
        return existing, False
    blob = encode_run_data(run)
    try:
        device = get_or_create_device(session, serial)
        now = utcnow()
        record = RunRecord(
            device_id=device.id,
            sha256=run.sha256,
            n_samples=run.n_samples,
            duration_s=run.duration_s,
            axes=run.axes,
            unit=run.unit,
            lsb_per_g=run.lsb_per_g,
            sample_rate_hz=run.sample_rate_hz,
            t0_s=run.t0_s,
            reference=run.reference,
            has_temperature=run.temperature_c is not None,
            label=run.label,
            recorded_at=run.recorded_at,
            stats=run.stats,
            created_at=now,
        )
        session.add(record)
        session.flush()
        session.add(RunData(run_id=record.id, encoding=ENCODING, data=blob, n_bytes=len(blob)))
        device.last_upload_at = now
        session.commit()
    except IntegrityError:
        session.rollback()
        existing = find_run_by_hash(session, serial, run.sha256)
        if existing is None:
            raise
        return existing, False
    return record, True


def get_run(session: Session, serial: str, run_id: str) -> RunRecord | None:
    """The run `run_id` of device `serial`, or None."""
    return session.scalar(
        select(RunRecord)
        .join(Device, Device.id == RunRecord.device_id)
        .where(Device.serial == serial, RunRecord.id == run_id)
    )


def get_run_data(session: Session, run_id: str) -> RunData | None:
    """The stored samples of run `run_id`."""
    return session.get(RunData, run_id)


def list_runs(
    session: Session, device: Device, *, limit: int, after: tuple[datetime, str] | None = None
) -> tuple[list[RunRecord], tuple[datetime, str] | None]:
    """Runs of `device`, oldest first, after the key `after` (created_at, id).

    Returns (page, key of its last run when there are more). Samples are not loaded.
    """
    stmt = (
        select(RunRecord)
        .where(RunRecord.device_id == device.id)
        .order_by(RunRecord.created_at, RunRecord.id)
        .limit(limit + 1)
    )
    if after is not None:
        created_at, run_id = after
        stmt = stmt.where(
            or_(
                RunRecord.created_at > created_at,
                and_(RunRecord.created_at == created_at, RunRecord.id > run_id),
            )
        )
    rows = list(session.scalars(stmt))
    more = len(rows) > limit
    rows = rows[:limit]
    return rows, ((rows[-1].created_at, rows[-1].id) if more and rows else None)


def delete_run(session: Session, record: RunRecord) -> None:
    """Delete a run and its samples, and commit."""
    session.execute(delete(RunData).where(RunData.run_id == record.id))
    session.execute(delete(RunRecord).where(RunRecord.id == record.id))
    session.commit()


def run_summaries(session: Session, device_id: int):
    """(id, axes, has_temperature, n_samples, duration_s, stats) of every run of a device,
    without samples."""
    return session.execute(
        select(
            RunRecord.id,
            RunRecord.axes,
            RunRecord.has_temperature,
            RunRecord.n_samples,
            RunRecord.duration_s,
            RunRecord.stats,
        ).where(RunRecord.device_id == device_id)
    )


def runs_with_data(session: Session, ids: list[str]) -> list[tuple[RunRecord, RunData]]:
    """The runs `ids` with their samples."""
    rows = session.execute(
        select(RunRecord, RunData)
        .join(RunData, RunData.run_id == RunRecord.id)
        .where(RunRecord.id.in_(ids))
    )
    return [(record, data) for record, data in rows]
