"""Training jobs: `GET /v1/jobs/{id}` (docs/api.md "Models")."""

from __future__ import annotations

from fastapi import APIRouter

from service.api.deps import ReadKey, SessionDep
from service.api.links import to_version
from service.api.params import JobId
from service.platform.access import check_serial
from service.platform.errors import ProblemError
from service.platform.strict_json import StrictJsonRoute
from service.queries import devices as device_queries
from service.queries import jobs as queries
from service.queries import versions as version_queries
from service.schemas.jobs import JobOut

router = APIRouter(tags=["models"], route_class=StrictJsonRoute)


@router.get(
    "/v1/jobs/{job_id}",
    operation_id="getJob",
    response_model=JobOut,
    summary="A training job's state",
    responses={
        200: {
            "description": "the job",
            "links": to_version("$response.body#/serial", "$response.body#/model_version"),
        }
    },
)
def get_job(job_id: JobId, session: SessionDep, key: ReadKey) -> JobOut:
    """Status (queued, running, succeeded, failed), model_version or error, timestamps."""
    found = queries.get_job(session, job_id)
    if found is None:
        raise ProblemError(404, "Not Found", f"job {job_id!r} does not exist")
    job, serial = found
    check_serial(key, serial)
    activated = gate = None
    if job.status == "succeeded" and job.model_version is not None:
        gate = version_queries.gate_of(session, job.device_id, job.model_version)
        asked = bool(job.request.get("activate", True))
        activated = device_queries.activated_by_training(asked, gate)
    return JobOut(
        id=job.id,
        serial=serial,
        status=job.status,
        model_version=job.model_version,
        error=job.error,
        progress=job.progress,
        activated=activated,
        gate=gate,
        request=job.request,
        attempts=job.attempts,
        created_at=job.created_at,
        started_at=job.started_at,
        finished_at=job.finished_at,
        url=f"/v1/jobs/{job.id}",
    )
