"""Device answers."""

from __future__ import annotations

from datetime import datetime

from pydantic import BaseModel, Field


class DeviceOut(BaseModel):
    """A device with its counts of runs and model versions."""

    serial: str
    created_at: datetime
    last_upload_at: datetime | None = Field(description="when its newest run was stored")
    active_version: int | None = Field(description="the model version compensation uses")
    n_runs: int
    n_models: int
