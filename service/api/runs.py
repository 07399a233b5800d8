"""Runs: upload (JSON or CSV), list, get, samples (downsampled for plots), delete."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated

import numpy as np
from fastapi import APIRouter, FastAPI, Path, Query, Request, Response
from fastapi.concurrency import run_in_threadpool

from models.units import to_mg
from service import ingest
from service.auth import SERIAL_PATTERN, AdminKey, ReadKey, RunsWriteKey
from service.db import SessionDep
from service.errors import ProblemError
from service.queries import runs as q
from service.schemas.common import DEFAULT_LIMIT, Cursor, Limit, Page, decode_cursor, encode_cursor
from service.schemas.runs import RunOut, RunUpload, SamplesOut, Unit

router = APIRouter(tags=["runs"])
Serial = Annotated[str, Path(pattern=SERIAL_PATTERN, description="device serial number")]
RunId = Annotated[str, Path(max_length=32, description="run id")]
UPLOAD_TYPES = ("application/json", "text/csv")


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
    status_code=201,
    response_model=RunOut,
    summary="Upload a run (JSON or CSV)",
    responses={
        200: {"model": RunOut, "description": "the same content was already stored"},
        413: {"description": "body or sample count over the limit"},
        415: {"description": "neither application/json nor text/csv"},
    },
)
async def upload_run(
    serial: Serial,
    request: Request,
    response: Response,
    session: SessionDep,
    key: RunsWriteKey,
    unit: Annotated[Unit, Query(description="CSV only: unit of the values")] = "mg",
    lsb_per_g: Annotated[float | None, Query(gt=0, description="CSV only, unit lsb")] = None,
    reference_x: Annotated[float | None, Query(description="CSV only: true input x")] = None,
    reference_y: Annotated[float | None, Query(description="CSV only: true input y")] = None,
    reference_z: Annotated[float | None, Query(description="CSV only: true input z")] = None,
    label: Annotated[str | None, Query(max_length=200, description="CSV only")] = None,
) -> RunOut:
    """Store a run; the device is created on first use.

    Body `application/json` (`RunUpload`) or `text/csv` (header `t_s,<axes…>[,temp_c]`, the
    other fields as query parameters, which JSON uploads ignore). `duration_s` is
    t_s[-1] − t_s[0]; `stats` are of the drift (measured − reference) in mg. The same content
    again (by sha256 of the canonical samples, so JSON and CSV agree) answers 200 with the
    stored run and stores nothing.
    """
    media_type = request.headers.get("content-type", "").split(";")[0].strip().lower()
    if media_type not in UPLOAD_TYPES:
        raise ProblemError(
            415,
            "Unsupported Media Type",
            f"Content-Type must be application/json or text/csv, not {media_type or 'none'!r}",
        )
    raw = await request.body()
    settings = request.app.state.settings

    def parse_and_store():
        if media_type == "text/csv":
            refs = {"x": reference_x, "y": reference_y, "z": reference_z}
            upload = ingest.parse_csv(
                raw,
                unit=unit,
                lsb_per_g=lsb_per_g,
                reference={a: v for a, v in refs.items() if v is not None},
                label=label,
            )
        else:
            upload = ingest.parse_json_upload(raw)
        run = ingest.canonicalize(upload, settings)
        return q.store_run(session, serial, run), run.n_samples

    (record, created), n_samples = await run_in_threadpool(parse_and_store)
    response.headers["Location"] = f"/v1/devices/{serial}/runs/{record.id}"
    if created:
        metrics = request.app.state.metrics
        metrics.runs_ingested.inc()
        metrics.samples_ingested.inc(n_samples)
    else:
        response.status_code = 200
    return run_out(record, serial)


@router.get("/v1/devices/{serial}/runs", response_model=Page[RunOut], summary="List runs")
def list_runs(
    serial: Serial,
    session: SessionDep,
    key: ReadKey,
    limit: Limit = DEFAULT_LIMIT,
    cursor: Cursor = None,
) -> Page[RunOut]:
    """Runs of a device, oldest first (metadata only)."""
    after = decode_cursor(cursor, 2)
    device = q.device_or_none(session, serial)
    if device is None:
        raise ProblemError(404, "Not Found", f"no device {serial!r}")
    key_after = None
    if after is not None:
        try:
            key_after = (datetime.fromisoformat(str(after[0])), str(after[1]))
        except ValueError:
            decode_cursor("!", 2)  # raises the 422 problem for a bad cursor
    items, last = q.list_runs(session, device, limit=limit, after=key_after)
    return Page[RunOut](
        items=[run_out(r, serial) for r in items],
        next_cursor=encode_cursor([last[0].isoformat(), last[1]]) if last else None,
    )


@router.get("/v1/devices/{serial}/runs/{run_id}", response_model=RunOut, summary="One run")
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
            422,
            "Validation failed",
            f"run has no axis {axis!r} (axes: {', '.join(record.axes)})",
            errors=[{"loc": ["query", "axis"], "msg": f"must be one of {record.axes}"}],
        )
    data = q.get_run_data(session, run_id)
    t_s, values, _temperature = ingest.decode_run_data(data.data)
    mg = to_mg(values[axis], record.unit, record.lsb_per_g)
    return SamplesOut(
        run_id=record.id,
        serial=serial,
        axis=axis,
        n_samples=record.n_samples,
        **envelope(t_s, mg, max_points),
    )


@router.delete(
    "/v1/devices/{serial}/runs/{run_id}", status_code=204, summary="Delete a run (admin)"
)
def delete_run(serial: Serial, run_id: RunId, session: SessionDep, key: AdminKey) -> Response:
    """Delete a run and its samples (model versions keep its id and sha256 as lineage)."""
    record = q.get_run(session, serial, run_id)
    if record is None:
        raise _not_found(serial, run_id)
    q.delete_run(session, record)
    return Response(status_code=204)


def install_openapi(app: FastAPI) -> None:
    """Document the hand-parsed upload body (JSON `RunUpload` or CSV) in the OpenAPI schema."""

    def openapi() -> dict:
        if app.openapi_schema:
            return app.openapi_schema
        schema = FastAPI.openapi(app)
        components = schema.setdefault("components", {}).setdefault("schemas", {})
        upload = RunUpload.model_json_schema(ref_template="#/components/schemas/{model}")
        components.update(upload.pop("$defs", {}))
        components["RunUpload"] = upload
        op = schema["paths"]["/v1/devices/{serial}/runs"]["post"]
        op["requestBody"] = {
            "required": True,
            "content": {
                "application/json": {"schema": {"$ref": "#/components/schemas/RunUpload"}},
                "text/csv": {
                    "schema": {"type": "string"},
                    "example": "t_s,x,y,temp_c\n0.0,0.1,-0.2,24.5\n1.0,0.3,0.0,24.5\n",
                },
            },
        }
        app.openapi_schema = schema
        return schema

    app.openapi = openapi
