"""`POST /v1/devices/{serial}/compensate`: compensate a run body, nothing stored.

The body is read as uploads are (`service.upload.body`): parsed while it arrives, its sample
arrays straight into float64, never held whole, at most `settings.max_compensate_samples`
samples (413 while parsing, before the arrays grow past it), under the same per-key slots;
it is read only once the key is known. The answer is written by orjson from the arrays
piece by piece (no list of Python floats, never the whole text at once), with the same
numbers `json` would write.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterator

import anyio
import numpy as np
import orjson
from fastapi import APIRouter, Request
from fastapi.responses import StreamingResponse
from sqlalchemy.orm import Session

from models.units import from_mg
from service.api.deps import (
    MetricsDep,
    ModelCacheDep,
    SessionDep,
    SettingsDep,
    StreamKey,
    UploadLimitsDep,
)
from service.api.params import Serial
from service.platform.errors import ProblemError
from service.platform.metrics import Metrics
from service.platform.settings import Settings
from service.platform.strict_json import StrictJsonRoute, is_json_media, media_type
from service.schemas.compensate import CompensateOut, CompensateRequest
from service.serving.cache import ModelCache
from service.serving.resolve import check_compatible, resolve_model
from service.upload.body import read_json_upload
from service.upload.ingest import canonicalize

log = logging.getLogger(__name__)
router = APIRouter(tags=["compensation"], route_class=StrictJsonRoute)

#: The hand-parsed body, documented (its schema is a component of the document).
BODY_COMPONENTS = {"CompensateRequest": CompensateRequest}
COMPENSATE_BODY = {
    "requestBody": {
        "required": True,
        "content": {
            "application/json": {"schema": {"$ref": "#/components/schemas/CompensateRequest"}}
        },
    }
}


@router.post(
    "/v1/devices/{serial}/compensate",
    operation_id="compensate",
    response_model=CompensateOut,
    summary="Compensate samples with a model version (nothing is stored)",
    openapi_extra=COMPENSATE_BODY,
    responses={
        404: {"description": "unknown device or version"},
        409: {
            "description": "no active model version, or the samples do not fit it (an axis "
            "it lacks, temperature it needs), or uncertainty asked of a version that has no "
            "error model (trained before there was one)"
        },
        413: {"description": "body or sample count over the limit"},
        415: {"description": "not application/json"},
        422: {"description": "invalid samples"},
    },
)
async def compensate(
    serial: Serial,
    request: Request,
    key: StreamKey,
    session: SessionDep,
    settings: SettingsDep,
    cache: ModelCacheDep,
    metrics: MetricsDep,
    limits: UploadLimitsDep,
) -> StreamingResponse:
    """x − ĝ(t[, T]) per axis, in the body's unit, with the active (or the named) version.

    With `anchor_s` the body's first seconds are static and give the device's own turn-on
    offset, exactly as a stream does; `denoise: batch` denoises the whole body.
    """
    content_type = request.headers.get("content-type")
    if not is_json_media(content_type):
        raise ProblemError(
            415,
            "Unsupported Media Type",
            f"Content-Type must be application/json, not {media_type(content_type) or 'none'!r}",
        )
    async with limits.reading.hold(key):
        parser = await read_json_upload(
            request, CompensateRequest, max_samples=settings.max_compensate_samples
        )

        def answer() -> tuple[dict, dict]:
            body = parser.finish()
            return _compensated(body, serial, session, settings, cache, metrics)

        head, columns = await anyio.to_thread.run_sync(answer, limiter=limits.storing)
    return StreamingResponse(json_document(head, columns), media_type="application/json")


def _compensated(
    body: CompensateRequest,
    serial: str,
    session: Session,
    settings: Settings,
    cache: ModelCache,
    metrics: Metrics,
) -> tuple[dict, dict]:
    """The answer's scalars and its arrays (blocking: loads the version on a cache miss,
    then computes)."""
    loaded, _active = resolve_model(session, cache, serial, body.version)
    canon = canonicalize(body, settings, max_samples=settings.max_compensate_samples)
    axes = list(canon.axes_mg)
    check_compatible(loaded, axes, canon.temperature_c is not None, body.uncertainty)
    started = time.perf_counter()
    temperature = canon.temperature_c if loaded.uses_temperature else None
    try:
        out = loaded.model.compensate(
            canon.t_s, canon.axes_mg, temperature, anchor_s=body.anchor_s, denoise=body.denoise
        )
        sigma = None
        if body.uncertainty:
            sigma = {
                a: loaded.model.uncertainty(a, canon.t_s, temperature, body.anchor_s) for a in axes
            }
    except ValueError as exc:
        raise ProblemError(422, "Validation failed", str(exc)) from exc
    elapsed = time.perf_counter() - started
    metrics.compensation.observe(elapsed)
    log.debug(
        "compensated %d samples: serial=%s model_version=%d in %.1f ms",
        len(canon.t_s),
        serial,
        loaded.version,
        elapsed * 1e3,
    )
    columns: dict = {
        "t_s": canon.t_s,
        "axes": {a: from_mg(out[a], canon.unit, canon.lsb_per_g) for a in axes},
    }
    if sigma is not None:
        columns["uncertainty"] = {
            a: from_mg(s, canon.unit, canon.lsb_per_g) for a, s in sigma.items()
        }
    answers = [*columns["axes"].values(), *columns.get("uncertainty", {}).values()]
    if not all(np.isfinite(values).all() for values in answers):
        # JSON has no number for it (a stream closes 1007 alike); the bounds keep it away
        raise ProblemError(422, "Validation failed", "the compensated values overflow")
    return {"model_version": loaded.version, "unit": canon.unit}, columns


#: Values per piece of the answer: about 1 MB of JSON, so that the answer (as long as the
#: body, or longer with the uncertainty) is never held whole.
PIECE_VALUES = 65536


def json_document(head: dict, columns: dict) -> Iterator[bytes]:
    """The JSON object of `head`'s scalars, then `columns` (arrays, or objects of arrays),
    written piece by piece by orjson from the float64 arrays: the same document `json`
    would write of their values as lists."""
    yield orjson.dumps(head)[:-1]
    for name, value in columns.items():
        yield b"," + orjson.dumps(name) + b":"
        if isinstance(value, dict):
            for i, (key, array) in enumerate(value.items()):
                yield (b"{" if i == 0 else b",") + orjson.dumps(key) + b":"
                yield from _json_array(array)
            yield b"}" if value else b"{}"
        else:
            yield from _json_array(value)
    yield b"}"


def _json_array(values: np.ndarray) -> Iterator[bytes]:
    values = np.asarray(values, dtype=np.float64)
    if values.size == 0:
        yield b"[]"
        return
    for start in range(0, values.shape[0], PIECE_VALUES):
        piece = np.ascontiguousarray(values[start : start + PIECE_VALUES])
        text = orjson.dumps(piece, option=orjson.OPT_SERIALIZE_NUMPY)
        # "[a,b]" pieces joined into one array: "[a,b" "," "c,d" … "]"
        yield (b"" if start == 0 else b",") + (text[:-1] if start == 0 else text[1:-1])
    yield b"]"
