"""Auth: hashing, admin token, keys with scopes and serial patterns, 401/403 answers."""

from __future__ import annotations

import logging

import pytest
from sqlalchemy import select

from service.platform.auth import (
    Principal,
    generate_token,
    hash_token,
    validate_scopes,
    validate_serial_pattern,
)

RUN = {"sample_rate_hz": 1, "axes": {"x": [1.0, 2.0]}}
ADMIN = {"Authorization": "Bearer test-admin-token"}


def bearer(token: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


def test_token_helpers():
    t = generate_token()
    assert t.startswith("drk_") and len(t) > 40 and t != generate_token()
    assert hash_token("abc") == "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"


def test_principal_serial_patterns():
    p = Principal(1, "k", frozenset({"read"}), "LINE3-*")
    assert p.allows_serial("LINE3-7") and not p.allows_serial("LINE4-7")
    assert not p.allows_serial("line3-7")  # case-sensitive
    assert Principal(1, "k", frozenset({"read"})).allows_serial("anything")
    assert Principal(1, "k", frozenset({"admin"})).has_scope("runs:write")


def test_serials_are_validated_by_the_path_parameter(client):
    assert client.get("/v1/devices/A-1.b_2", headers=ADMIN).status_code == 404  # well formed
    for bad in ("-a", "a" * 65, "a b", "a%3Db"):
        r = client.get(f"/v1/devices/{bad}", headers=ADMIN)
        assert r.status_code == 422 and r.json()["errors"][0]["loc"] == ["path", "serial"], bad


def test_validation_helpers():
    with pytest.raises(ValueError):
        validate_scopes(["read", "root"])
    with pytest.raises(ValueError):
        validate_scopes([])
    assert validate_scopes(["read", "admin", "read"]) == ["read", "admin"]
    with pytest.raises(ValueError):
        validate_serial_pattern("LINE[3]")
    assert validate_serial_pattern("LINE3-??") == "LINE3-??"


def test_tokens_stored_hashed(client, make_key, db_engine):
    from service.platform.tables import ApiKey

    token = make_key(["read"])
    with db_engine.connect() as c:
        row = c.execute(select(ApiKey.token_hash, ApiKey.prefix)).one()
    assert row.token_hash == hash_token(token) and token not in row.token_hash
    assert token.startswith(row.prefix)


def test_missing_malformed_unknown_tokens(client):
    for headers in (
        {},
        {"Authorization": "Basic abc"},
        {"Authorization": "Bearer"},
        bearer("unknown"),
        bearer("test-admin-tokenX"),
    ):
        r = client.get("/v1/devices", headers=headers)
        assert r.status_code == 401, headers
        assert r.headers["www-authenticate"] == "Bearer"
        assert r.headers["content-type"] == "application/problem+json"
        assert r.json()["status"] == 401


def test_admin_token_has_every_scope(client, admin_headers):
    assert client.get("/v1/devices", headers=admin_headers).status_code == 200
    r = client.post("/v1/devices/A1/runs", json=RUN, headers=admin_headers)
    assert r.status_code == 201


def test_scopes(client, make_key):
    read = make_key(["read"])
    write = make_key(["runs:write"])
    assert client.get("/v1/devices", headers=bearer(read)).status_code == 200
    assert client.get("/v1/devices", headers=bearer(write)).status_code == 403
    r = client.post("/v1/devices/A1/runs", json=RUN, headers=bearer(read))
    assert r.status_code == 403 and r.json()["status"] == 403
    assert client.post("/v1/devices/A1/runs", json=RUN, headers=bearer(write)).status_code == 201
    admin_key = make_key(["admin"])
    assert client.get("/v1/devices/A1", headers=bearer(admin_key)).status_code == 200


def test_serial_bound_key(client, make_key, admin_headers):
    for serial in ("LINE3-1", "LINE4-1"):
        client.post(f"/v1/devices/{serial}/runs", json=RUN, headers=admin_headers)
    key = make_key(["read", "runs:write"], serial_pattern="LINE3-*")
    assert client.get("/v1/devices/LINE3-1", headers=bearer(key)).status_code == 200
    assert client.get("/v1/devices/LINE4-1", headers=bearer(key)).status_code == 403
    assert client.get("/v1/devices/LINE4-1/runs", headers=bearer(key)).status_code == 403
    listed = client.get("/v1/devices", headers=bearer(key)).json()["items"]
    assert [d["serial"] for d in listed] == ["LINE3-1"]


def test_revoked_key_401(client, make_key):
    from service.platform.db import session_scope
    from service.queries.keys import list_keys, revoke_key

    token = make_key(["read"])
    assert client.get("/v1/devices", headers=bearer(token)).status_code == 200
    with session_scope(client.app.state.session_factory) as s:
        revoke_key(s, list_keys(s)[0].id)
    assert client.get("/v1/devices", headers=bearer(token)).status_code == 401


def test_open_endpoints_need_no_token(client):
    for path in ("/healthz", "/readyz", "/metrics", "/openapi.json", "/docs"):
        assert client.get(path).status_code == 200, path


def test_tokens_never_logged(client, make_key, caplog):
    token = make_key(["read"])
    with caplog.at_level(logging.DEBUG):
        client.get("/v1/devices", headers=bearer(token))
        client.get("/v1/devices", headers=bearer("wrong-token-value"))
    assert token not in caplog.text and "wrong-token-value" not in caplog.text
    assert "test-admin-token" not in caplog.text
