"""Model versions: train (`POST …/models`), list, read, activate (docs/api.md "Models")."""

from __future__ import annotations

import logging
import time
from typing import Annotated

from fastapi import APIRouter, Body, Query
from fastapi.responses import JSONResponse

from service.api.deps import (
    DeviceDep,
    JobWaitersDep,
    MetricsDep,
    ModelCacheDep,
    ModelsWriteKey,
    ReadKey,
    SessionDep,
    SessionFactoryDep,
    SettingsDep,
)
from service.api.links import SERIAL, link, to_version
from service.api.params import Serial, Version
from service.platform.db import session_scope
from service.platform.errors import ProblemError, device_not_found, version_not_found
from service.platform.strict_json import StrictJsonRoute
from service.platform.tables import Job, ModelVersion
from service.queries import devices as device_queries
from service.queries import jobs as job_queries
from service.queries import versions as queries
from service.schemas.common import MAX_VERSION, Limit, VersionCursor
from service.schemas.jobs import JobAccepted, JobRef
from service.schemas.versions import ModelVersionOut, ModelVersionPage, TrainingRequest
from service.training.fit import check_request
from service.training.jobs import count_job, enqueue_training
from service.training.waiters import JobWaiters

log = logging.getLogger(__name__)
router = APIRouter(tags=["models"], route_class=StrictJsonRoute)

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


def _job_ref(job: Job) -> JobRef:
    return JobRef(id=job.id, status=job.status, url=job_url(job.id), error=job.error)


#: A waiting request reads its job again this often, in case no notice reaches this
#: process (a job claimed by another process on SQLite).
RECHECK_S = 1.0


def _wait_for(factory, waiters: JobWaiters, job_id: str, timeout_s: float) -> Job:
    """The job once it has finished, or as it is after `timeout_s`: woken by its worker
    (or its notice, `service.training.waiters`), not by polling."""
    deadline = time.monotonic() + timeout_s
    with waiters.watching(job_id) as finished:
        while True:
            with session_scope(factory) as session:
                job = job_queries.get_job(session, job_id)[0]
            left = deadline - time.monotonic()
            if job.status in ("succeeded", "failed") or left <= 0:
                return job
            finished.wait(min(left, RECHECK_S))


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
            "description": "the device's runs cannot satisfy the request (none, too short "
            "for the wavelet or for anchor_s, without the axes or the temperature it asks "
            "for, constant on an axis, too few for an anchored method, at too few "
            "temperatures for the cubic)"
        },
    },
    summary="Train a new model version (a job)",
)
def train(
    serial: Serial,
    _key: ModelsWriteKey,
    device: DeviceDep,
    session: SessionDep,
    settings: SettingsDep,
    factory: SessionFactoryDep,
    waiters: JobWaitersDep,
    metrics: MetricsDep,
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
    check_request(session, device, body)
    job, created = enqueue_training(session, device, body)
    job_id = job.id
    session.commit()
    if created:
        count_job(metrics, "queued")
    else:
        log.info("training request joined job %s: serial=%s", job_id, serial)
    if wait:
        timeout = min(float(settings.wait_timeout_s), MAX_WAIT_S)
        job = _wait_for(factory, waiters, job_id, timeout)
        if job.status == "succeeded" and job.model_version is not None:
            with session_scope(factory) as s:
                dev = device_queries.get_device(s, serial)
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
    _key: ReadKey,
    device: DeviceDep,
    session: SessionDep,
    limit: Limit = 50,
    cursor: VersionCursor = None,
) -> ModelVersionPage:
    """Versions of a device (the artifact is never loaded for a list)."""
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
    serial: Serial, version: Version, _key: ReadKey, device: DeviceDep, session: SessionDep
) -> ModelVersionOut:
    """A model version with its params, lineage and evaluation."""
    mv = queries.get_version(session, device.id, version)
    if mv is None:
        raise version_not_found(serial, version)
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
    _key: ModelsWriteKey,
    session: SessionDep,
    cache: ModelCacheDep,
    force: Annotated[
        bool, Query(description="Activate a version the quality gate held back.")
    ] = False,
) -> ModelVersionOut:
    """Activate `version`; open streams switch to it at their next frame. A version the
    quality gate held back (worse than raw on its own leave-one-run-out) needs `force`."""
    device = device_queries.get_device(session, serial, for_update=True)
    if device is None:
        raise device_not_found(serial)
    mv = queries.get_version(session, device.id, version)
    if mv is None:
        raise version_not_found(serial, version)
    if mv.gate is not None and not mv.gate.get("passed", True) and not force:
        raise ProblemError(
            409,
            "Held back by the quality gate",
            f"model version {version} of {serial!r} is {mv.gate.get('reason')}; "
            "activate it with ?force=true",
        )
    device_queries.activate(session, device, version)  # to every replica, on commit
    session.commit()
    cache.note_activation(serial, version)
    log.info("activated: serial=%s model_version=%d forced=%s", serial, version, force)
    return version_out(mv, serial, version)
