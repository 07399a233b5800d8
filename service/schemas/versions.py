"""Bodies and answers of the model-version endpoints (docs/api.md "Models")."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationInfo, field_validator, model_validator

from models import params
from service.schemas.common import ID_PATTERN, Page

Axis = Literal[params.AXES]
Feature = Literal[params.FEATURES]
Method = Literal[params.METHODS]
#: A run id (uuid4 hex).
RunIdStr = Annotated[str, Field(pattern=ID_PATTERN)]

#: What a training request uses for every parameter it leaves out (`models.params`).
DEFAULT_PARAMS: dict[str, Any] = params.DEFAULTS
#: What the schema states across the params: `models.params.RULES`, each checked again by
#: `TrainingParams._coherent` with its message.
PARAMS_RULES: dict = {"allOf": [rule.schema for rule in params.RULES]}


def _param(name: str, **schema: Any) -> Any:
    """The field of parameter `name`: its default, description and bounds from its row of
    `models.params.PARAMETERS` (the values are checked by `TrainingParams._valid`, with
    the row's message)."""
    row = params.PARAMETERS[name]
    extra = {**row.schema(), **schema}
    default = list(row.default) if isinstance(row.default, list) else row.default
    return Field(default, description=row.description, json_schema_extra=extra or None)


def _number(name: str) -> Any:
    """The number branch of parameter `name` where the parameter also takes a word or null:
    the row's bounds on that branch."""
    return Annotated[float, Field(json_schema_extra=params.PARAMETERS[name].schema())]


def _described(name: str) -> Any:
    """The field of parameter `name` whose bounds are on its number branch (`_number`)."""
    row = params.PARAMETERS[name]
    return Field(row.default, description=row.description)


class TrainingParams(BaseModel):
    """Parameters of the method (`models.params`); the denoiser and σ search default to
    the paper's."""

    model_config = ConfigDict(extra="forbid", json_schema_extra=PARAMS_RULES)

    method: Method = _param("method")
    wavelet: str = _param("wavelet", enum=list(params.PARAMETERS["wavelet"].choices))
    level: int = _param("level")
    alpha: float = _param("alpha")
    mode: Literal[params.MODES] = _param("mode")
    best_basis: Literal[tuple(b for b in params.BEST_BASES if b)] | None = _param("best_basis")
    threshold: Literal[params.THRESHOLDS] = _param("threshold")
    sigma: _number("sigma") | Literal["auto"] = _described("sigma")
    features: list[Feature] = _param("features", minItems=1, maxItems=2, uniqueItems=True)
    anchor_s: _number("anchor_s") | None = _described("anchor_s")

    @field_validator("*", mode="before")
    @classmethod
    def _valid(cls, value: Any, info: ValidationInfo) -> Any:
        """Each value against its row of the table: the message every door gives."""
        why = params.PARAMETERS[info.field_name].problem(value)
        if why is not None:
            raise ValueError(why)
        return value

    @model_validator(mode="after")
    def _coherent(self) -> TrainingParams:
        values = self.model_dump()
        for rule in params.RULES:
            if rule.broken(values):
                raise ValueError(rule.message)
        return self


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
