"""Device queries: get-or-create, list with counts (cursor, prefix, serial pattern)."""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime

from sqlalchemy import Select, func, select
from sqlalchemy.dialects.postgresql import insert as pg_insert
from sqlalchemy.dialects.sqlite import insert as sqlite_insert
from sqlalchemy.orm import Session

from service.platform.db import is_postgres
from service.platform.tables import Device, ModelVersion, RunRecord, utcnow
from service.serving.notify import Activation, publish


@dataclass(frozen=True)
class DeviceSummary:
    """A device with its counts."""

    serial: str
    created_at: datetime
    last_upload_at: datetime | None
    active_version: int | None
    n_runs: int
    n_models: int


def get_device(session: Session, serial: str, *, for_update: bool = False) -> Device | None:
    """The device with `serial`, or None; `for_update` locks its row (PostgreSQL)."""
    stmt = select(Device).where(Device.serial == serial)
    if for_update and is_postgres(session.get_bind()):
        stmt = stmt.with_for_update()
    return session.scalar(stmt)


def device_by_id(session: Session, device_id: int, *, for_update: bool = False) -> Device:
    """The device `device_id` (it exists); `for_update` locks its row (PostgreSQL)."""
    stmt = select(Device).where(Device.id == device_id)
    if for_update and is_postgres(session.get_bind()):
        stmt = stmt.with_for_update()
    return session.scalars(stmt).one()


def get_or_create_device(session: Session, serial: str) -> Device:
    """The device with `serial`, inserted first if new (safe against concurrent inserts)."""
    device = get_device(session, serial)
    if device is not None:
        return device
    dialect = session.get_bind().dialect.name
    insert = pg_insert if dialect == "postgresql" else sqlite_insert
    stmt = (
        insert(Device)
        .values(serial=serial, created_at=utcnow(), next_version=1)
        .on_conflict_do_nothing(index_elements=["serial"])
    )
    session.execute(stmt)
    device = get_device(session, serial)
    assert device is not None
    return device


def _glob_filter(session: Session, pattern: str):
    """SQL condition: serial matches the fnmatch-style glob (`*`, `?`; case-sensitive)."""
    if session.get_bind().dialect.name == "sqlite":
        return Device.serial.op("GLOB")(pattern)
    like = pattern.replace("\\", "\\\\").replace("%", "\\%").replace("_", "\\_")
    like = like.replace("*", "%").replace("?", "_")
    return Device.serial.like(like, escape="\\")


def _summary_select() -> Select:
    n_runs = (
        select(func.count(RunRecord.id)).where(RunRecord.device_id == Device.id).scalar_subquery()
    )
    n_models = (
        select(func.count(ModelVersion.id))
        .where(ModelVersion.device_id == Device.id)
        .scalar_subquery()
    )
    return select(Device, n_runs.label("n_runs"), n_models.label("n_models"))


def _summary(row) -> DeviceSummary:
    device, n_runs, n_models = row
    return DeviceSummary(
        serial=device.serial,
        created_at=device.created_at,
        last_upload_at=device.last_upload_at,
        active_version=device.active_version,
        n_runs=int(n_runs),
        n_models=int(n_models),
    )


def device_summary(session: Session, serial: str) -> DeviceSummary | None:
    """The device with its counts of runs and models, or None."""
    row = session.execute(_summary_select().where(Device.serial == serial)).first()
    return _summary(row) if row is not None else None


def list_devices(
    session: Session,
    *,
    limit: int,
    after_serial: str | None = None,
    prefix: str | None = None,
    serial_pattern: str | None = None,
) -> tuple[list[DeviceSummary], str | None]:
    """Devices ordered by serial after `after_serial`; returns (page, last serial if more)."""
    stmt = _summary_select().order_by(Device.serial).limit(limit + 1)
    if after_serial is not None:
        stmt = stmt.where(Device.serial > after_serial)
    if prefix:
        stmt = stmt.where(func.substr(Device.serial, 1, len(prefix)) == prefix)
    if serial_pattern is not None:
        stmt = stmt.where(_glob_filter(session, serial_pattern))
    rows = [_summary(r) for r in session.execute(stmt).all()]
    more = len(rows) > limit
    rows = rows[:limit]
    return rows, (rows[-1].serial if more and rows else None)


def activate(session: Session, device: Device, version: int) -> None:
    """Make `version` the one that compensates `device` and tell every process, both on
    the caller's commit (the one way a version becomes active: the activate endpoint and a
    training job alike)."""
    device.active_version = version
    publish(session, Activation(device.serial, version))


def activated_by_training(asked: bool, gate: dict | None) -> bool:
    """Whether a trained version became active: asked for (`activate`, default true) and
    not held back by the quality gate."""
    return asked and (gate is None or bool(gate.get("passed", True)))
