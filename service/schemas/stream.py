"""Control messages of `WS /v1/devices/{serial}/stream` (API.md "Compensation").

Data frames (`samples`, binary) are parsed by hand in service.api.stream for speed; the start
message is validated here.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator


class StartMessage(BaseModel):
    """The first client message of a stream."""

    model_config = ConfigDict(extra="forbid")

    type: Literal["start"]
    axes: list[Literal["x", "y", "z"]] = Field(min_length=1, max_length=3)
    unit: Literal["g", "mg", "m/s2", "lsb"] = "mg"
    lsb_per_g: Annotated[float, Field(gt=0, allow_inf_nan=False)] | None = None
    version: Annotated[int, Field(ge=1)] | None = None
    denoise: Literal["off", "causal", "lag"] = "off"
    anchor_s: Annotated[float, Field(gt=0, allow_inf_nan=False)] | None = None
    format: Literal["json", "binary"] = "json"
    token: str | None = None

    @model_validator(mode="after")
    def _lsb_needs_scale(self) -> StartMessage:
        if self.unit == "lsb" and self.lsb_per_g is None:
            raise ValueError("unit 'lsb' needs lsb_per_g")
        return self
