"""Operations endpoints (no authentication): liveness, readiness, Prometheus metrics."""

from __future__ import annotations

from functools import lru_cache

from fastapi import APIRouter, Response

from service.api.deps import EngineDep, MetricsDep
from service.platform import db
from service.platform.errors import ProblemError
from service.platform.metrics import CONTENT_TYPE_LATEST
from service.platform.strict_json import StrictJsonRoute

router = APIRouter(tags=["operations"], route_class=StrictJsonRoute)


@lru_cache(maxsize=1)
def _head() -> str | None:
    return db.head_revision()


@router.get("/healthz", operation_id="healthz", summary="Liveness: the process is up")
def healthz() -> dict[str, str]:
    """Always 200 while the process serves requests."""
    return {"status": "ok"}


@router.get(
    "/readyz",
    operation_id="readyz",
    summary="Readiness: database reachable and migrations current",
    responses={503: {"description": "not ready (problem+json)"}},
)
def readyz(engine: EngineDep) -> dict[str, str | None]:
    """200 when the database answers and is at the newest migration, else 503."""
    try:
        current = db.current_revision(engine)  # a connection and a read: it answers
    except Exception as exc:  # any driver error means "not ready"
        raise ProblemError(503, "Not ready", f"database unreachable: {type(exc).__name__}") from exc
    head = _head()
    if current != head:
        raise ProblemError(
            503, "Not ready", f"database at revision {current!r}, code expects {head!r}"
        )
    return {"status": "ready", "database": "ok", "revision": current}


@router.get(
    "/metrics",
    operation_id="metrics",
    summary="Prometheus metrics (text exposition)",
    response_class=Response,
    responses={
        200: {
            "description": "Prometheus text format",
            "content": {CONTENT_TYPE_LATEST.split(";")[0]: {"schema": {"type": "string"}}},
        }
    },
)
def metrics(metrics: MetricsDep) -> Response:
    """The Prometheus text format of this process's metrics."""
    return Response(metrics.render(), media_type=CONTENT_TYPE_LATEST)
