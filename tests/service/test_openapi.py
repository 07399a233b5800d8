"""The OpenAPI document says what the service does: auth and problem+json errors."""

from __future__ import annotations

import jsonschema
import pytest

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


def _valid(schema: dict, instance: dict) -> bool:
    """Whether `instance` is valid against `schema` (its refs into the document resolved)."""
    root = {**schema, "components": _spec()["components"]}
    return jsonschema.Draft202012Validator(root).is_valid(instance)


BODY = {"axes": {"x": [0.0, 0.1]}}
TIME_BASES = [
    ({"t_s": [0.0, 1.0]}, True),
    ({"sample_rate_hz": 1.0, "t0_s": 5.0}, True),
    ({"sample_rate_hz": 1.0, "t_s": None}, True),
    ({"t_s": [0.0, 1.0], "sample_rate_hz": 1.0, "t0_s": 5.0}, False),
    ({"t_s": [0.0, 1.0], "sample_rate_hz": 1.0}, False),
    ({"t_s": [0.0, 1.0], "t0_s": 5.0}, False),
    ({}, False),
]


def test_the_schema_states_one_time_base_as_the_service_holds_it(client, admin_headers):
    for component in ("RunUpload", "CompensateRequest"):
        schema = {"$ref": f"#/components/schemas/{component}"}
        for fields, valid in TIME_BASES:
            assert _valid(schema, {**BODY, **fields}) is valid, (component, fields)
    for fields, valid in TIME_BASES:
        r = client.post("/v1/devices/S-1/runs", json={**BODY, **fields}, headers=admin_headers)
        assert r.status_code in ((200, 201) if valid else (422,)), (fields, r.text)


#: The CSV upload's unit query (`unit`, `lsb_per_g`), and whether the rule allows it.
CSV_UNITS = [
    ("", {}, True),
    ("?unit=g", {"unit": "g"}, True),
    ("?unit=lsb&lsb_per_g=16384", {"unit": "lsb", "lsb_per_g": 16384}, True),
    ("?unit=lsb", {"unit": "lsb"}, False),
    ("?lsb_per_g=16384", {"lsb_per_g": 16384}, False),
    ("?unit=mg&lsb_per_g=16384", {"unit": "mg", "lsb_per_g": 16384}, False),
]


def test_the_schema_states_lsb_per_g_with_unit_lsb_only():
    upload = _spec()["paths"]["/v1/devices/{serial}/runs"]["post"]
    (param,) = [p for p in upload["parameters"] if p["name"] == "unit"]
    assert param["in"] == "query" and param["style"] == "form" and param["explode"]
    assert not [p for p in upload["parameters"] if p["name"] == "lsb_per_g"]  # inside `unit`
    for _, query, valid in CSV_UNITS:
        assert _valid(param["schema"], query) is valid, query


@pytest.mark.parametrize(("query", "_object", "valid"), CSV_UNITS)
def test_the_service_holds_the_unit_query_rule_whatever_the_body(
    client, admin_headers, query, _object, valid
):
    url = f"/v1/devices/S-1/runs{query}"
    csv = client.post(
        url, content=b"t_s,x\n0,1\n1,2\n", headers={**admin_headers, "Content-Type": "text/csv"}
    )
    body = client.post(url, json={**BODY, "t_s": [0.0, 1.0]}, headers=admin_headers)
    for r in (csv, body):
        if valid:
            assert r.status_code in (200, 201), r.text
        else:
            assert r.status_code == 422, r.text
            assert r.json()["errors"][0]["loc"] == ["query", "lsb_per_g"]
