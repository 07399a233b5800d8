"""The path parameters of the routers, defined once (with the bounds the schema states)."""

from __future__ import annotations

from typing import Annotated

from fastapi import Path

from service.schemas.common import ID_PATTERN, MAX_VERSION, SERIAL_PATTERN

Serial = Annotated[
    str, Path(pattern=SERIAL_PATTERN, description="device serial number", examples=["SIM-0001"])
]
Version = Annotated[int, Path(ge=1, le=MAX_VERSION, description="model version, 1 … 2³¹−1")]
RunId = Annotated[str, Path(pattern=ID_PATTERN, description="run id (32 hex digits)")]
JobId = Annotated[str, Path(pattern=ID_PATTERN, description="job id (32 hex digits)")]
