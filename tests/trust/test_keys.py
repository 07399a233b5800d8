"""Keys: serial binding, read-only keys, revocation on every replica, tokens never stored
or logged, per-key rate limit, CORS closed unless configured. SQLite and PostgreSQL.
"""

from __future__ import annotations

import json
import logging
import subprocess
import time
import types

import pytest
from sqlalchemy import inspect, select
from starlette.websockets import WebSocketDisconnect
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from tests.processes import drift_command
from tests.service.helpers import ADMIN, run_body, seed_device, sim_runs, train
from tests.trust.conftest import OTHER, OWN
from tests.trust.helpers import ws_url

PATTERN = "LINE3-*"
NEW_RUN = run_body(sim_runs(1, n_samples=64, axes=("x", "y"), seed=99)[0])
COMP_BODY = {"t_s": [5.0, 6.0, 7.0], "axes": {"x": [0.1, 0.2, 0.3], "y": [0.0, 0.1, 0.0]}}


def bearer(token: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


@pytest.fixture
def devices(client, monkeypatch):
    """OWN (LINE3-001) and OTHER (OTHER-001), each with 3 runs and a trained version 1."""
    info = {}
    for serial in (OWN, OTHER, "LINEX3-9"):
        run_ids = seed_device(client, serial, axes=("x", "y"))
        r = train(client, serial)
        assert r.status_code == 201, r.text
        jobs = client.get(f"/v1/devices/{serial}/models/1", headers=ADMIN)
        assert jobs.status_code == 200
        info[serial] = {"run_id": run_ids[0]}
    # a job id per device, for GET /v1/jobs/{id}
    from service.platform.tables import Device, Job

    with client.app.state.session_factory() as session:
        for serial in info:
            info[serial]["job_id"] = session.scalar(
                select(Job.id)
                .join(Device, Device.id == Job.device_id)
                .where(Device.serial == serial)
            )
    return info


def operations(serial: str, info: dict) -> list[tuple[str, str, str, dict | None]]:
    """(scope needed, method, path, json body) of every device operation for `serial`."""
    rid, jid = info[serial]["run_id"], info[serial]["job_id"]
    d = f"/v1/devices/{serial}"
    return [
        ("read", "GET", d, None),
        ("read", "GET", f"{d}/runs", None),
        ("read", "GET", f"{d}/runs/{rid}", None),
        ("read", "GET", f"{d}/runs/{rid}/samples", None),
        ("read", "GET", f"{d}/models", None),
        ("read", "GET", f"{d}/models/1", None),
        ("read", "GET", f"{d}/models/1/sigma-curve", None),
        ("read", "GET", f"/v1/jobs/{jid}", None),
        ("runs:write", "POST", f"{d}/runs", NEW_RUN),
        ("models:write", "POST", f"{d}/models", {}),
        ("models:write", "POST", f"{d}/models/1/activate", None),
        ("stream", "POST", f"{d}/compensate", COMP_BODY),
        ("admin", "DELETE", f"{d}/runs/{rid}", None),
    ]


def _state(client, serial: str) -> dict:
    r = client.get(f"/v1/devices/{serial}", headers=ADMIN)
    return r.json() if r.status_code == 200 else {"status": r.status_code}


def _ws_outcome(
    open_ws, client, serial: str, token: str, in_start: bool
) -> tuple[int, dict | None]:
    """(close code or 0 when ready, error message) of a stream opened with `token` (on the
    port of `open_ws`)."""
    headers = {} if in_start else bearer(token)
    start = {"type": "start", "axes": ["x"], **({"token": token} if in_start else {})}
    with open_ws(client, f"/v1/devices/{serial}/stream", headers=headers) as ws:
        ws.send_json(start)
        first = ws.receive_json()
        if first["type"] == "ready":
            return 0, first
        try:
            ws.receive_json()
        except WebSocketDisconnect as closed:
            return closed.code, first
    return -1, first


def test_serial_bound_key_cannot_touch_other_devices(
    open_ws, client, make_key, devices, row_counts, tally
):
    full = make_key(["runs:write", "models:write", "stream", "read"], PATTERN, name="line3")
    bound_admin = make_key(["admin"], PATTERN, name="line3-admin")
    for token, label in ((full, "all scopes"), (bound_admin, "admin scope")):
        for serial in (OTHER, "LINEX3-9"):  # LINEX3-9: would match if `-` or `*` leaked
            before, state = row_counts(), _state(client, serial)
            for scope, method, path, body in operations(serial, devices):
                if scope == "admin" and label != "admin scope":
                    continue
                r = client.request(method, path, json=body, headers=bearer(token))
                tally(f"keys: bound key ({label}) on another device, HTTP", str(r.status_code))
                assert r.status_code == 403, (label, method, path, r.status_code, r.text)
                assert r.headers["content-type"].startswith("application/problem+json")
            for in_start in (False, True):
                code, msg = _ws_outcome(open_ws, client, serial, token, in_start)
                tally(f"keys: bound key ({label}) on another device, WS", f"closed {code}")
                assert code == 1008 and msg["status"] == 403, (code, msg)
            assert row_counts() == before, f"{label} changed something on {serial}"
            assert _state(client, serial) == state
        listed = client.get("/v1/devices", headers=bearer(token)).json()["items"]
        assert {d["serial"] for d in listed} == {OWN}, listed
        tally("keys: device list of a bound key shows only its devices", "ok")
    # control: the same key works on its own device (so the 403s above are about the serial)
    for scope, method, path, body in operations(OWN, devices):
        if scope == "admin":
            continue
        r = client.request(method, path, json=body, headers=bearer(full))
        tally("keys: bound key on its own device (control), HTTP", f"{r.status_code // 100}xx")
        assert r.status_code < 300, (method, path, r.status_code, r.text)
    code, _ = _ws_outcome(open_ws, client, OWN, full, in_start=False)
    assert code == 0
    tally("keys: bound key on its own device (control), WS", "ready")


def test_read_key_cannot_change_anything(open_ws, client, make_key, devices, row_counts, tally):
    read = make_key(["read"], name="reader")
    before = row_counts()
    states = {s: _state(client, s) for s in (OWN, OTHER)}
    for serial in (OWN, OTHER):
        for scope, method, path, body in operations(serial, devices):
            r = client.request(method, path, json=body, headers=bearer(read))
            if scope == "read":
                assert r.status_code == 200, (path, r.text)
                tally("keys: read key, reads", "200")
            else:
                tally("keys: read key, writes", str(r.status_code))
                assert r.status_code == 403, (method, path, r.status_code)
        r = client.post(f"/v1/devices/NEW-{serial}/runs", json=NEW_RUN, headers=bearer(read))
        assert r.status_code == 403
        tally("keys: read key, writes", str(r.status_code))
        code, msg = _ws_outcome(open_ws, client, serial, read, in_start=True)
        tally("keys: read key, stream", f"closed {code}")
        assert code == 1008 and msg["status"] == 403
    assert row_counts() == before
    assert {s: _state(client, s) for s in (OWN, OTHER)} == states


def test_revoked_key_stops_at_once_on_every_replica(
    open_ws, client, settings, make_key, devices, tally
):
    """Two app instances on one database (replicas): a key revoked through one is refused
    by both at the very next request (no cache of keys)."""
    from fastapi.testclient import TestClient

    from service.app import create_app
    from service.platform.db import session_scope
    from service.platform.tables import ApiKey
    from service.queries.keys import revoke_key

    token = make_key(["read", "stream"], name="soon-revoked")
    with (
        TestClient(create_app(settings)) as replica,
        open_ws(client, f"/v1/devices/{OWN}/stream", headers=bearer(token)) as open_a,
        open_ws(replica, f"/v1/devices/{OWN}/stream", headers=bearer(token)) as open_b,
    ):
        for app_client in (client, replica):
            assert app_client.get(f"/v1/devices/{OWN}", headers=bearer(token)).status_code == 200
            assert _ws_outcome(open_ws, app_client, OWN, token, in_start=True)[0] == 0
        for ws in (open_a, open_b):
            ws.send_json({"type": "start", "axes": ["x"]})
            assert ws.receive_json()["type"] == "ready"
        with session_scope(client.app.state.session_factory) as session:
            key_id = session.scalar(select(ApiKey.id).where(ApiKey.name == "soon-revoked"))
            revoke_key(session, key_id)
        revoked_at = time.monotonic()
        for name, app_client in (("replica A", client), ("replica B", replica)):
            r = app_client.get(f"/v1/devices/{OWN}", headers=bearer(token))
            tally("keys: revoked key, next request", f"{name} {r.status_code}")
            assert r.status_code == 401
            code, msg = _ws_outcome(open_ws, app_client, OWN, token, in_start=True)
            tally("keys: revoked key, next stream", f"{name} closed {code}")
            assert code == 1008 and msg["status"] == 401
        # streams opened before the revocation end within a poll (0.5 s) at their next frame
        for name, ws in (("replica A", open_a), ("replica B", open_b)):
            t = 10.0
            while True:
                t += 1.0
                ws.send_json({"type": "samples", "seq": 1, "t_s": [t], "x": [0.0]})
                out = ws.receive_json()
                if out["type"] == "error":
                    break
                assert out["type"] == "compensated"
                assert time.monotonic() - revoked_at < 3.0, "open stream not ended"
                time.sleep(0.05)
            elapsed = time.monotonic() - revoked_at
            with pytest.raises(WebSocketDisconnect) as closed:
                ws.receive_json()
            tally(
                "keys: stream open before its key was revoked",
                f"{name} closed {closed.value.code} + error {out['status']}",
            )
            assert out["status"] == 401 and closed.value.code == 1008
            assert elapsed < 1.5, elapsed


def _all_text(engine) -> str:
    """Every value of every table of the database, as one string."""
    chunks = []
    with engine.connect() as connection:
        for table in inspect(connection).get_table_names():
            for row in connection.exec_driver_sql(f'SELECT * FROM "{table}"'):
                for value in row:
                    if isinstance(value, bytes | memoryview):
                        chunks.append(bytes(value).decode("latin-1"))
                    else:
                        chunks.append(str(value))
    return "\n".join(chunks)


def test_tokens_never_in_database_or_logs(
    open_ws, client, make_key, devices, db_engine, caplog, tally
):
    caplog.set_level(logging.DEBUG)
    tokens = [
        make_key(s, p, name=f"k{i}")
        for i, (s, p) in enumerate(
            [(["read"], None), (["stream"], PATTERN), (["runs:write", "read"], "OTHER-*")]
        )
    ]
    for token in tokens:
        client.get(f"/v1/devices/{OWN}", headers=bearer(token))
        client.get(f"/v1/devices/{OWN}?token={token}", headers=bearer(token))
        client.post(f"/v1/devices/{OWN}/runs", json=NEW_RUN, headers=bearer(token))
        client.post(f"/v1/devices/{OWN}/compensate", json=COMP_BODY, headers=bearer(token))
        _ws_outcome(open_ws, client, OWN, token, in_start=True)
        _ws_outcome(open_ws, client, OTHER, token, in_start=False)
        client.get("/v1/devices", headers=bearer(token + "x"))  # a wrong token is not logged
    text = _all_text(db_engine)
    # the service's own records (httpx, the test client's library, logs the URLs it sends)
    logs = "\n".join(
        f"{r.name} {r.getMessage()} {r.args!r}"
        for r in caplog.records
        if not r.name.startswith(("httpx", "httpcore", "websockets"))  # the test's clients
    )
    for token in tokens:
        secret = token[12:]  # the first 12 characters are the stored, displayed prefix
        tally("keys: tokens searched in the database", "absent" if secret not in text else "FOUND")
        tally("keys: tokens searched in the logs", "absent" if secret not in logs else "FOUND")
        assert secret not in text
        assert secret not in logs
    assert "request_id=" in logs  # the access log was captured


def test_tokens_never_in_a_served_process_log(trained_server, tally, port):
    """`drift keys create` on the served database; use the token every way; grep the log."""
    out = subprocess.run(
        [*drift_command(), "keys", "create", "--name", "grep-me", "--scopes", "read,stream"],
        env={**trained_server.env, "DRIFT_LOG_LEVEL": "DEBUG"},
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    )
    token = out.stdout.strip()
    assert token.startswith("drk_")
    assert token not in out.stderr
    import httpx

    url = trained_server.url
    httpx.get(f"{url}/v1/devices/{OWN}", headers=bearer(token))
    httpx.get(f"{url}/v1/devices/{OWN}?access_token={token}", headers=bearer(token + "0"))
    with connect(ws_url(trained_server.base(port), OWN)) as ws:
        ws.send(json.dumps({"type": "start", "axes": ["x"], "token": token}))
        assert json.loads(ws.recv(timeout=10))["type"] == "ready"
    with connect(ws_url(trained_server.base(port), OWN)) as ws:
        ws.send(json.dumps({"type": "start", "axes": ["x"], "token": token + "0"}))
        try:
            while True:
                ws.recv(timeout=10)
        except ConnectionClosed:
            pass
    listed = subprocess.run(
        [*drift_command(), "keys", "list"],
        env=trained_server.env,
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    )
    time.sleep(0.3)  # let the server flush its last log lines
    log = trained_server.log()
    for where, text in (("serve log", log), ("keys list output", listed.stdout + listed.stderr)):
        found = token[12:] in text
        tally(
            "keys: token searched in a served process's output",
            f"{where}: {'FOUND' if found else 'absent'}",
        )
        assert not found, where


def test_rate_limit_per_key_429_with_retry_after(settings, make_key, tally, monkeypatch):
    from service.platform import ratelimit
    from tests.service.helpers import make_client

    # The buckets' clock stands still unless the test moves it: 8 requests are "quick"
    # however long a loaded machine takes to serve them.
    now = [1000.0]
    monkeypatch.setattr(ratelimit, "time", types.SimpleNamespace(monotonic=lambda: now[0]))
    with make_client(settings, rate_limit_per_min=60, rate_limit_burst=5) as limited:
        from service.platform.db import session_scope
        from service.queries.keys import create_key

        with session_scope(limited.app.state.session_factory) as session:
            _k, a = create_key(session, "a", ["read"])
            _k, b = create_key(session, "b", ["read"])
        statuses = [limited.get("/v1/devices", headers=bearer(a)).status_code for _ in range(8)]
        for s in statuses:
            tally("keys: rate limit 60/min burst 5, 8 quick requests", str(s))
        assert statuses == [200] * 5 + [429] * 3, statuses
        r = limited.get("/v1/devices", headers=bearer(a))
        assert r.status_code == 429
        assert r.headers["content-type"].startswith("application/problem+json")
        assert r.json()["status"] == 429
        retry = int(r.headers["Retry-After"])
        assert 1 <= retry <= 2
        # another key has its own bucket; open endpoints are never limited
        assert limited.get("/v1/devices", headers=bearer(b)).status_code == 200
        assert limited.get("/healthz").status_code == 200
        # just before Retry-After the key is still refused; after it, it is served again
        now[0] += retry - 0.5
        assert limited.get("/v1/devices", headers=bearer(a)).status_code == 429
        now[0] += 0.5
        assert limited.get("/v1/devices", headers=bearer(a)).status_code == 200
        tally("keys: rate-limited key served again after Retry-After", "200")
    with make_client(settings) as unlimited:  # default: off
        assert all(
            unlimited.get("/v1/devices", headers=ADMIN).status_code == 200 for _ in range(30)
        )


@pytest.mark.parametrize("origins", [[], ["https://ok.example"]])
def test_cors_closed_unless_configured(settings, origins, tally):
    from tests.service.helpers import make_client

    with make_client(settings, cors_origins=origins) as c:
        for origin in ("https://evil.example", "https://ok.example", "null"):
            simple = c.get("/v1/devices", headers={**ADMIN, "Origin": origin})
            pre = c.options(
                "/v1/devices",
                headers={
                    "Origin": origin,
                    "Access-Control-Request-Method": "POST",
                    "Access-Control-Request-Headers": "authorization",
                },
            )
            allowed = origin in origins
            got = simple.headers.get("access-control-allow-origin")
            pre_got = pre.headers.get("access-control-allow-origin")
            tally(
                f"keys: CORS with origins={origins or 'none'}",
                f"{origin} {'allowed' if got else 'refused'}",
            )
            if allowed:
                assert got == origin and pre_got == origin and pre.status_code == 200
            else:
                assert got is None and pre_got is None
                assert pre.status_code >= 400
                assert "access-control-allow-credentials" not in simple.headers


def test_problems_the_middleware_answers_carry_cors_headers(settings):
    """A body refused before any route (413 by its declared length) reaches a browser of an
    allowed origin as a problem it can read, as a route's own problems do."""
    from tests.service.helpers import make_client

    origin = "https://ok.example"
    small = settings.model_copy(update={"max_body_bytes": 1000})
    with make_client(small, cors_origins=[origin]) as c:
        r = c.post(
            "/v1/devices/D-1/runs",
            content=b"x" * 2000,
            headers={**ADMIN, "Origin": origin, "Content-Type": "application/json"},
        )
        assert r.status_code == 413
        assert r.headers.get("access-control-allow-origin") == origin
