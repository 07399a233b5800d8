"""Devices: list (cursor, serial prefix search) and one device with its counts."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query

from service.api.deps import ReadKey, SessionDep
from service.api.links import to_device
from service.api.params import Serial
from service.platform.errors import device_not_found
from service.platform.strict_json import StrictJsonRoute
from service.queries import devices as q
from service.schemas.common import DEFAULT_LIMIT, SERIAL_PATTERN, DeviceCursor, Limit, Page
from service.schemas.devices import DeviceOut

router = APIRouter(tags=["devices"], route_class=StrictJsonRoute)


@router.get(
    "/v1/devices",
    operation_id="listDevices",
    response_model=Page[DeviceOut],
    summary="List devices",
    responses={
        200: {
            "description": "a page of devices",
            "links": to_device("$response.body#/items/0/serial"),
        }
    },
)
def list_devices(
    session: SessionDep,
    key: ReadKey,
    limit: Limit = DEFAULT_LIMIT,
    cursor: DeviceCursor = None,
    q_: Annotated[
        str | None,
        Query(
            alias="q",
            pattern=SERIAL_PATTERN,  # a prefix of a serial is one too
            description="only serials starting with this prefix",
        ),
    ] = None,
) -> Page[DeviceOut]:
    """Devices ordered by serial (a key bound to a serial pattern sees only its devices)."""
    items, last = q.list_devices(
        session,
        limit=limit,
        after_serial=cursor,
        prefix=q_,
        serial_pattern=key.serial_pattern,
    )
    return Page[DeviceOut](
        items=[DeviceOut.model_validate(d, from_attributes=True) for d in items],
        next_cursor=last,
    )


@router.get(
    "/v1/devices/{serial}",
    operation_id="getDevice",
    response_model=DeviceOut,
    summary="One device: counts of runs and models, active version, last upload",
)
def get_device(serial: Serial, session: SessionDep, key: ReadKey) -> DeviceOut:
    """The device `serial` (404 when it has never uploaded)."""
    summary = q.device_summary(session, serial)
    if summary is None:
        raise device_not_found(serial)
    return DeviceOut.model_validate(summary, from_attributes=True)
