"""Bodies and answers of the model-version endpoints (docs/api.md "Models")."""

from __future__ import annotations

import math
from datetime import datetime
from typing import Annotated, Any, Literal

import pywt
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from models import params
from service.schemas.common import ID_PATTERN, Page
from service.schemas.runs import MAX_SECONDS

Axis = Literal[params.AXES]
Feature = Literal[params.FEATURES]
Method = Literal[params.METHODS]
#: The wavelets `wavelet` may name (the schema lists them).
WAVELETS = pywt.wavelist(kind="discrete")
#: A run id (uuid4 hex).
RunIdStr = Annotated[str, Field(pattern=ID_PATTERN)]

#: What a training request uses for every parameter it leaves out (`models.params`).
DEFAULT_PARAMS: dict[str, Any] = params.DEFAULTS
#: What the schema states across the params: `models.params.RULES`, each checked again by
#: `TrainingParams._coherent` with its message.
PARAMS_RULES: dict = {"allOf": [rule.schema for rule in params.RULES]}
_D = params.DEFAULTS


class TrainingParams(BaseModel):
    """Parameters of the method (`models.params`); the denoiser and σ search default to
    the paper's."""

    model_config = ConfigDict(extra="forbid", json_schema_extra=PARAMS_RULES)

    method: Method = Field(
        _D["method"],
        description=(
            "auto: per axis, the candidate that generalises best across the device's runs, "
            "on a ladder of nested candidates (docs/method.md §7); paper: a GRNN on "
            "`features`; constant: the training runs' mean offset; cubic: the polynomial of "
            "degree 3 in temperature (PX4's; ArduPilot's with anchor_s); offset: offset-only "
            "anchoring (needs anchor_s); identity: none. With anchor_s the named model is "
            "anchored."
        ),
    )
    wavelet: str = Field(
        _D["wavelet"],
        description="A discrete PyWavelets wavelet name.",
        json_schema_extra={"enum": WAVELETS},
    )
    level: int = Field(_D["level"], ge=1, le=12, description="Wavelet-packet decomposition depth.")
    alpha: float = Field(_D["alpha"], gt=1, le=100, description="Birgé–Massart sparsity parameter.")
    mode: Literal[params.MODES] = _D["mode"]
    best_basis: Literal[tuple(b for b in params.BEST_BASES if b)] | None = Field(
        _D["best_basis"], description="Best-basis cost, or null for the full level."
    )
    threshold: Literal[params.THRESHOLDS] = _D["threshold"]
    sigma: Annotated[float, Field(gt=0)] | Literal["auto"] = Field(
        _D["sigma"], description="GRNN spread, or 'auto' (leave-one-run-out selection)."
    )
    features: list[Feature] = Field(
        list(_D["features"]),
        min_length=1,
        max_length=2,
        description="Inputs of method 'paper'.",
        json_schema_extra={"uniqueItems": True},
    )
    anchor_s: Annotated[float, Field(gt=0, le=MAX_SECONDS)] | None = Field(
        _D["anchor_s"],
        description=(
            "Turn-on anchoring window W in seconds (docs/method.md §7); shorter than every "
            "run used."
        ),
    )

    @model_validator(mode="after")
    def _coherent(self) -> TrainingParams:
        values = self.model_dump()
        for rule in params.RULES:
            if rule.broken(values):
                raise ValueError(rule.message)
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
