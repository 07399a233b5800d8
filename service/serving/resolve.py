"""Which model version serves a device's samples: the rules `/compensate` and the stream
share."""

from __future__ import annotations

from sqlalchemy.orm import Session

from service.platform.errors import ProblemError, device_not_found, version_not_found
from service.queries.devices import get_device
from service.serving.cache import LoadedModel, ModelCache

#: Status of "the device has no active model version" (docs/api.md is silent): 409 Conflict,
#: the device exists but is not in a state to compensate; 404 stays for unknown things.
NO_MODEL_STATUS = 409


def resolve_model(
    session: Session, cache: ModelCache, serial: str, version: int | None
) -> tuple[LoadedModel, int | None]:
    """(the model to use, the device's active version); ProblemError 404/409 otherwise.

    `version` None means the active version. Blocking (loads the artifact on a cache miss).
    """
    device = get_device(session, serial)
    if device is None:
        raise device_not_found(serial)
    active = device.active_version
    wanted = version if version is not None else active
    if wanted is None:
        raise ProblemError(
            NO_MODEL_STATUS, "No active model", f"device {serial!r} has no active model version"
        )
    session.commit()  # nothing else is read: give the connection back before loading
    loaded = cache.get_sync(serial, wanted)
    if loaded is None:
        raise version_not_found(serial, wanted)
    return loaded, active


def check_compatible(
    loaded: LoadedModel, axes: list[str], has_temperature: bool, uncertainty: bool = False
) -> None:
    """409 problem when the samples do not fit the model version (its axes, temperature),
    or when uncertainty is asked of a version without an error model: the same body may
    suit another version, so the conflict is with the device's state."""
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
    if uncertainty and not loaded.model.has_error_model_:
        raise ProblemError(
            409,
            "No error model",
            f"model version {loaded.version} has no error model (it was trained before "
            "versions had one): train a new version to get the uncertainty",
            errors=[{"loc": ["body", "uncertainty"], "msg": "not available for this version"}],
        )
