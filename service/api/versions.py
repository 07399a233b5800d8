"""Model versions: train (`POST …/models`), list, read, activate (docs/api.md "Models")."""

from __future__ import annotations

import logging
import time
from typing import Annotated

from fastapi import APIRouter, Body, Query, Request, Response
from fastapi.responses import JSONResponse

from service.api.links import SERIAL, link, to_version
from service.api.params import Serial, Version
from service.platform.auth import ModelsWriteKey, ReadKey
from service.platform.db import SessionDep, session_scope
from service.platform.errors import ProblemError
from service.platform.tables import Device, Job, ModelVersion
from service.queries import jobs as job_queries
from service.queries import versions as queries
from service.schemas.common import MAX_VERSION, Limit, VersionCursor
from service.schemas.jobs import JobAccepted, JobRef
from service.schemas.versions import ModelVersionOut, ModelVersionPage, TrainingRequest
from service.serving.notify import Activation, publish
from service.training.fit import check_request
from service.training.jobs import count_job, enqueue_training

log = logging.getLogger(__name__)
router = APIRouter(tags=["models"])

#: ?wait=true never waits longer than this, whatever the settings say (docs/api.md: up to 60 s).
MAX_WAIT_S = 60.0


def job_url(job_id: str) -> str:
    """The path of a job's resource."""
    return f"/v1/jobs/{job_id}"


def version_out(mv: ModelVersion, serial: str, active_version: int | None) -> ModelVersionOut:
    """The API shape of a stored model version."""
    return ModelVersionOut(
        serial=serial,
        version=mv.version,
        status=mv.status,
        active=mv.version == active_version,
        params=mv.params,
        axes=mv.axes,
        training_runs=mv.training_runs,
        validation_run_id=mv.validation_run_id,
        metrics=mv.metrics,
        gate=mv.gate,
        artifact_sha256=mv.artifact_sha256,
        library_versions=mv.library_versions,
        job_id=mv.job_id,
        created_at=mv.created_at,
    )


def get_device(session, serial: str) -> Device:
    """The device `serial`, or a 404 problem."""
    device = queries.device_by_serial(session, serial)
    if device is None:
        raise ProblemError(404, "Not Found", f"device {serial!r} does not exist")
    return device


def _job_ref(job: Job) -> JobRef:
    return JobRef(id=job.id, status=job.status, url=job_url(job.id), error=job.error)


def _wait_for(request: Request, job_id: str, timeout_s: float) -> Job:
    """Poll the job (fresh sessions) until it is finished or `timeout_s` has passed."""
    deadline = time.monotonic() + timeout_s
    factory = request.app.state.session_factory
    delay = 0.05
    while True:
        with session_scope(factory) as session:
            found = job_queries.get_job(session, job_id)
        job = found[0]
        if job.status in ("succeeded", "failed") or time.monotonic() >= deadline:
            return job
        time.sleep(min(delay, max(0.0, deadline - time.monotonic())))
        delay = min(delay * 1.5, 0.5)


@router.post(
    "/v1/devices/{serial}/models",
    operation_id="trainModel",
    status_code=202,
    response_model=JobAccepted,
    responses={
        201: {
            "model": ModelVersionOut,
            "description": "?wait=true and training done",
            "links": to_version(SERIAL, "$response.body#/version"),
        },
        202: {
            "description": "the job, queued or running",
            "links": {"GetJob": link("getJob", "the job", job_id="$response.body#/job/id")},
        },
        404: {"description": "unknown device, or a run it does not have"},
        409: {
            "description": "the device's runs cannot satisfy the request (none, too short, "
            "without the axes or the temperature it asks for)"
        },
    },
    summary="Train a new model version (a job)",
)
def train(
    serial: Serial,
    request: Request,
    session: SessionDep,
    _key: ModelsWriteKey,
    body: Annotated[TrainingRequest | None, Body()] = None,
    wait: Annotated[
        bool, Query(description="Wait (up to 60 s) and answer 201 with the version.")
    ] = False,
):
    """Queue a training job for the device (or return the one queued/running already).

    202 with the job; with `?wait=true`, 201 with the model version when training finishes
    in time (a failed job is answered 202 with status `failed` and its `error`).
    """
    body = body or TrainingRequest()
    device = get_device(session, serial)
    check_request(session, device, body)
    job, created = enqueue_training(session, device, body)
    job_id = job.id
    session.commit()
    if created:
        count_job(getattr(request.app.state, "metrics", None), "queued")
    else:
        log.info("training request joined job %s: serial=%s", job_id, serial)
    if wait:
        timeout = min(float(request.app.state.settings.wait_timeout_s), MAX_WAIT_S)
        job = _wait_for(request, job_id, timeout)
        if job.status == "succeeded" and job.model_version is not None:
            with session_scope(request.app.state.session_factory) as s:
                dev = queries.device_by_serial(s, serial)
                mv = queries.get_version(s, dev.id, job.model_version)
                out = version_out(mv, serial, dev.active_version)
            return JSONResponse(
                out.model_dump(mode="json"),
                status_code=201,
                headers={"Location": f"/v1/devices/{serial}/models/{out.version}"},
            )
    return JSONResponse(
        JobAccepted(job=_job_ref(job)).model_dump(mode="json"),
        status_code=202,
        headers={"Location": job_url(job_id)},
    )


@router.get(
    "/v1/devices/{serial}/models",
    operation_id="listModels",
    response_model=ModelVersionPage,
    summary="List the device's model versions, newest first",
)
def list_models(
    serial: Serial,
    session: SessionDep,
    _key: ReadKey,
    limit: Limit = 50,
    cursor: VersionCursor = None,
) -> ModelVersionPage:
    """Versions of a device (the artifact is never loaded for a list)."""
    device = get_device(session, serial)
    # (a cursor past the largest version a database holds names the start of the list)
    before = int(cursor) if cursor is not None and int(cursor) <= MAX_VERSION else None
    rows = queries.list_versions(session, device.id, limit=limit + 1, before=before)
    more = len(rows) > limit
    rows = rows[:limit]
    return ModelVersionPage(
        items=[version_out(mv, serial, device.active_version) for mv in rows],
        next_cursor=str(rows[-1].version) if more else None,
    )


@router.get(
    "/v1/devices/{serial}/models/{version}",
    operation_id="getModel",
    response_model=ModelVersionOut,
    summary="One model version",
    responses={
        200: {
            "description": "the version",
            "links": to_version(SERIAL, "$request.path.version"),
        }
    },
)
def get_model(
    serial: Serial, version: Version, session: SessionDep, _key: ReadKey
) -> ModelVersionOut:
    """A model version with its params, lineage and evaluation."""
    device = get_device(session, serial)
    mv = queries.get_version(session, device.id, version)
    if mv is None:
        raise ProblemError(404, "Not Found", f"device {serial!r} has no model version {version}")
    return version_out(mv, serial, device.active_version)


@router.post(
    "/v1/devices/{serial}/models/{version}/activate",
    operation_id="activateModel",
    response_model=ModelVersionOut,
    summary="Make a version the one compensation uses",
)
def activate(
    serial: Serial,
    version: Version,
    request: Request,
    response: Response,
    session: SessionDep,
    _key: ModelsWriteKey,
    force: Annotated[
        bool, Query(description="Activate a version the quality gate held back.")
    ] = False,
) -> ModelVersionOut:
    """Activate `version`; open streams switch to it at their next frame. A version the
    quality gate held back (worse than raw on its own leave-one-run-out) needs `force`."""
    device = queries.device_by_serial(session, serial, for_update=True)
    if device is None:
        raise ProblemError(404, "Not Found", f"device {serial!r} does not exist")
    mv = queries.get_version(session, device.id, version)
    if mv is None:
        raise ProblemError(404, "Not Found", f"device {serial!r} has no model version {version}")
    if mv.gate is not None and not mv.gate.get("passed", True) and not force:
        raise ProblemError(
            409,
            "Held back by the quality gate",
            f"model version {version} of {serial!r} is {mv.gate.get('reason')}; "
            "activate it with ?force=true",
        )
    device.active_version = version
    publish(session, Activation(serial, version))  # to every replica, on commit
    session.commit()
    cache = getattr(request.app.state, "model_cache", None)
    if cache is not None:
        cache.note_activation(serial, version)
    log.info("activated: serial=%s model_version=%d forced=%s", serial, version, force)
    return version_out(mv, serial, version)
