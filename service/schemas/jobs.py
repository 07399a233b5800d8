"""Answers of the training-job endpoints (API.md "Models")."""

from __future__ import annotations

from datetime import datetime
from typing import Any, Literal

from pydantic import BaseModel, Field

JobStatus = Literal["queued", "running", "succeeded", "failed"]


class JobRef(BaseModel):
    """A job as named in the 202 answer of a training request."""

    id: str
    status: JobStatus
    url: str
    error: str | None = None


class JobAccepted(BaseModel):
    """202 answer of `POST /v1/devices/{serial}/models`."""

    job: JobRef


class JobOut(BaseModel):
    """`GET /v1/jobs/{id}`."""

    id: str
    serial: str
    status: JobStatus
    model_version: int | None = Field(None, description="Set when the job succeeded.")
    error: str | None = Field(None, description="Set when the job failed.")
    request: dict[str, Any]
    attempts: int
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None
    url: str
