"""OpenAPI links: from the operation that creates a resource to those that use it, so that a
client (or a stateful fuzzer) can walk a device's life: upload → runs; train → job →
version → activate → compensate."""

from __future__ import annotations

SERIAL = "$request.path.serial"


def link(
    operation_id: str, description: str, request_body: object = None, **parameters: str
) -> dict:
    """A Link Object to `operation_id` with runtime-expression `parameters` (and body)."""
    out = {"operationId": operation_id, "description": description, "parameters": parameters}
    if request_body is not None:
        out["requestBody"] = request_body
    return out


def to_device(serial: str = SERIAL) -> dict:
    """Links to what can be done with a device once it exists."""
    return {
        "GetDevice": link("getDevice", "the device", serial=serial),
        "ListRuns": link("listRuns", "its runs", serial=serial),
        "ListModels": link("listModels", "its model versions", serial=serial),
        "TrainModel": link("trainModel", "train a version on its runs", serial=serial),
        "Compensate": link("compensate", "compensate with its active version", serial=serial),
    }


def to_version(serial: str, version: str) -> dict:
    """Links to what can be done with a model version."""
    return {
        "GetModel": link("getModel", "the version", serial=serial, version=version),
        "ActivateModel": link("activateModel", "make it active", serial=serial, version=version),
        "GetSigmaCurve": link("getSigmaCurve", "its σ search", serial=serial, version=version),
        "Compensate": link(
            "compensate", "compensate (with it when active, or given as `version`)", serial=serial
        ),
    }
