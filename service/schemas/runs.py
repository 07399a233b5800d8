"""Run upload body (exactly as API.md "Runs") and the run answers."""

from __future__ import annotations

from datetime import datetime
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

Axis = Literal["x", "y", "z"]
Unit = Literal["g", "mg", "m/s2", "lsb"]


class RunUpload(BaseModel):
    """A run: samples of a device lying still with a known input.

    Give either `sample_rate_hz` (with `t0_s`, default 0) or `t_s` (one strictly increasing
    timestamp per sample, seconds since power-on).
    """

    model_config = ConfigDict(extra="forbid")

    sample_rate_hz: float | None = Field(default=None, gt=0, description="samples per second")
    t0_s: float | None = Field(
        default=None,
        description="seconds since power-on of the first sample (with sample_rate_hz; default 0)",
    )
    t_s: list[float] | None = Field(
        default=None, description="one timestamp per sample (s since power-on), increasing"
    )
    unit: Unit = Field(default="mg", description="unit of `axes` and `reference`")
    lsb_per_g: float | None = Field(default=None, gt=0, description="required when unit is lsb")
    axes: dict[Axis, list[float]] = Field(
        min_length=1, max_length=3, description="1-3 axes (x, y, z) of equal length"
    )
    reference: dict[Axis, float] | None = Field(
        default=None, description="true input per axis in `unit` (default 0)"
    )
    temperature_c: float | list[float] | None = Field(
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
