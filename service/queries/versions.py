"""Queries of model versions (one place for the SQL of this resource)."""

from __future__ import annotations

from sqlalchemy import select
from sqlalchemy.orm import Session, defer

from service.platform.tables import Device, ModelVersion


def add_version(session: Session, device: Device, **columns) -> int:
    """Insert the device's next model version (its row locked by the caller) with
    `columns`; returns its number (1, 2, … per device, never reused)."""
    version = int(device.next_version)
    device.next_version = version + 1
    session.add(ModelVersion(device_id=device.id, version=version, status="ready", **columns))
    return version


def list_versions(
    session: Session, device_id: int, *, limit: int, before: int | None = None
) -> list[ModelVersion]:
    """Up to `limit` versions of a device, newest first, older than `before` if given.

    The artifact column is not loaded.
    """
    stmt = (
        select(ModelVersion)
        .options(defer(ModelVersion.artifact))
        .where(ModelVersion.device_id == device_id)
        .order_by(ModelVersion.version.desc())
        .limit(limit)
    )
    if before is not None:
        stmt = stmt.where(ModelVersion.version < before)
    return list(session.scalars(stmt))


def get_version(
    session: Session, device_id: int, version: int, *, with_artifact: bool = False
) -> ModelVersion | None:
    """One version of a device; the artifact is loaded only when asked for."""
    stmt = select(ModelVersion).where(
        ModelVersion.device_id == device_id, ModelVersion.version == version
    )
    if not with_artifact:
        stmt = stmt.options(defer(ModelVersion.artifact))
    return session.scalars(stmt).first()


def gate_of(session: Session, device_id: int, version: int) -> dict | None:
    """The quality gate of one version (None for versions stored without one)."""
    return session.scalar(
        select(ModelVersion.gate).where(
            ModelVersion.device_id == device_id, ModelVersion.version == version
        )
    )


def artifact_of(session: Session, serial: str, version: int) -> tuple[bytes, str] | None:
    """(artifact bytes, artifact_sha256) of `serial`'s `version`, or None."""
    row = session.execute(
        select(ModelVersion.artifact, ModelVersion.artifact_sha256)
        .join(Device, Device.id == ModelVersion.device_id)
        .where(Device.serial == serial, ModelVersion.version == version)
    ).first()
    return None if row is None else (bytes(row[0]), row[1])


def active_versions(session: Session, serials: list[str]) -> dict[str, int | None]:
    """{serial: active_version} for the given serials that exist."""
    if not serials:
        return {}
    rows = session.execute(
        select(Device.serial, Device.active_version).where(Device.serial.in_(serials))
    )
    return {serial: active for serial, active in rows}
