"""Bodies and answers of the model-version endpoints (docs/api.md "Models")."""

from __future__ import annotations

import math
from datetime import datetime
from typing import Annotated, Any, Literal

import pywt
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from service.schemas.common import ID_PATTERN, Page
from service.schemas.runs import MAX_SECONDS

Axis = Literal["x", "y", "z"]
Feature = Literal["t", "temperature"]
Method = Literal["auto", "paper", "identity", "offset", "cubic"]
#: The wavelets `wavelet` may name (the schema lists them).
WAVELETS = pywt.wavelist(kind="discrete")
#: A run id (uuid4 hex).
RunIdStr = Annotated[str, Field(pattern=ID_PATTERN)]

#: What a training request uses for every parameter it leaves out: the automatic choice
#: per axis, with the paper's denoiser and σ search.
DEFAULT_PARAMS: dict[str, Any] = {
    "method": "auto",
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


#: What the schema states across the params (checked again by `TrainingParams._coherent`).
PARAMS_RULES: dict = {
    "allOf": [
        {  # offset-only anchoring needs its window
            "anyOf": [
                {"properties": {"method": {"not": {"const": "offset"}}}},
                {"required": ["anchor_s"], "properties": {"anchor_s": {"type": "number"}}},
            ]
        },
        {  # features are the inputs of the paper's method alone
            "anyOf": [
                {"required": ["method"], "properties": {"method": {"const": "paper"}}},
                {"properties": {"features": {"const": ["t"]}}},
            ]
        },
        {  # anchoring applies to a GRNN on time, not on temperature
            "anyOf": [
                {"properties": {"method": {"not": {"const": "paper"}}}},
                {"properties": {"features": {"not": {"contains": {"const": "temperature"}}}}},
                {"properties": {"anchor_s": {"type": "null"}}},
            ]
        },
    ]
}


class TrainingParams(BaseModel):
    """Parameters of the method; the denoiser and σ search default to the paper's."""

    model_config = ConfigDict(extra="forbid", json_schema_extra=PARAMS_RULES)

    method: Method = Field(
        "auto",
        description=(
            "auto: per axis, the candidate that generalises best across the device's runs "
            "(docs/method.md §7); paper: a GRNN on `features`; cubic: the PX4-style cubic in "
            "temperature; offset: offset-only anchoring (needs anchor_s); identity: none. "
            "With anchor_s the named model is anchored."
        ),
    )
    wavelet: str = Field(
        "sym6",
        description="A discrete PyWavelets wavelet name.",
        json_schema_extra={"enum": WAVELETS},
    )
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
    features: list[Feature] = Field(
        ["t"],
        min_length=1,
        max_length=2,
        description="Inputs of method 'paper'.",
        json_schema_extra={"uniqueItems": True},
    )
    anchor_s: Annotated[float, Field(gt=0, le=MAX_SECONDS)] | None = Field(
        None, description="Turn-on anchoring window W in seconds (docs/method.md §7)."
    )

    @model_validator(mode="after")
    def _coherent(self) -> TrainingParams:
        if self.method == "offset" and self.anchor_s is None:
            raise ValueError("method 'offset' needs anchor_s")
        if self.method == "paper" and "temperature" in self.features and self.anchor_s:
            raise ValueError(
                "anchor_s applies to a GRNN on time alone and to the cubic: a GRNN on "
                "temperature predicts the drift itself"
            )
        if self.method != "paper" and self.features != ["t"]:
            raise ValueError(
                f"features name the inputs of method 'paper'; method {self.method!r} does not "
                "take them (the automatic choice weighs every input the runs qualify for)"
            )
        return self

    @field_validator("wavelet")
    @classmethod
    def _known_wavelet(cls, value: str) -> str:
        if value not in WAVELETS:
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

    run_ids: list[RunIdStr] | None = Field(
        None,
        min_length=1,
        description="Training runs (default: every run of the device).",
        json_schema_extra={"uniqueItems": True},
    )
    validation_run_id: RunIdStr | None = Field(
        None, description="A run of the device held out of training and evaluated on."
    )
    axes: list[Axis] | None = Field(
        None,
        min_length=1,
        description="Axes to model (default: every axis the runs share).",
        json_schema_extra={"uniqueItems": True},
    )
    activate: bool = Field(
        True,
        description="Make the new version the active one (unless the quality gate holds it back).",
    )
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
    metrics: dict[str, Any] = Field(description="The evaluation of docs/method.md §9.")
    gate: dict[str, Any] | None = Field(
        None,
        description=(
            "The quality gate: `passed` is false when a served model is worse than raw on its "
            "own leave-one-run-out median; such a version is not activated unless forced."
        ),
    )
    artifact_sha256: str
    library_versions: dict[str, str]
    job_id: str | None
    created_at: datetime


class ModelVersionPage(Page[ModelVersionOut]):
    """A page of model versions, newest first."""
