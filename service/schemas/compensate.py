"""Body and answer of `POST /v1/devices/{serial}/compensate` (docs/api.md "Compensation")."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, Field

from service.schemas.common import ModelVersion
from service.schemas.runs import MAX_SECONDS, RunUpload


class CompensateRequest(RunUpload):
    """A run body (nothing is stored) plus the model version and options to use."""

    version: ModelVersion | None = Field(
        None, description="Model version to use (default: the device's active version)."
    )
    denoise: Literal["off", "batch"] = "off"
    anchor_s: Annotated[float, Field(gt=0, le=MAX_SECONDS)] | None = Field(
        None,
        description="The body's first anchor_s seconds are static: they give the device's "
        "turn-on offset (docs/method.md §7).",
    )
    uncertainty: bool = Field(
        False,
        description="Also answer, per sample, the predicted 1-σ of the drift it still holds "
        "(the error of its 60 s mean, docs/method.md §7.1), in the body's unit.",
    )


class CompensateOut(BaseModel):
    """Compensated samples, in the request's unit."""

    model_version: int
    unit: str
    t_s: list[float]
    axes: dict[str, list[float]]
    uncertainty: dict[str, list[float]] | None = Field(
        None, description="With `uncertainty`: per axis, each sample's 1-σ, in `unit`."
    )
