"""`POST /v1/devices/{serial}/compensate`: compensate a run body, nothing stored."""

from __future__ import annotations

import logging
import time

from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse
from sqlalchemy.orm import Session

from models.units import from_mg
from service.api.params import Serial
from service.auth import StreamKey
from service.cache import LoadedModel, ModelCache
from service.db import SessionDep
from service.errors import ProblemError
from service.ingest import canonicalize
from service.queries import versions as queries
from service.schemas.compensate import CompensateOut, CompensateRequest

log = logging.getLogger(__name__)
router = APIRouter(tags=["compensation"])

#: Status of "the device has no active model version" (API.md is silent): 409 Conflict,
#: the device exists but is not in a state to compensate; 404 stays for unknown things.
NO_MODEL_STATUS = 409


def resolve_model(
    session: Session, cache: ModelCache, serial: str, version: int | None
) -> tuple[LoadedModel, int | None]:
    """(the model to use, the device's active version); ProblemError 404/409 otherwise.

    `version` None means the active version. Blocking (loads the artifact on a cache miss).
    """
    device = queries.device_by_serial(session, serial)
    if device is None:
        raise ProblemError(404, "Not Found", f"device {serial!r} does not exist")
    active = device.active_version
    wanted = version if version is not None else active
    if wanted is None:
        raise ProblemError(
            NO_MODEL_STATUS, "No active model", f"device {serial!r} has no active model version"
        )
    session.commit()  # nothing else is read: give the connection back before loading
    loaded = cache.get_sync(serial, wanted)
    if loaded is None:
        raise ProblemError(404, "Not Found", f"device {serial!r} has no model version {wanted}")
    return loaded, active


def check_compatible(loaded: LoadedModel, axes: list[str], has_temperature: bool) -> None:
    """409 problem when the samples do not fit the model version (its axes, temperature):
    the same body may suit another version, so the conflict is with the device's state."""
    missing = [a for a in axes if a not in loaded.axes]
    if missing:
        raise ProblemError(
            409,
            "Samples do not fit the model",
            f"model version {loaded.version} has no axis {missing[0]!r}; it has {loaded.axes}",
            errors=[{"loc": ["body", "axes", missing[0]], "msg": "axis not in the model"}],
        )
    if loaded.uses_temperature and not has_temperature:
        raise ProblemError(
            409,
            "Samples do not fit the model",
            f"model version {loaded.version} uses temperature: give temperature_c",
            errors=[{"loc": ["body", "temperature_c"], "msg": "required by the model"}],
        )


@router.post(
    "/v1/devices/{serial}/compensate",
    operation_id="compensate",
    response_model=CompensateOut,
    summary="Compensate samples with a model version (nothing is stored)",
    responses={
        404: {"description": "unknown device or version"},
        409: {
            "description": "no active model version, or the samples do not fit it (an axis "
            "it lacks, temperature it needs)"
        },
        422: {"description": "invalid samples"},
    },
)
def compensate(
    serial: Serial,
    body: CompensateRequest,
    request: Request,
    session: SessionDep,
    _key: StreamKey,
):
    """x − ĝ(t[, T]) per axis, in the body's unit, with the active (or the named) version.

    With `anchor_s` the body's first seconds are static and give the device's own turn-on
    offset, exactly as a stream does; `denoise: batch` denoises the whole body.
    """
    settings = request.app.state.settings
    loaded, _active = resolve_model(session, request.app.state.model_cache, serial, body.version)
    canon = canonicalize(body, settings)
    axes = list(canon.axes_mg)
    check_compatible(loaded, axes, canon.temperature_c is not None)
    started = time.perf_counter()
    try:
        out = loaded.model.compensate(
            canon.t_s,
            canon.axes_mg,
            temperature_c=canon.temperature_c if loaded.uses_temperature else None,
            anchor_s=body.anchor_s,
            denoise=body.denoise,
        )
    except ValueError as exc:
        raise ProblemError(422, "Validation failed", str(exc)) from exc
    elapsed = time.perf_counter() - started
    metrics = getattr(request.app.state, "metrics", None)
    if metrics is not None:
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
    return JSONResponse(content)
