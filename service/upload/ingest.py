"""Run ingestion: validate an upload into a canonical run, hash it, encode its samples."""

from __future__ import annotations

import hashlib
import io
import math
import warnings
from datetime import UTC
from typing import Any

import numpy as np
from pydantic import ValidationError

from models.units import to_mg
from service.platform.errors import ProblemError, validation_problem
from service.platform.settings import Settings
from service.samples.bounds import CELSIUS, READING, SECONDS, Bound, first_outside
from service.schemas.runs import RunUpload, lsb_problem
from service.upload.run_data import AXES, CanonicalRun

_HASH_VERSION = b"driftcomp-run-v1\0"


def _bad(loc: list[Any], msg: str) -> ProblemError:
    return validation_problem([{"loc": loc, "msg": msg}])


def _bounded_array(values: Any, loc: list[Any], bound: Bound) -> np.ndarray:
    """`values` as float64, each within `bound` (so finite): the schema's item bounds,
    checked here too because CSV and streamed JSON bodies skip per-number validation, with
    the stream's own check (service.samples.bounds)."""
    try:
        arr = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise _bad(loc, "must be numbers") from exc
    if arr.ndim != 1:
        raise _bad(loc, "must be a flat list of numbers")
    bad = first_outside(arr, bound)
    if bad is not None:
        raise _bad([*loc, bad], f"must be {bound.rule}")
    return arr


def _finite_scalar(value: float | None, loc: list[Any]) -> float | None:
    if value is not None and not math.isfinite(value):
        raise _bad(loc, "must be a finite number")
    return value


def canonicalize(
    upload: RunUpload, settings: Settings, max_samples: int | None = None
) -> CanonicalRun:
    """Validate `upload` into a `CanonicalRun` with its sha256 and stats.

    422 problem for inconsistent input (timing, lengths, non-finite numbers, units);
    413 problem when the run has more than `max_samples` samples (default
    `settings.max_samples_per_run`).
    """
    limit = settings.max_samples_per_run if max_samples is None else max_samples
    axes = [a for a in AXES if a in upload.axes]
    lengths = {a: len(upload.axes[a]) for a in axes}
    n = lengths[axes[0]]
    if n > limit:
        raise ProblemError(413, "Payload Too Large", f"{n} samples per axis; the limit is {limit}")
    if n == 0:
        raise _bad(["body", "axes", axes[0]], "needs at least one sample")
    if len(set(lengths.values())) != 1:
        raise _bad(["body", "axes"], f"axes must have equal lengths, got {lengths}")

    why = lsb_problem(upload.unit, upload.lsb_per_g)
    if why is not None:
        raise _bad(["body", "lsb_per_g"], why)
    lsb_per_g = _finite_scalar(upload.lsb_per_g, ["body", "lsb_per_g"])

    t0_s = _finite_scalar(upload.t0_s, ["body", "t0_s"])
    rate = _finite_scalar(upload.sample_rate_hz, ["body", "sample_rate_hz"])
    if (rate is None) == (upload.t_s is None):
        raise _bad(["body"], "give exactly one of sample_rate_hz and t_s")
    if upload.t_s is not None:
        if t0_s not in (None, 0.0):
            raise _bad(["body", "t0_s"], "only with sample_rate_hz (t_s gives the times)")
        t0_s = None
        t_s = _bounded_array(upload.t_s, ["body", "t_s"], SECONDS)
        if t_s.shape[0] != n:
            raise _bad(["body", "t_s"], f"has {t_s.shape[0]} timestamps for {n} samples")
        if n > 1 and not (np.diff(t_s) > 0).all():
            bad = int(np.flatnonzero(np.diff(t_s) <= 0)[0]) + 1
            raise _bad(["body", "t_s", bad], "timestamps must be strictly increasing")
    else:
        t0_s = 0.0 if t0_s is None else t0_s
        t_s = t0_s + np.arange(n, dtype=np.float64) / rate
        if n > 1 and not (np.diff(t_s) > 0).all():
            raise _bad(["body", "sample_rate_hz"], "too high for t0_s: times do not increase")
        last = first_outside(t_s[-1:], SECONDS)  # the times a stream would refuse, too
        if last is not None:
            raise _bad(
                ["body", "sample_rate_hz"],
                f"too low for {n} samples from t0_s: the last time {t_s[-1]:g} s is not "
                f"{SECONDS.rule}",
            )

    values = {a: _bounded_array(upload.axes[a], ["body", "axes", a], READING) for a in axes}
    reference = {a: 0.0 for a in axes}
    for a, v in (upload.reference or {}).items():
        if a not in values:
            raise _bad(["body", "reference", a], "no such axis in axes")
        reference[a] = float(_finite_scalar(v, ["body", "reference", a]))

    temperature = None
    if isinstance(upload.temperature_c, list | np.ndarray):
        temperature = _bounded_array(upload.temperature_c, ["body", "temperature_c"], CELSIUS)
        if temperature.shape[0] != n:
            raise _bad(
                ["body", "temperature_c"], f"has {temperature.shape[0]} values for {n} samples"
            )
    elif upload.temperature_c is not None:
        temp = _finite_scalar(upload.temperature_c, ["body", "temperature_c"])
        temperature = np.full(n, temp, dtype=np.float64)

    recorded_at = upload.recorded_at
    if recorded_at is not None and recorded_at.tzinfo is None:
        recorded_at = recorded_at.replace(tzinfo=UTC)

    axes_mg = {a: to_mg(values[a], upload.unit, lsb_per_g) for a in axes}
    reference_mg = {a: float(to_mg(np.float64(reference[a]), upload.unit, lsb_per_g)) for a in axes}
    run = CanonicalRun(
        t_s=t_s,
        values=values,
        axes_mg=axes_mg,
        reference=reference,
        reference_mg=reference_mg,
        temperature_c=temperature,
        unit=upload.unit,
        lsb_per_g=lsb_per_g,
        sample_rate_hz=rate,
        t0_s=t0_s,
        label=upload.label,
        recorded_at=recorded_at,
    )
    run.sha256 = content_sha256(run)
    run.stats = drift_stats(run)
    return run


def content_sha256(run: CanonicalRun) -> str:
    """sha256 of the canonical content: t_s, per sorted axis its mg values and reference,
    and the per-sample temperature (or none), all little-endian float64."""
    h = hashlib.sha256(_HASH_VERSION)
    h.update(np.ascontiguousarray(run.t_s, dtype="<f8").tobytes())
    for a in sorted(run.axes_mg):
        h.update(b"axis:" + a.encode() + b"\0")
        h.update(np.ascontiguousarray(run.axes_mg[a], dtype="<f8").tobytes())
        h.update(np.float64(run.reference_mg[a]).astype("<f8").tobytes())
    if run.temperature_c is None:
        h.update(b"temperature:none")
    else:
        h.update(b"temperature:")
        h.update(np.ascontiguousarray(run.temperature_c, dtype="<f8").tobytes())
    return h.hexdigest()


def drift_stats(run: CanonicalRun) -> dict[str, dict[str, float]]:
    """Per axis: mean, population std and max |.| of the drift (measured − reference) in mg."""
    out = {}
    for a in run.axes:
        drift = run.axes_mg[a] - run.reference_mg[a]
        out[a] = {
            "mean_mg": float(drift.mean()),
            "std_mg": float(drift.std()),
            "max_abs_mg": float(np.abs(drift).max()),
        }
    return out


# --- CSV ---------------------------------------------------------------------------------


def _csv_error(msg: str, loc: list[Any] | None = None) -> ProblemError:
    return _bad(loc or ["body"], msg)


def parse_csv(
    raw: bytes,
    *,
    unit: str = "mg",
    lsb_per_g: float | None = None,
    reference: dict[str, float] | None = None,
    label: str | None = None,
) -> RunUpload:
    """A CSV body (header `t_s,<axes…>[,temp_c]`, one row per sample) as a `RunUpload`."""
    text = raw.replace(b"\r\n", b"\n").replace(b"\r", b"\n").strip()
    if text.startswith(b"\xef\xbb\xbf"):
        text = text[3:]
    header, sep, body = text.partition(b"\n")
    names = [c.strip() for c in header.split(b",")]
    if not names or names[0] != b"t_s":
        raise _csv_error("the header must start with t_s", ["body", "header"])
    has_temp = names[-1] == b"temp_c"
    axis_names = names[1:-1] if has_temp else names[1:]
    axes = [a.decode("ascii", "replace") for a in axis_names]
    if not 1 <= len(axes) <= 3 or any(a not in AXES for a in axes) or len(set(axes)) != len(axes):
        raise _csv_error(
            "header: t_s, then 1-3 distinct axes among x, y, z, then optionally temp_c",
            ["body", "header"],
        )
    if not sep or not body.strip():
        raise _csv_error("no data rows", ["body"])
    ncols = len(names)
    data = _parse_csv_numbers(body, ncols)
    fields: dict[str, Any] = {
        "t_s": data[:, 0],
        "axes": {a: data[:, i + 1] for i, a in enumerate(axes)},
        "unit": unit,
        "lsb_per_g": lsb_per_g,
        "reference": reference or None,
        "label": label,
    }
    if has_temp:
        fields["temperature_c"] = data[:, -1]
    return _upload_from_arrays(fields)


def _parse_csv_numbers(body: bytes, ncols: int) -> np.ndarray:
    """The rows of `body` as an (n, ncols) float64 array; 422 on ragged rows or non-numbers.

    numpy's C `loadtxt` (numpy >= 1.23) measured fastest here: ~0.8 s for 1 M rows x 4.
    """
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            data = np.loadtxt(
                io.BytesIO(body), delimiter=",", dtype=np.float64, comments=None, ndmin=2
            )
    except ValueError as exc:
        raise _csv_error(f"bad data row: {str(exc).split(';')[0]}") from None
    if data.shape[1] != ncols:
        raise _csv_error(f"expected {ncols} values per row, got {data.shape[1]}")
    return data


def _upload_from_arrays(fields: dict[str, Any]) -> RunUpload:
    """A `RunUpload` whose list fields are numpy arrays (skips per-float validation)."""
    try:
        scalar = RunUpload.model_validate(
            {
                "t_s": [0.0],
                "axes": {a: [0.0] for a in fields["axes"]},
                "unit": fields["unit"],
                "lsb_per_g": fields["lsb_per_g"],
                "reference": fields["reference"],
                "label": fields["label"],
            }
        )
    except ValidationError as exc:
        errors = [{**e, "loc": ["query", *e["loc"]]} for e in exc.errors()]
        raise validation_problem(errors) from None
    return scalar.model_copy(
        update={
            "t_s": fields["t_s"],
            "axes": fields["axes"],
            "temperature_c": fields.get("temperature_c"),
        }
    )
