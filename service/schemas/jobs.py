"""Answers of the training-job endpoints (docs/api.md "Models")."""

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


class JobProgress(BaseModel):
    """How far a running job is."""

    stage: str = Field(description="What the job is doing, e.g. 'σ search (t) [x]'.")
    fraction: float = Field(ge=0.0, le=1.0, description="Done so far, 0 … 1.")


class JobOut(BaseModel):
    """`GET /v1/jobs/{id}`."""

    id: str
    serial: str
    status: JobStatus
    model_version: int | None = Field(None, description="Set when the job succeeded.")
    error: str | None = Field(None, description="Set when the job failed.")
    progress: JobProgress | None = Field(None, description="While running (and when done).")
    activated: bool | None = Field(
        None, description="When succeeded: whether the new version was made active."
    )
    gate: dict[str, Any] | None = Field(
        None, description="When succeeded: the version's quality gate (why it is not active)."
    )
    request: dict[str, Any]
    attempts: int
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None
    url: str
