"""Bodies and answers of the model-version endpoints (API.md "Models")."""

from __future__ import annotations

import math
from datetime import datetime
from typing import Annotated, Any, Literal

import pywt
from pydantic import BaseModel, ConfigDict, Field, field_validator

from service.schemas.common import Page

Axis = Literal["x", "y", "z"]
Feature = Literal["t", "temperature"]

#: The paper's method: what a training request uses for every parameter it leaves out.
DEFAULT_PARAMS: dict[str, Any] = {
    "wavelet": "sym6",
    "level": 6,
    "alpha": 2.0,
    "mode": "soft",
    "best_basis": "shannon",
    "threshold": "bm",
    "sigma": "auto",
    "features": ["t"],
    "anchor_s": None,
}


class TrainingParams(BaseModel):
    """Parameters of the method; every field defaults to the paper's choice."""

    model_config = ConfigDict(extra="forbid")

    wavelet: str = Field("sym6", description="A discrete PyWavelets wavelet name.")
    level: int = Field(6, ge=1, le=12, description="Wavelet-packet decomposition depth.")
    alpha: float = Field(2.0, gt=1, le=100, description="Birgé–Massart sparsity parameter.")
    mode: Literal["soft", "hard"] = "soft"
    best_basis: Literal["shannon", "log_energy"] | None = Field(
        "shannon", description="Best-basis cost, or null for the full level."
    )
    threshold: Literal["bm", "bm_level", "none"] = "bm"
    sigma: Annotated[float, Field(gt=0)] | Literal["auto"] = Field(
        "auto", description="GRNN spread, or 'auto' (leave-one-run-out selection)."
    )
    features: list[Feature] = Field(["t"], min_length=1, max_length=2)
    anchor_s: Annotated[float, Field(gt=0)] | None = Field(
        None, description="Turn-on anchoring window W in seconds (ALGORITHM.md §7)."
    )

    @field_validator("wavelet")
    @classmethod
    def _known_wavelet(cls, value: str) -> str:
        if value not in pywt.wavelist(kind="discrete"):
            raise ValueError(f"unknown discrete wavelet {value!r}")
        return value

    @field_validator("features")
    @classmethod
    def _unique_features(cls, value: list[str]) -> list[str]:
        if len(set(value)) != len(value):
            raise ValueError("features must not repeat")
        return value

    @field_validator("alpha", "sigma", "anchor_s")
    @classmethod
    def _finite(cls, value: Any) -> Any:
        if isinstance(value, float) and not math.isfinite(value):
            raise ValueError("must be finite")
        return value


class TrainingRequest(BaseModel):
    """`POST /v1/devices/{serial}/models`: what to train on and how."""

    model_config = ConfigDict(extra="forbid")

    run_ids: list[str] | None = Field(
        None, min_length=1, description="Training runs (default: every run of the device)."
    )
    validation_run_id: str | None = Field(
        None, description="A run of the device held out of training and evaluated on."
    )
    axes: list[Axis] | None = Field(
        None, min_length=1, description="Axes to model (default: every axis the runs share)."
    )
    activate: bool = Field(True, description="Make the new version the active one.")
    params: TrainingParams = Field(default_factory=TrainingParams)

    @field_validator("run_ids", "axes")
    @classmethod
    def _unique(cls, value: list[str] | None) -> list[str] | None:
        if value is not None and len(set(value)) != len(value):
            raise ValueError("must not repeat")
        return value


class TrainingRunRef(BaseModel):
    """One training run of a version, by id and content hash (lineage)."""

    id: str
    sha256: str


class ModelVersionOut(BaseModel):
    """One immutable model version of a device."""

    serial: str
    version: int
    status: str
    active: bool
    params: dict[str, Any] = Field(description="As used, the σ chosen per axis included.")
    axes: list[str]
    training_runs: list[TrainingRunRef]
    validation_run_id: str | None
    metrics: dict[str, Any] = Field(description="The evaluation of ALGORITHM.md §9.")
    artifact_sha256: str
    library_versions: dict[str, str]
    job_id: str | None
    created_at: datetime


class ModelVersionPage(Page[ModelVersionOut]):
    """A page of model versions, newest first."""
