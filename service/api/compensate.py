"""`POST /v1/devices/{serial}/compensate`: compensate a run body, nothing stored."""

from __future__ import annotations

import logging
import time

from fastapi import APIRouter
from fastapi.responses import JSONResponse

from models.units import from_mg
from service.api.deps import MetricsDep, ModelCacheDep, SessionDep, SettingsDep, StreamKey
from service.api.params import Serial
from service.platform.errors import ProblemError
from service.schemas.compensate import CompensateOut, CompensateRequest
from service.serving.resolve import check_compatible, resolve_model
from service.upload.ingest import canonicalize

log = logging.getLogger(__name__)
router = APIRouter(tags=["compensation"])


@router.post(
    "/v1/devices/{serial}/compensate",
    operation_id="compensate",
    response_model=CompensateOut,
    summary="Compensate samples with a model version (nothing is stored)",
    responses={
        404: {"description": "unknown device or version"},
        409: {
            "description": "no active model version, or the samples do not fit it (an axis "
            "it lacks, temperature it needs), or uncertainty asked of a version that has no "
            "error model (trained before there was one)"
        },
        422: {"description": "invalid samples"},
    },
)
def compensate(
    serial: Serial,
    body: CompensateRequest,
    _key: StreamKey,
    session: SessionDep,
    settings: SettingsDep,
    cache: ModelCacheDep,
    metrics: MetricsDep,
):
    """x − ĝ(t[, T]) per axis, in the body's unit, with the active (or the named) version.

    With `anchor_s` the body's first seconds are static and give the device's own turn-on
    offset, exactly as a stream does; `denoise: batch` denoises the whole body.
    """
    loaded, _active = resolve_model(session, cache, serial, body.version)
    canon = canonicalize(body, settings)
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
    content = {
        "model_version": loaded.version,
        "unit": canon.unit,
        "t_s": canon.t_s.tolist(),
        "axes": {a: from_mg(out[a], canon.unit, canon.lsb_per_g).tolist() for a in axes},
    }
    if sigma is not None:
        content["uncertainty"] = {
            a: from_mg(s, canon.unit, canon.lsb_per_g).tolist() for a, s in sigma.items()
        }
    return JSONResponse(content)
