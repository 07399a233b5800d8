"""Training of a model version: load runs → selection and evaluation → fit → persist.

`check_request` checks a training request against the device's runs at POST time (404 for a
run it does not have, 409 when its runs cannot satisfy the request; nothing written).
`train_job` does the work of one claimed job: it reads the runs in a short session, fits and
evaluates with no session open (reporting its progress on the job),
then allocates the version number, inserts the immutable ModelVersion, activates it unless
the quality gate holds it back, and marks the job succeeded in ONE transaction.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import logging
import platform
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import UTC, datetime
from typing import Any

import numpy as np
import pywt
import scipy
import sklearn
from sqlalchemy.orm import Session, sessionmaker

from models import params as training_params
from models.candidates import CANDIDATES, method_candidate
from models.drift import DriftModel, Run
from models.evaluation import fit_and_evaluate as evaluate_fit
from models.selection import named_problem
from service.platform.db import session_scope
from service.platform.errors import ProblemError
from service.platform.tables import Device
from service.queries import devices as device_queries
from service.queries import jobs as job_queries
from service.queries import runs as run_queries
from service.queries import versions as version_queries
from service.schemas.versions import TrainingRequest
from service.upload.run_data import decode_temperature, to_engine_run

log = logging.getLogger(__name__)


class LeaseLost(RuntimeError):
    """The worker's lease on a job expired and another worker took it over."""


def merged_params(request: TrainingRequest) -> dict[str, Any]:
    """The request's params over the defaults (the paper's method)."""
    return training_params.check(request.params.model_dump(mode="json"))


def library_versions() -> dict[str, str]:
    """Versions of what produced an artifact (stored with every model version)."""
    try:
        own = importlib.metadata.version("driftcomp")
    except importlib.metadata.PackageNotFoundError:  # pragma: no cover - source checkout
        own = "unknown"
    return {
        "numpy": np.__version__,
        "pywt": pywt.__version__,
        "sklearn": sklearn.__version__,
        "scipy": scipy.__version__,
        "driftcomp": own,
        "python": platform.python_version(),
    }


@dataclass
class _RunInfo:
    id: str
    axes: list[str]
    has_temperature: bool
    n_samples: int
    duration_s: float
    stats: dict[str, dict[str, float]]  # per axis, of the drift in mg (`ingest.drift_stats`)


def _device_runs(session: Session, device_id: int) -> dict[str, _RunInfo]:
    rows = run_queries.run_summaries(session, device_id)
    return {
        r.id: _RunInfo(
            r.id, list(r.axes), bool(r.has_temperature), r.n_samples, r.duration_s, r.stats or {}
        )
        for r in rows
    }


def _not_found(detail: str, loc: list) -> ProblemError:
    """404: the request names a run the device does not have."""
    return ProblemError(404, "Not Found", detail, errors=[{"loc": loc, "msg": detail}])


def _conflict(detail: str, loc: list) -> ProblemError:
    """409: the request is well formed, but the device's runs cannot satisfy it (too few,
    too short, without the axes or the temperature it asks for)."""
    return ProblemError(
        409, "Runs do not fit the request", detail, errors=[{"loc": loc, "msg": detail}]
    )


def resolve_plan(
    session: Session, device: Device, request: TrainingRequest
) -> tuple[list[str], str | None, list[str]]:
    """(training run ids, validation run id, axes) of a request, or a 404/409 ProblemError.

    Checks that the runs exist on this device, that the validation run is one of its runs
    (and is left out of training), that the axes are shared by every run used, that
    temperature is present when a feature needs it, that runs are long enough, that
    anchor_s is shorter than every run used, that no run used is constant on an axis (its
    noise level is zero) unless the threshold is off, and that the training runs can give
    a named method what it needs (`models.selection.named_problem`: two runs for an
    anchored form, temperature at enough levels for the cubic); 409 otherwise.
    """
    runs = _device_runs(session, device.id)
    if request.run_ids is not None:
        unknown = [(i, rid) for i, rid in enumerate(request.run_ids) if rid not in runs]
        if unknown:
            i, rid = unknown[0]
            raise _not_found(
                f"run {rid!r} is not a run of device {device.serial!r}", ["body", "run_ids", i]
            )
        train_ids = list(request.run_ids)
    else:
        train_ids = sorted(runs, key=lambda rid: rid)
    validation = request.validation_run_id
    if validation is not None:
        if validation not in runs:
            raise _not_found(
                f"run {validation!r} is not a run of device {device.serial!r}",
                ["body", "validation_run_id"],
            )
        train_ids = [rid for rid in train_ids if rid != validation]
    if not train_ids:
        raise _conflict(f"device {device.serial!r} has no runs to train on", ["body", "run_ids"])
    used = [runs[rid] for rid in train_ids] + ([runs[validation]] if validation else [])
    common = set(used[0].axes)
    for info in used[1:]:
        common &= set(info.axes)
    if request.axes is None:
        axes = [a for a in ("x", "y", "z") if a in common]
        if not axes:
            raise _conflict("the runs share no axis", ["body", "axes"])
    else:
        axes = list(request.axes)
        missing = [a for a in axes if a not in common]
        if missing:
            raise _conflict(
                f"axis {missing[0]!r} is missing from at least one of the runs used",
                ["body", "axes"],
            )
    params = request.params
    if training_params.needs_temperature(params.model_dump()):
        lacking = [info.id for info in used if not info.has_temperature]
        if lacking:
            raise _conflict(
                f"method {params.method!r} with temperature needs runs that carry it; run "
                f"{lacking[0]!r} has none",
                ["body", "params", "method" if params.method == "cubic" else "features"],
            )
    try:
        training_params.check_anchor(params.anchor_s, [info.duration_s for info in used])
    except ValueError as exc:
        raise _conflict(str(exc), ["body", "params", "anchor_s"]) from None
    min_len = pywt.Wavelet(request.params.wavelet).dec_len
    short = [info.id for info in used if info.n_samples < min_len]
    if short:
        raise _conflict(
            f"run {short[0]!r} is shorter than one filter of {request.params.wavelet} "
            f"({min_len} samples)",
            ["body", "run_ids"],
        )
    if request.params.threshold != "none":
        flat = [(info.id, a) for info in used for a in axes if _constant(info, a)]
        if flat:
            rid, axis = flat[0]
            raise _conflict(
                f"run {rid!r} is constant on axis {axis!r} (its drift's std is 0 mg): the "
                "denoiser's threshold needs the sensor's noise to estimate it; train on runs "
                "that hold it, or with params.threshold 'none'",
                ["body", "run_ids"],
            )
    why = _named_problem(session, request, train_ids)
    if why is not None:
        raise _conflict(
            f"method {params.method!r} cannot be fitted on these runs: {why}",
            ["body", "params", "method"],
        )
    return train_ids, validation, axes


def _constant(info: _RunInfo, axis: str) -> bool:
    """Whether a run's axis holds one value throughout: its noise level is zero, which the
    Birgé–Massart threshold cannot be estimated from (models.wavelet refuses it in the
    fit; here it is known from the stored stats before a job is queued)."""
    stats = info.stats.get(axis)
    return stats is not None and stats.get("std_mg") == 0.0


def _named_problem(session: Session, request: TrainingRequest, train_ids: list[str]) -> str | None:
    """Why the method the request names cannot be fitted on its training runs (None: nothing
    known before the fit rules it out); a polynomial's runs' temperatures are read for it."""
    params = request.params
    if params.method == "auto":
        return None
    try:
        named = method_candidate(params.method, params.features, params.anchor_s is not None)
    except ValueError:  # an incoherent method is the schema's to refuse (422)
        return None
    temperatures: list[np.ndarray | None] = [None] * len(train_ids)
    if CANDIDATES[named].shape == "polynomial":
        temperatures = []
        for rid in train_ids:
            stored = run_queries.get_run_data(session, rid)
            if stored is None:  # deleted since the runs were listed
                raise _not_found(f"run {rid!r} was deleted", ["body", "run_ids"])
            temperatures.append(decode_temperature(stored.data))
    return named_problem(named, temperatures)


def check_request(session: Session, device: Device, request: TrainingRequest) -> None:
    """Check `request` against the device's runs; raises a 404/409 ProblemError."""
    resolve_plan(session, device, request)


@dataclass
class TrainingInput:
    """Everything a fit needs, read from the database."""

    job_id: str
    device_id: int
    serial: str
    runs: list[Run]
    run_refs: list[dict[str, str]]
    validation: Run | None
    validation_run_id: str | None
    axes: list[str]
    params: dict[str, Any]
    activate: bool


@dataclass
class TrainingOutput:
    """A fitted, evaluated model ready to be stored."""

    params: dict[str, Any]
    axes: list[str]
    metrics: dict[str, Any]
    gate: dict[str, Any]
    artifact: bytes
    artifact_sha256: str
    library_versions: dict[str, str] = field(default_factory=library_versions)


def _load_runs(session: Session, ids: list[str]) -> dict[str, tuple[Run, str]]:
    rows = run_queries.runs_with_data(session, ids)
    return {rec.id: (to_engine_run(rec, data), rec.sha256) for rec, data in rows}


def load_input(session: Session, job_id: str) -> TrainingInput:
    """Read the job's request and its runs (validated again: data may have changed)."""
    found = job_queries.get_job(session, job_id)
    if found is None:
        raise LookupError(f"job {job_id} does not exist")
    job = found[0]
    device = device_queries.device_by_id(session, job.device_id)
    request = TrainingRequest.model_validate(job.request)
    try:
        train_ids, validation_id, axes = resolve_plan(session, device, request)
    except ProblemError as exc:
        raise ValueError(exc.detail) from exc
    loaded = _load_runs(session, train_ids + ([validation_id] if validation_id else []))
    return TrainingInput(
        job_id=job_id,
        device_id=device.id,
        serial=device.serial,
        runs=[loaded[rid][0] for rid in train_ids],
        run_refs=[{"id": rid, "sha256": loaded[rid][1]} for rid in train_ids],
        validation=loaded[validation_id][0] if validation_id else None,
        validation_run_id=validation_id,
        axes=axes,
        params=merged_params(request),
        activate=request.activate,
    )


def version_gate(metrics: dict[str, Any]) -> dict[str, Any]:
    """The version's quality gate: it passes when every axis's does (docs/method.md §7)."""
    axes = {axis: entry["gate"] for axis, entry in metrics["axes"].items()}
    failed = [axis for axis, gate in axes.items() if not gate["passed"]]
    if failed:
        reason = "held back: " + "; ".join(f"axis {a}: {axes[a]['reason']}" for a in failed)
    else:
        reason = "every axis is at least as good as raw on its leave-one-run-out median"
    return {"passed": not failed, "reason": reason, "axes": axes}


def fit_and_evaluate(
    inp: TrainingInput, progress: Callable[[str, float], None] | None = None
) -> TrainingOutput:
    """Choose, fit and evaluate (docs/method.md §7, §9): one engine per axis serves both the
    fit and the nested evaluation, so every run is denoised and searched once."""
    model = DriftModel(**inp.params, axes=inp.axes)
    metrics = evaluate_fit(model, inp.runs, inp.validation, progress)
    metrics["params"] = dict(inp.params)
    summary = model.summary()
    params = dict(inp.params)
    params.update({k: v for k, v in summary.items() if k != "params"})
    params["axes"] = list(model.axes_)
    artifact = model.to_bytes()
    return TrainingOutput(
        params=params,
        axes=list(model.axes_),
        metrics=metrics,
        gate=version_gate(metrics),
        artifact=artifact,
        artifact_sha256=hashlib.sha256(artifact).hexdigest(),
    )


def persist(session: Session, inp: TrainingInput, out: TrainingOutput, worker_id: str) -> int:
    """Allocate the version, insert it, activate it (when asked and the quality gate lets
    it), finish the job: one transaction.

    Raises LeaseLost (the caller rolls back) when the job is no longer this worker's.
    """
    device = device_queries.device_by_id(session, inp.device_id, for_update=True)
    now = datetime.now(UTC)
    version = version_queries.add_version(
        session,
        device,
        params=out.params,
        axes=out.axes,
        training_runs=inp.run_refs,
        validation_run_id=inp.validation_run_id,
        metrics=out.metrics,
        artifact=out.artifact,
        artifact_sha256=out.artifact_sha256,
        library_versions=out.library_versions,
        job_id=inp.job_id,
        created_at=now,
        gate=out.gate,
    )
    if device_queries.activated_by_training(inp.activate, out.gate):
        device_queries.activate(session, device, version)  # the notice leaves with the commit
    session.flush()
    if not job_queries.finish(
        session, inp.job_id, worker_id, now, status="succeeded", model_version=version
    ):
        raise LeaseLost(f"job {inp.job_id} is no longer held by {worker_id}")
    return version


def train_job(
    factory: sessionmaker,
    job_id: str,
    worker_id: str,
    *,
    lease_ok: Callable[[], bool] = lambda: True,
    delay_s: float = 0.0,
) -> int:
    """Train the claimed job `job_id`; returns the new version number.

    Raises on failure (the caller marks the job failed); no session is open during the fit.
    `delay_s` (settings.training_delay_s, fault-injection tests only) makes the fit last at
    least that long, so a test can kill a worker in the middle of it.
    """
    with session_scope(factory) as session:
        inp = load_input(session, job_id)
    log.info(
        "training job %s: serial=%s runs=%d axes=%s",
        job_id,
        inp.serial,
        len(inp.runs),
        ",".join(inp.axes),
    )
    if delay_s > 0:
        time.sleep(delay_s)
    out = fit_and_evaluate(inp, ProgressReporter(factory, job_id, worker_id))
    if not lease_ok():
        raise LeaseLost(f"job {job_id}: lease lost during the fit")
    with session_scope(factory) as session:
        version = persist(session, inp, out, worker_id)
    log.info(
        "job %s succeeded: serial=%s model_version=%d active=%s (%s)",
        job_id,
        inp.serial,
        version,
        device_queries.activated_by_training(inp.activate, out.gate),
        out.gate["reason"],
    )
    return version


class ProgressReporter:
    """Writes a job's (stage, fraction) to its row, at most every `interval_s` (a fit
    reports far more often than is worth a write)."""

    def __init__(
        self, factory: sessionmaker, job_id: str, worker_id: str, interval_s: float = 0.5
    ) -> None:
        self.factory, self.job_id, self.worker_id = factory, job_id, worker_id
        self.interval_s = interval_s
        self._last = 0.0

    def __call__(self, stage: str, fraction: float) -> None:
        now = time.monotonic()
        if now - self._last < self.interval_s:
            return
        self._last = now
        try:
            with session_scope(self.factory) as session:
                job_queries.report_progress(
                    session, self.job_id, self.worker_id, {"stage": stage, "fraction": fraction}
                )
        except Exception:  # progress is informative: a hiccup must not fail the fit
            log.debug("job %s: progress not written", self.job_id, exc_info=True)


__all__ = [
    "LeaseLost",
    "TrainingInput",
    "TrainingOutput",
    "check_request",
    "fit_and_evaluate",
    "library_versions",
    "load_input",
    "merged_params",
    "persist",
    "resolve_plan",
    "train_job",
    "version_gate",
]
