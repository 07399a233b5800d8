"""Run upload body (exactly as docs/api.md "Runs") and the run answers."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field

# The bounds of a sample's numbers (service.samples.bounds, which uploads, /compensate and
# streams check them with), stated here in the schema.
from service.samples.bounds import MAX_READING, MAX_SECONDS, MAX_TEMPERATURE_C, MIN_TEMPERATURE_C

Axis = Literal["x", "y", "z"]
Unit = Literal["g", "mg", "m/s2", "lsb"]
LSB_PER_G = (1e-3, 1e9)
SAMPLE_RATE_HZ = (1e-3, 1e5)

# allow_inf_nan=False: the string "NaN" (which pydantic would read as a float) is refused as
# not finite, before the bounds are checked
Reading = Annotated[float, Field(ge=-MAX_READING, le=MAX_READING, allow_inf_nan=False)]
Seconds = Annotated[float, Field(ge=-MAX_SECONDS, le=MAX_SECONDS, allow_inf_nan=False)]
Celsius = Annotated[float, Field(ge=MIN_TEMPERATURE_C, le=MAX_TEMPERATURE_C, allow_inf_nan=False)]
Samples = Annotated[list[Reading], Field(min_length=1)]


def lsb_problem(unit: str, lsb_per_g: float | None) -> str | None:
    """Why `lsb_per_g` does not go with `unit` (it is given with unit lsb and only then),
    None when it does: the rule of a run body, the CSV upload's query and a stream's start
    (`lsb_rule` states it in the schema)."""
    if unit == "lsb" and lsb_per_g is None:
        return "required when unit is 'lsb'"
    if unit != "lsb" and lsb_per_g is not None:
        return "only allowed with unit 'lsb'"
    return None


def lsb_rule(absent: dict) -> dict:
    """The schema of `lsb_per_g` with unit lsb and only then, for an object whose `unit`
    defaults to mg: a run body, and the CSV upload's query (`absent`: how each says it has
    no `lsb_per_g`, a body with null or without, a query without)."""
    without: dict = {"properties": {"unit": {"not": {"const": "lsb"}}}}
    for keyword, value in absent.items():
        without[keyword] = {**without.get(keyword, {}), **value}
    return {
        "anyOf": [
            {
                "required": ["unit", "lsb_per_g"],
                "properties": {"unit": {"const": "lsb"}, "lsb_per_g": {"type": "number"}},
            },
            without,
        ]
    }


#: What the schema states beyond each field (docs/api.md "Runs"): one time base, `sample_rate_hz`
#: (with `t0_s`) or `t_s`, each branch saying the other's fields are null or absent (so that
#: a body with both is outside the schema, as it is outside the service); `lsb_per_g` with
#: unit lsb and only then. (That every axis, `t_s` and `temperature_c` have one value per
#: sample, that `t_s` increases and that `reference` names axes of `axes`, JSON Schema
#: cannot state: 422.)
RUN_RULES: dict = {
    "allOf": [
        {
            "oneOf": [
                {
                    "required": ["sample_rate_hz"],
                    "properties": {"sample_rate_hz": {"type": "number"}, "t_s": {"type": "null"}},
                },
                {
                    "required": ["t_s"],
                    "properties": {
                        "t_s": {"type": "array"},
                        "sample_rate_hz": {"type": "null"},
                        "t0_s": {"enum": [0, None]},
                    },
                },
            ]
        },
        lsb_rule({"properties": {"lsb_per_g": {"type": "null"}}}),
    ]
}


class RunUpload(BaseModel):
    """A run: samples of a device lying still with a known input.

    Give either `sample_rate_hz` (with `t0_s`, default 0) or `t_s` (one strictly increasing
    timestamp per sample, seconds since power-on).
    """

    model_config = ConfigDict(extra="forbid", json_schema_extra=RUN_RULES)

    sample_rate_hz: float | None = Field(
        default=None, ge=SAMPLE_RATE_HZ[0], le=SAMPLE_RATE_HZ[1], description="samples per second"
    )
    t0_s: Seconds | None = Field(
        default=None,
        description="seconds since power-on of the first sample (with sample_rate_hz; default 0)",
    )
    t_s: Annotated[list[Seconds], Field(min_length=1)] | None = Field(
        default=None, description="one timestamp per sample (s since power-on), increasing"
    )
    unit: Unit = Field(default="mg", description="unit of `axes` and `reference`")
    lsb_per_g: float | None = Field(
        default=None, ge=LSB_PER_G[0], le=LSB_PER_G[1], description="only and always with unit lsb"
    )
    axes: dict[Axis, Samples] = Field(
        min_length=1, max_length=3, description="1-3 axes (x, y, z) of equal length"
    )
    reference: dict[Axis, Reading] | None = Field(
        default=None, description="true input per axis in `unit` (default 0)"
    )
    temperature_c: Celsius | Annotated[list[Celsius], Field(min_length=1)] | None = Field(
        default=None, description="°C: one value for the run or one per sample"
    )
    label: str | None = Field(default=None, max_length=200)
    recorded_at: datetime | None = None


class AxisStats(BaseModel):
    """Statistics of one axis's drift (measured − reference) in mg."""

    mean_mg: float
    std_mg: float = Field(description="population standard deviation (ddof = 0)")
    max_abs_mg: float


class RunOut(BaseModel):
    """A stored run (metadata; samples via `/samples`)."""

    id: str
    serial: str
    n_samples: int
    duration_s: float = Field(description="t_s[-1] - t_s[0] (0 for a single sample)")
    axes: list[str]
    sha256: str = Field(description="sha256 of the canonical content (same for JSON and CSV)")
    stats: dict[str, AxisStats]
    created_at: datetime
    unit: str
    lsb_per_g: float | None = None
    sample_rate_hz: float | None = None
    t0_s: float | None = None
    reference: dict[str, float]
    has_temperature: bool
    label: str | None = None
    recorded_at: datetime | None = None


class SamplesOut(BaseModel):
    """Samples of one axis in mg, for plots.

    With at most `max_points` samples they are returned as they are (`values`); beyond,
    they are cut into `max_points // 2` buckets and each gives its first time (`t_s`) and
    the `min` and `max` of its values (the envelope), `values` being null.
    """

    run_id: str
    serial: str
    axis: str
    unit: Literal["mg"] = "mg"
    n_samples: int
    downsampled: bool
    bucket_size: int = Field(description="samples per bucket (1 when not downsampled)")
    t_s: list[float]
    values: list[float] | None = None
    min: list[float] | None = None
    max: list[float] | None = None
