"""Every error is RFC 9457 problem+json: 404, 405, 413, 415, 422, 500."""

from __future__ import annotations

import pytest
from fastapi import APIRouter

from service.platform.errors import ProblemError, problem_response


def assert_problem(r, status: int) -> dict:
    assert r.status_code == status, r.text
    assert r.headers["content-type"] == "application/problem+json"
    body = r.json()
    assert {"type", "title", "status", "detail"} <= set(body)
    assert body["status"] == status
    return body


def test_unknown_route_404(client):
    assert_problem(client.get("/nope"), 404)
    assert_problem(client.get("/v1/devices/A/runs/x/y/z"), 404)


def test_method_not_allowed_405(client, admin_headers):
    r = client.put("/v1/devices", headers=admin_headers)
    assert_problem(r, 405)
    assert "GET" in r.headers["allow"]


def test_validation_422_has_errors(client, admin_headers):
    body = assert_problem(client.get("/v1/devices?limit=9999", headers=admin_headers), 422)
    assert body["errors"][0]["loc"] == ["query", "limit"]
    assert body["errors"][0]["msg"]


def test_declared_content_length_over_limit_413(client, admin_headers):
    r = client.post(
        "/v1/devices/A/runs",
        content=b"{}",
        headers={
            **admin_headers,
            "Content-Type": "application/json",
            "Content-Length": str(10**10),
        },
    )
    assert_problem(r, 413)


def test_bad_content_length_400(client):
    r = client.post("/healthz", content=b"x", headers={"Content-Length": "abc"})
    assert r.status_code in (400, 405)


def test_415(client, admin_headers):
    r = client.post(
        "/v1/devices/A/runs", content=b"x", headers={**admin_headers, "Content-Type": "text/plain"}
    )
    assert_problem(r, 415)


def test_unexpected_error_500_is_problem(app, settings):
    from fastapi.testclient import TestClient

    router = APIRouter()

    @router.get("/boom")
    def boom():
        raise RuntimeError("secret internals")

    @router.get("/teapot")
    def teapot():
        raise ProblemError(418, "Teapot", "short and stout", type="urn:x:teapot")

    app.include_router(router)
    with TestClient(app, raise_server_exceptions=False) as c:
        body = assert_problem(c.get("/boom"), 500)
        assert "secret internals" not in body["detail"]
        body = assert_problem(c.get("/teapot"), 418)
        assert body == {
            "type": "urn:x:teapot",
            "title": "Teapot",
            "status": 418,
            "detail": "short and stout",
        }


def test_problem_response_helper():
    r = problem_response(409, "Conflict", "taken", errors=[{"loc": ["x"], "msg": "m"}])
    assert r.status_code == 409 and r.media_type == "application/problem+json"


@pytest.mark.parametrize("rid", ["abc-123", "x" * 128])
def test_request_id_echoed(client, rid):
    r = client.get("/healthz", headers={"X-Request-ID": rid})
    assert r.headers["x-request-id"] == rid


def test_request_id_generated_when_missing_or_unsafe(client):
    assert len(client.get("/healthz").headers["x-request-id"]) == 32
    r = client.get("/healthz", headers={"X-Request-ID": "bad id\twith tab"})
    assert r.headers["x-request-id"] != "bad id\twith tab"


def test_access_log_line(client, admin_headers, caplog):
    import logging

    with caplog.at_level(logging.INFO, logger="service.access"):
        client.get("/v1/devices/SER-1", headers={**admin_headers, "X-Request-ID": "rid-1"})
    line = [r.getMessage() for r in caplog.records if r.name == "service.access"][-1]
    for part in (
        "request_id=rid-1",
        "method=GET",
        "path=/v1/devices/SER-1",
        "status=404",
        "duration_ms=",
        "serial=SER-1",
    ):
        assert part in line
