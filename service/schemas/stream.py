"""Messages of `WS /v1/devices/{serial}/stream` (docs/api.md "Compensation"): the models the
AsyncAPI document (`/asyncapi.json`) is generated from, the binary frame layout and the
close codes.

The start message is validated with its model; data frames (`samples`, binary) are parsed by
hand in service.streaming.session for speed, and the answers to them built there as plain
dicts; a test holds real traffic, both ways, to these schemas.
"""

from __future__ import annotations

from enum import IntEnum
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from service.schemas.common import ModelVersion
from service.schemas.runs import LSB_PER_G, MAX_SECONDS, Unit, lsb_problem, lsb_rule
from service.streaming import wire

Axis = Literal["x", "y", "z"]
Seq = Annotated[int, Field(ge=0, lt=2**64, description="the frame's sequence number, echoed")]
Values = Annotated[list[float], Field(description="one value per timestamp, in the unit")]
#: A column of a binary row (JSON frames carry the same, `temp_c` as `temperature_c`, the
#: σ of an axis in `uncertainty`).
Column = Literal["t_s", "x", "y", "z", "temp_c", "sigma_x", "sigma_y", "sigma_z"]
TIME_COLUMN, TEMPERATURE_COLUMN, SIGMA_PREFIX = "t_s", "temp_c", "sigma_"


class CloseCode(IntEnum):
    """How the server ends a stream (RFC 6455 close codes)."""

    NORMAL = 1000
    UNSUPPORTED = 1003
    INVALID = 1007
    POLICY = 1008
    TOO_BIG = 1009
    INTERNAL = 1011
    RESTART = 1012
    OVERLOADED = 1013


#: What each close code means here (the AsyncAPI document lists them).
CLOSE_MEANINGS = {
    CloseCode.NORMAL: "after `stop`: everything held back was sent",
    CloseCode.UNSUPPORTED: "wrong frame kind (binary in a JSON stream, text data in a binary "
    "one, a first message that is not a start text) or an unknown message type",
    CloseCode.INVALID: "invalid data: not JSON, an invalid start, non-finite values, time "
    "not increasing across frames, wrong shape",
    CloseCode.POLICY: "authentication or authorisation failed, unknown device, no model, "
    "a start whose axes or declared columns the model cannot serve (a model that uses "
    "temperature and `temperature: false`), `uncertainty: true` for a version without an "
    "error model (409), no start message within 30 s",
    CloseCode.TOO_BIG: "a frame larger than the server's limit",
    CloseCode.INTERNAL: "a fault of the server (logged); reconnect",
    CloseCode.RESTART: "the server is shutting down (on SIGTERM): reconnect",
    CloseCode.OVERLOADED: "too many open streams, the key's rate limit reached (429, with "
    "`retry_after_s`), or the database unreachable at start; retry later",
}


# ------------------------------------------------------------------------------ client


class StartMessage(BaseModel):
    """The first client message of a stream: what the frames carry and how to answer."""

    model_config = ConfigDict(
        extra="forbid",
        title="start",
        json_schema_extra=lsb_rule({"properties": {"lsb_per_g": {"type": "null"}}}),
    )

    type: Literal["start"]
    axes: list[Axis] = Field(
        min_length=1, max_length=3, description="the axes each frame carries, in this order"
    )
    unit: Unit = Field("mg", description="unit of the values, both ways")
    lsb_per_g: Annotated[float, Field(ge=LSB_PER_G[0], le=LSB_PER_G[1])] | None = Field(
        None, description="required with unit lsb"
    )
    version: ModelVersion | None = Field(
        None, description="pin a model version (default: the active one, followed)"
    )
    denoise: Literal["off", "causal", "lag"] = "off"
    anchor_s: Annotated[float, Field(gt=0, le=MAX_SECONDS)] | None = Field(
        None, description="the first anchor_s seconds are static: the turn-on offset"
    )
    format: Literal["json", "binary"] = Field("json", description="how data frames travel")
    temperature: bool | None = Field(
        None,
        description="whether every frame carries temperature (`temp_c`, a binary row's last "
        "column; `temperature_c` in JSON): true, a model switch may go to or from a model "
        "that uses it; false, a model that uses it is refused (error, close 1008); null, "
        "as the start's model needs (`ready.columns_in` says)",
    )
    uncertainty: bool = Field(
        False,
        description="each answer also carries each axis's 1-σ of the drift it still holds "
        "(`uncertainty` in JSON; in binary, a row's columns after the compensated axes, "
        "`ready.columns_out` names them); a version without an error model is refused "
        "(error 409, close 1008) and never switched to",
    )
    token: str | None = Field(
        None, description="the API key, for clients that cannot set the Authorization header"
    )

    @model_validator(mode="after")
    def _lsb_scale(self) -> StartMessage:
        why = lsb_problem(self.unit, self.lsb_per_g)
        if why is not None:
            raise ValueError(f"lsb_per_g: {why}")
        return self


class SamplesMessage(BaseModel):
    """A JSON data frame: timestamps and one list per axis of the start message."""

    model_config = ConfigDict(title="samples")

    type: Literal["samples"]
    seq: Seq
    t_s: list[float] = Field(description="seconds since power-on, increasing across frames")
    x: Values | None = None
    y: Values | None = None
    z: Values | None = None
    temperature_c: list[float] | None = Field(
        None, description="°C per sample: required exactly when `ready.temperature` is true"
    )


class FlushMessage(BaseModel):
    """Ask for every sample still held back (lag mode: denoised with what has arrived)."""

    model_config = ConfigDict(title="flush")

    type: Literal["flush"]
    seq: Seq | None = Field(None, description="echoed in the answer (default: the last seq)")


class StopMessage(BaseModel):
    """End the stream: what is held back is sent, then the server closes 1000."""

    model_config = ConfigDict(title="stop")

    type: Literal["stop"]
    seq: Seq | None = Field(None, description="echoed in the last answer (default: last seq)")


# ------------------------------------------------------------------------------ server
# (exactly these fields: extra="forbid" makes the schemas say so)


class ReadyMessage(BaseModel):
    """The answer to `start`: the stream is open."""

    model_config = ConfigDict(title="ready", extra="forbid")

    type: Literal["ready"]
    model_version: ModelVersion
    axes: list[Axis]
    unit: Unit
    lag_samples: int = Field(ge=0, description="samples an answer trails its frame by (lag)")
    temperature: bool = Field(
        description="whether frames carry temperature (binary: a row's last column)"
    )
    columns_in: list[Column] = Field(
        description="the columns of a client's rows, in order: t_s, the axes, temp_c when "
        "frames carry temperature (a binary row; a JSON frame's fields, temp_c as "
        "temperature_c)"
    )
    columns_out: list[Column] = Field(
        description="the columns of the server's rows, in order: t_s, the compensated axes, "
        "then with `uncertainty` each axis's σ (sigma_x…; in JSON, the `uncertainty` map)"
    )
    binary_layout: Literal[wire.LAYOUT] = Field(
        description="the layout of binary frames, both ways: a uint64 seq, a uint16 column "
        "count (len(columns_in) from the client, len(columns_out) from the server), a uint16 "
        "0, then the float64 rows"
    )


class CompensatedMessage(BaseModel):
    """The answer to a JSON data frame (or a flush): the compensated samples, in order."""

    model_config = ConfigDict(title="compensated", extra="forbid")

    type: Literal["compensated"]
    seq: Seq
    model_version: ModelVersion
    t_s: list[float]
    x: Values | None = None
    y: Values | None = None
    z: Values | None = None
    uncertainty: dict[Axis, Values] | None = Field(
        None, description="with `start.uncertainty`: per axis, each sample's 1-σ, in the unit"
    )


class ModelMessage(BaseModel):
    """Sent before the first answer computed with a newly activated version; or, with
    `detail`, when the stream cannot use the newly activated version (it lacks an axis of
    the stream, or uses columns the stream does not send): the stream stays on
    `model_version`, its current one."""

    model_config = ConfigDict(title="model", extra="forbid")

    type: Literal["model"]
    model_version: ModelVersion
    detail: str | None = Field(
        None, description="why the stream stays on model_version (absent: it switched to it)"
    )


class ErrorMessage(BaseModel):
    """Why the stream is about to close (when the server can say)."""

    model_config = ConfigDict(title="error", extra="forbid")

    type: Literal["error"]
    status: int = Field(ge=400, le=599, description="the HTTP status the fault would have")
    detail: str
    retry_after_s: int | None = Field(
        None, ge=1, description="seconds to wait before starting again (a rate limit's 429)"
    )


#: Binary data frames (ready.binary_layout): a 12-byte little-endian header, then rows of
#: little-endian float64. What each header field of service.streaming.wire means:
_HEADER_MEANINGS = {
    "seq": "the frame's sequence number (an answer carries its frame's)",
    "columns": "the values in a row: len(ready.columns_in) from the client, "
    "len(ready.columns_out) from the server; a client frame with another count is refused "
    "(close 1007)",
    "reserved": "0 (a client frame with anything else is refused, close 1007)",
}
BINARY_LAYOUT = wire.LAYOUT
BINARY_HEADER = [
    {"name": name, "struct": code, "description": _HEADER_MEANINGS[name]}
    for name, code in wire.HEADER_FIELDS
]
BINARY_ROW_ITEM = wire.ROW_STRUCT
#: Columns of a row, client → server and server → client (a stream's own: ready.columns_in
#: and ready.columns_out).
BINARY_CLIENT_COLUMNS = [
    "t_s",
    "<each axis of start.axes, in order>",
    "temp_c (when ready.temperature; ready.columns_in lists them)",
]
BINARY_SERVER_COLUMNS = [
    "t_s",
    "<each compensated axis of start.axes, in order>",
    "<with start.uncertainty: each axis's σ, in the same order (ready.columns_out)>",
]
