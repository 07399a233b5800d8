"""The OpenAPI document says what the service does: auth and problem+json errors."""

from __future__ import annotations

from service.app import create_app
from service.platform.settings import Settings

OPEN_PATHS = {"/healthz", "/readyz", "/metrics"}


def _spec() -> dict:
    return create_app(Settings(database_url="sqlite:///:memory:")).openapi()


def _operations():
    for path, item in _spec()["paths"].items():
        for method, op in item.items():
            yield path, method, op


def test_every_v1_operation_documents_bearer_auth_and_its_errors():
    checked = 0
    for path, method, op in _operations():
        if not path.startswith("/v1/"):
            continue
        checked += 1
        assert op["security"] == [{"bearer": []}], (method, path)
        assert {"401", "403", "429"} <= set(op["responses"]), (method, path)
        if "{" in path:
            assert "404" in op["responses"], (method, path)
    assert checked >= 15
    assert _spec()["components"]["securitySchemes"]["bearer"]["scheme"] == "bearer"


def test_every_error_response_is_problem_json():
    for path, method, op in _operations():
        for status, response in op["responses"].items():
            if status[:1] in ("4", "5") or status == "default":
                assert list(response["content"]) == ["application/problem+json"], (
                    method,
                    path,
                    status,
                )


def test_open_operations_need_no_key():
    for path, _, op in _operations():
        if path in OPEN_PATHS:
            assert "security" not in op, path
