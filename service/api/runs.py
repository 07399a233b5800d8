"""Runs: upload (JSON or CSV), list, get, samples (downsampled for plots), delete."""

from __future__ import annotations

from typing import Annotated, get_args

import anyio
import numpy as np
from fastapi import APIRouter, Query, Request, Response

from models.units import to_mg
from service.api.deps import (
    AdminKey,
    DeviceDep,
    MetricsDep,
    ReadKey,
    RunsWriteKey,
    SessionDep,
    SettingsDep,
    UploadLimitsDep,
)
from service.api.links import SERIAL, link, to_device
from service.api.params import RunId, Serial
from service.platform.errors import ProblemError, validation_problem
from service.platform.strict_json import StrictJsonRoute, media_type
from service.queries import runs as q
from service.schemas.common import (
    DEFAULT_LIMIT,
    Limit,
    Page,
    RunCursor,
    parse_run_cursor,
    run_cursor,
)
from service.schemas.runs import (
    LSB_PER_G,
    Reading,
    RunOut,
    RunUpload,
    SamplesOut,
    Unit,
    lsb_problem,
    lsb_rule,
)
from service.upload import ingest
from service.upload.body import read_json_upload
from service.upload.run_data import decode_run_data

router = APIRouter(tags=["runs"], route_class=StrictJsonRoute)
UPLOAD_TYPES = ("application/json", "text/csv")
#: Schemas of bodies this router parses by hand, for the OpenAPI document's components.
BODY_COMPONENTS = {"RunUpload": RunUpload}
#: The CSV upload's `unit` and `lsb_per_g`, documented as one query object, exploded (the
#: same `?unit=lsb&lsb_per_g=16384` on the wire), so that its schema states their rule as a
#: body's does (JSON Schema has no rule across separate parameters). The service checks it
#: whatever the body's type.
CSV_UNIT = {
    "name": "unit",
    "in": "query",
    "required": False,
    "style": "form",
    "explode": True,
    "description": "CSV only: `unit` of the values (default mg), and `lsb_per_g` with unit "
    "lsb and only then; two query parameters, e.g. `?unit=lsb&lsb_per_g=16384`",
    "schema": {
        "type": "object",
        "properties": {
            "unit": {"type": "string", "enum": list(get_args(Unit)), "default": "mg"},
            "lsb_per_g": {"type": "number", "minimum": LSB_PER_G[0], "maximum": LSB_PER_G[1]},
        },
        **lsb_rule({"not": {"required": ["lsb_per_g"]}}),
    },
}
#: The hand-parsed upload body, documented: JSON (`RunUpload`) or CSV.
UPLOAD_BODY = {
    "parameters": [CSV_UNIT],
    "requestBody": {
        "required": True,
        "content": {
            "application/json": {"schema": {"$ref": "#/components/schemas/RunUpload"}},
            "text/csv": {
                "schema": {"type": "string"},
                "example": "t_s,x,y,temp_c\n0.0,0.1,-0.2,24.5\n1.0,0.3,0.0,24.5\n",
            },
        },
    },
}


def run_out(record, serial: str) -> RunOut:
    """The API form of a stored run."""
    return RunOut(
        id=record.id,
        serial=serial,
        n_samples=record.n_samples,
        duration_s=record.duration_s,
        axes=record.axes,
        sha256=record.sha256,
        stats=record.stats,
        created_at=record.created_at,
        unit=record.unit,
        lsb_per_g=record.lsb_per_g,
        sample_rate_hz=record.sample_rate_hz,
        t0_s=record.t0_s,
        reference=record.reference,
        has_temperature=record.has_temperature,
        label=record.label,
        recorded_at=record.recorded_at,
    )


def _not_found(serial: str, run_id: str) -> ProblemError:
    return ProblemError(404, "Not Found", f"no run {run_id!r} for device {serial!r}")


@router.post(
    "/v1/devices/{serial}/runs",
    operation_id="uploadRun",
    openapi_extra=UPLOAD_BODY,
    status_code=201,
    response_model=RunOut,
    summary="Upload a run (JSON or CSV)",
    responses={
        200: {"model": RunOut, "description": "the same content was already stored"},
        201: {
            "description": "the run, stored",
            "links": {
                "GetRun": link("getRun", "the run", serial=SERIAL, run_id="$response.body#/id"),
                "GetRunSamples": link(
                    "getRunSamples", "its samples", serial=SERIAL, run_id="$response.body#/id"
                ),
                "TrainOnRun": link(
                    "trainModel",
                    "train a version on this run",
                    request_body={"run_ids": ["$response.body#/id"]},
                    serial=SERIAL,
                ),
                **to_device(),
            },
        },
        413: {"description": "body or sample count over the limit"},
        415: {"description": "neither application/json nor text/csv"},
    },
)
async def upload_run(
    serial: Serial,
    request: Request,
    response: Response,
    key: RunsWriteKey,
    session: SessionDep,
    settings: SettingsDep,
    metrics: MetricsDep,
    limits: UploadLimitsDep,
    # (documented together, as CSV_UNIT)
    unit: Annotated[Unit, Query(include_in_schema=False)] = "mg",
    lsb_per_g: Annotated[
        float | None, Query(ge=LSB_PER_G[0], le=LSB_PER_G[1], include_in_schema=False)
    ] = None,
    reference_x: Annotated[Reading | None, Query(description="CSV only: true input x")] = None,
    reference_y: Annotated[Reading | None, Query(description="CSV only: true input y")] = None,
    reference_z: Annotated[Reading | None, Query(description="CSV only: true input z")] = None,
    label: Annotated[str | None, Query(max_length=200, description="CSV only")] = None,
) -> RunOut:
    """Store a run; the device is created on first use.

    Body `application/json` (`RunUpload`) or `text/csv` (header `t_s,<axes…>[,temp_c]`, the
    other fields as query parameters, which JSON uploads ignore). `duration_s` is
    t_s[-1] − t_s[0]; `stats` are of the drift (measured − reference) in mg. The same content
    again (by sha256 of the canonical samples, so JSON and CSV agree) answers 200 with the
    stored run and stores nothing.
    """
    media = media_type(request.headers.get("content-type"))
    if media not in UPLOAD_TYPES:
        raise ProblemError(
            415,
            "Unsupported Media Type",
            f"Content-Type must be application/json or text/csv, not {media or 'none'!r}",
        )
    why = lsb_problem(unit, lsb_per_g)
    if why is not None:
        raise validation_problem([{"loc": ["query", "lsb_per_g"], "msg": why}])
    refs = {"x": reference_x, "y": reference_y, "z": reference_z}
    async with limits.reading.hold(key):
        if media == "text/csv":
            raw = await request.body()

            def parse() -> RunUpload:
                return ingest.parse_csv(
                    raw,
                    unit=unit,
                    lsb_per_g=lsb_per_g,
                    reference={a: v for a, v in refs.items() if v is not None},
                    label=label,
                )

        else:
            parse = (
                await read_json_upload(request, max_samples=settings.max_samples_per_run)
            ).finish

        def parse_and_store():
            run = ingest.canonicalize(parse(), settings)
            return q.store_run(session, serial, run), run.n_samples

        (record, created), n_samples = await anyio.to_thread.run_sync(
            parse_and_store, limiter=limits.storing
        )
    response.headers["Location"] = f"/v1/devices/{serial}/runs/{record.id}"
    if created:
        metrics.runs_ingested.inc()
        metrics.samples_ingested.inc(n_samples)
    else:
        response.status_code = 200
    return run_out(record, serial)


@router.get(
    "/v1/devices/{serial}/runs",
    operation_id="listRuns",
    response_model=Page[RunOut],
    summary="List runs",
)
def list_runs(
    serial: Serial,
    key: ReadKey,
    device: DeviceDep,
    session: SessionDep,
    limit: Limit = DEFAULT_LIMIT,
    cursor: RunCursor = None,
) -> Page[RunOut]:
    """Runs of a device, oldest first (metadata only)."""
    items, last = q.list_runs(session, device, limit=limit, after=parse_run_cursor(cursor))
    return Page[RunOut](
        items=[run_out(r, serial) for r in items],
        next_cursor=run_cursor(*last) if last else None,
    )


@router.get(
    "/v1/devices/{serial}/runs/{run_id}",
    operation_id="getRun",
    response_model=RunOut,
    summary="One run",
)
def get_run(serial: Serial, run_id: RunId, session: SessionDep, key: ReadKey) -> RunOut:
    """The run's metadata and stats."""
    record = q.get_run(session, serial, run_id)
    if record is None:
        raise _not_found(serial, run_id)
    return run_out(record, serial)


def envelope(t_s: np.ndarray, values: np.ndarray, max_points: int) -> dict:
    """Samples as they are when at most `max_points`, else a min/max envelope per bucket."""
    n = values.shape[0]
    if n <= max_points:
        return {
            "downsampled": False,
            "bucket_size": 1,
            "t_s": t_s.tolist(),
            "values": values.tolist(),
        }
    n_buckets = max(1, max_points // 2)
    starts = np.linspace(0, n, n_buckets + 1).astype(np.int64)[:-1]
    return {
        "downsampled": True,
        "bucket_size": int(np.ceil(n / n_buckets)),
        "t_s": t_s[starts].tolist(),
        "min": np.minimum.reduceat(values, starts).tolist(),
        "max": np.maximum.reduceat(values, starts).tolist(),
    }


@router.get(
    "/v1/devices/{serial}/runs/{run_id}/samples",
    operation_id="getRunSamples",
    response_model=SamplesOut,
    summary="Samples of one axis (mg), downsampled to a min/max envelope for plots",
)
def get_samples(
    serial: Serial,
    run_id: RunId,
    session: SessionDep,
    key: ReadKey,
    axis: Annotated[str | None, Query(pattern="^[xyz]$", description="default: first")] = None,
    max_points: Annotated[int, Query(ge=2, le=1_000_000)] = 2000,
) -> SamplesOut:
    """Measured values of `axis` in mg; beyond `max_points` a min/max envelope per bucket."""
    record = q.get_run(session, serial, run_id)
    if record is None:
        raise _not_found(serial, run_id)
    axis = axis or record.axes[0]
    if axis not in record.axes:
        raise ProblemError(
            404, "Not Found", f"run has no axis {axis!r} (axes: {', '.join(record.axes)})"
        )
    data = q.get_run_data(session, run_id)
    t_s, values, _temperature = decode_run_data(data.data)
    mg = to_mg(values[axis], record.unit, record.lsb_per_g)
    return SamplesOut(
        run_id=record.id,
        serial=serial,
        axis=axis,
        n_samples=record.n_samples,
        **envelope(t_s, mg, max_points),
    )


@router.delete(
    "/v1/devices/{serial}/runs/{run_id}",
    operation_id="deleteRun",
    status_code=204,
    summary="Delete a run (admin)",
)
def delete_run(serial: Serial, run_id: RunId, session: SessionDep, key: AdminKey) -> Response:
    """Delete a run and its samples (model versions keep its id and sha256 as lineage)."""
    record = q.get_run(session, serial, run_id)
    if record is None:
        raise _not_found(serial, run_id)
    q.delete_run(session, record)
    return Response(status_code=204)
