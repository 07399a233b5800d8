"""Devices: list (cursor, serial prefix search) and one device with its counts."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Path, Query

from service.auth import SERIAL_PATTERN, ReadKey
from service.db import SessionDep
from service.errors import ProblemError
from service.queries import devices as q
from service.schemas.common import DEFAULT_LIMIT, Cursor, Limit, Page, decode_cursor, encode_cursor
from service.schemas.devices import DeviceOut

router = APIRouter(tags=["devices"])
Serial = Annotated[str, Path(pattern=SERIAL_PATTERN, description="device serial number")]


@router.get("/v1/devices", response_model=Page[DeviceOut], summary="List devices")
def list_devices(
    session: SessionDep,
    key: ReadKey,
    limit: Limit = DEFAULT_LIMIT,
    cursor: Cursor = None,
    q_: Annotated[
        str | None,
        Query(alias="q", max_length=64, description="only serials starting with this prefix"),
    ] = None,
) -> Page[DeviceOut]:
    """Devices ordered by serial (a key bound to a serial pattern sees only its devices)."""
    after = decode_cursor(cursor, 1)
    items, last = q.list_devices(
        session,
        limit=limit,
        after_serial=str(after[0]) if after else None,
        prefix=q_,
        serial_pattern=key.serial_pattern,
    )
    return Page[DeviceOut](
        items=[DeviceOut.model_validate(d, from_attributes=True) for d in items],
        next_cursor=encode_cursor([last]) if last is not None else None,
    )


@router.get(
    "/v1/devices/{serial}",
    response_model=DeviceOut,
    summary="One device: counts of runs and models, active version, last upload",
)
def get_device(serial: Serial, session: SessionDep, key: ReadKey) -> DeviceOut:
    """The device `serial` (404 when it has never uploaded)."""
    summary = q.device_summary(session, serial)
    if summary is None:
        raise ProblemError(404, "Not Found", f"no device {serial!r}")
    return DeviceOut.model_validate(summary, from_attributes=True)
