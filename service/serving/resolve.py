"""Which model version serves a device's samples: the rules `/compensate` and the stream
share."""

from __future__ import annotations

from dataclasses import dataclass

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


@dataclass(frozen=True)
class Misfit:
    """Why a model version cannot serve some samples, in the words of both doors:
    `kind` ("axis", "temperature" or "error_model"), the detail, and where in a body."""

    kind: str
    detail: str
    loc: tuple[str, ...]
    msg: str


def misfit(
    loaded: LoadedModel, axes: list[str], temperature: bool | None, uncertainty: bool = False
) -> Misfit | None:
    """Why `loaded` cannot serve samples of `axes` that carry temperature or not
    (`temperature` None: as the model needs, a stream that did not say), with the
    uncertainty or not; None when it can. The one rule of `/compensate`, a stream's start
    and a stream's switch to another version."""
    missing = [a for a in axes if a not in loaded.axes]
    if missing:
        detail = f"model version {loaded.version} has no axis {missing[0]!r}; it has {loaded.axes}"
        return Misfit("axis", detail, ("axes", missing[0]), "axis not in the model")
    if loaded.uses_temperature and temperature is False:
        detail = (
            f"model version {loaded.version} uses temperature, and these samples carry none "
            "(temperature_c)"
        )
        return Misfit("temperature", detail, ("temperature_c",), "required by the model")
    if uncertainty and not loaded.model.has_error_model_:
        detail = (
            f"model version {loaded.version} has no error model (it was trained before "
            "versions had one): train a new version to get the uncertainty"
        )
        return Misfit("error_model", detail, ("uncertainty",), "not available for this version")
    return None


def check_compatible(
    loaded: LoadedModel, axes: list[str], has_temperature: bool, uncertainty: bool = False
) -> None:
    """409 problem when the samples do not fit the model version (`misfit`): the same body
    may suit another version, so the conflict is with the device's state."""
    found = misfit(loaded, axes, has_temperature, uncertainty)
    if found is not None:
        title = "No error model" if found.kind == "error_model" else "Samples do not fit the model"
        raise ProblemError(
            409, title, found.detail, errors=[{"loc": ["body", *found.loc], "msg": found.msg}]
        )
