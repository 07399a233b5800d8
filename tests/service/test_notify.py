"""Changes pushed by the database: the notice codec, `publish` (sent on commit, never on
rollback), and on PostgreSQL two apps on one database, where an activation or a key
revocation through one reaches the other's cache well before any poll could (polls set to
60 s), also after the listening connection was killed. On SQLite the poll is the only way.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator

import psycopg
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import text, update
from starlette.websockets import WebSocketDisconnect

from service.platform.db import session_scope
from service.platform.tables import Device
from service.serving.notify import CHANNEL, Activation, Revocation, decode, encode, publish
from tests.processes import wait_until
from tests.service.helpers import ADMIN, seed_device, train

#: Longer than any test here: whatever arrives in time was pushed, not polled.
SLOW_POLL = {"activation_poll_s": 60.0, "activation_poll_listening_s": 60.0}


# ------------------------------------------------------------------------------ codec


def test_the_codec_round_trips_and_is_small():
    for change in (Activation("LINE3-001", 7), Revocation(42)):
        payload = encode(change)
        assert decode(payload) == change
        assert len(payload.encode()) < 100 and " " not in payload
    assert encode(Activation("A-1", 2)) == '{"serial":"A-1","version":2}'
    assert encode(Revocation(3)) == '{"key_id":3}'


@pytest.mark.parametrize(
    "payload",
    [
        "",
        "not json",
        "[1, 2]",
        "{}",
        '{"serial": "A-1"}',
        '{"serial": "A-1", "version": "2"}',
        '{"serial": "A-1", "version": true}',
        '{"serial": 5, "version": 2}',
        '{"key_id": "3"}',
        '{"key_id": null}',
    ],
)
def test_payloads_it_does_not_know_decode_to_none(payload):
    assert decode(payload) is None


# ------------------------------------------------------------------ publish, one app


def _pg_only(db_url: str) -> None:
    if not db_url.startswith("postgresql"):
        pytest.skip("LISTEN/NOTIFY is PostgreSQL's")


def _libpq(db_url: str) -> str:
    return db_url.replace("postgresql+psycopg://", "postgresql://")


def test_publish_sends_on_commit_only(db_url, db_engine):
    _pg_only(db_url)
    with psycopg.connect(_libpq(db_url), autocommit=True) as listener:
        listener.execute(f"LISTEN {CHANNEL}")
        with db_engine.connect() as conn:
            publish(conn, Activation("ROLLED-1", 1))
            conn.rollback()
        with db_engine.begin() as conn:
            publish(conn, Activation("KEPT-1", 2))
            publish(conn, Revocation(9))
        got = [decode(n.payload) for n in listener.notifies(timeout=1.0, stop_after=2)]
    assert got == [Activation("KEPT-1", 2), Revocation(9)]


def test_sqlite_has_no_listener_and_polls_at_the_normal_pace(db_url, settings):
    if not db_url.startswith("sqlite"):
        pytest.skip("the SQLite case")
    from service.app import create_app

    with TestClient(create_app(settings)) as client:
        assert client.app.state.change_listener is None
        cache = client.app.state.model_cache
        assert not cache.listening and cache.poll_interval() == settings.activation_poll_s
        with client.app.state.engine.begin() as conn:
            publish(conn, Activation("X-1", 1))  # a no-op, not an error


# ----------------------------------------------------------- the cache's bookkeeping


def test_a_notice_just_before_a_stream_watches_is_not_left_to_the_poll(settings):
    """The stream read version 1, then a notice of version 2 arrived while the serial was
    unwatched: watching asks the database at once."""
    from service.app import create_app

    with TestClient(create_app(settings.model_copy(update=SLOW_POLL))) as client:
        seed_device(client, "RACE-1")
        for _ in range(2):
            assert train(client, "RACE-1", {"params": {"sigma": 10.0}}).status_code == 201
        cache = client.app.state.model_cache
        cache.note_activation("RACE-1", 2)  # unwatched: not tracked
        before = cache.refreshes
        cache.watch("RACE-1", 1)
        try:
            wait_until(lambda: cache.active_version("RACE-1") == 2, 2.0, "the refresh")
        finally:
            cache.unwatch("RACE-1")
        assert cache.refreshes == before + 1
        cache.note_revocation(77)
        cache.watch_key(77)  # opened with a key revoked a moment ago
        assert cache.is_revoked(77)
        cache.unwatch_key(77)


def test_a_refresh_never_undoes_a_newer_notice(client, monkeypatch):
    from service.serving import cache as cache_module

    seed_device(client, "RACE-2")
    cache = client.app.state.model_cache
    cache.watch("RACE-2", 1)
    real = cache_module.queries.active_versions

    def stale_read(session, serials):
        found = real(session, serials)
        cache.note_activation("RACE-2", 3)  # arrives while the read is in flight
        return {**found, "RACE-2": 1}

    monkeypatch.setattr(cache_module.queries, "active_versions", stale_read)
    try:
        cache.refresh_active()
        assert cache.active_version("RACE-2") == 3
    finally:
        cache.unwatch("RACE-2")


# ----------------------------------------------------------- two apps on PostgreSQL


@contextlib.contextmanager
def _replica(settings, **overrides) -> Iterator[TestClient]:
    """Another app on the same database, its listener connected."""
    from service.app import create_app

    with TestClient(create_app(settings.model_copy(update=overrides))) as replica:
        listener = replica.app.state.change_listener
        wait_until(lambda: replica.app.state.model_cache.listening, 10.0, "the listener")
        assert listener.connections == 1
        yield replica


@pytest.fixture
def two_apps(db_url, settings):
    """(A, B): two apps on one PostgreSQL database, both polling only every 60 s; device
    PUSH-1 with versions 1 and 2 (2 active)."""
    _pg_only(db_url)
    with _replica(settings, **SLOW_POLL) as a, _replica(settings, **SLOW_POLL) as b:
        seed_device(a, "PUSH-1")
        for _ in range(2):
            assert train(a, "PUSH-1", {"params": {"sigma": 10.0}}).status_code == 201
        yield a, b


def _seen_within(cache, serial: str, version: int, timeout: float) -> float:
    started = time.monotonic()
    wait_until(lambda: cache.active_version(serial) == version, timeout, f"v{version}", 0.002)
    return time.monotonic() - started


def test_an_activation_through_one_app_reaches_the_other_at_once(two_apps):
    a, b = two_apps
    cache = b.app.state.model_cache
    cache.watch("PUSH-1", 2)
    try:
        latencies = []
        for version in (1, 2, 1):
            started = time.monotonic()
            r = a.post(f"/v1/devices/PUSH-1/models/{version}/activate", headers=ADMIN)
            assert r.status_code == 200, r.text
            _seen_within(cache, "PUSH-1", version, 2.0)
            latencies.append(time.monotonic() - started)  # the request included
        # training that activates (the worker's transaction) notifies too
        assert train(a, "PUSH-1", {"params": {"sigma": 10.0}}).json()["version"] == 3
        _seen_within(cache, "PUSH-1", 3, 2.0)
    finally:
        cache.unwatch("PUSH-1")
    assert max(latencies) < 1.0, latencies  # the poll would take up to 60 s
    assert cache.refreshes <= 1  # at most the one when B's listener connected


def test_a_revoked_key_closes_the_other_apps_open_stream(two_apps, open_ws):
    from service.queries.keys import create_key, revoke_key

    a, b = two_apps
    with session_scope(a.app.state.session_factory) as session:
        key, token = create_key(session, "soon-revoked", ["stream"])
        key_id = key.id
    headers = {"Authorization": f"Bearer {token}"}
    with open_ws(b, "/v1/devices/PUSH-1/stream", headers=headers) as ws:
        ws.send_json({"type": "start", "axes": ["x"]})
        assert ws.receive_json()["type"] == "ready"
        with session_scope(a.app.state.session_factory) as session:  # as `drift keys revoke`
            revoke_key(session, key_id)
        revoked = time.monotonic()
        wait_until(lambda: b.app.state.model_cache.is_revoked(key_id), 2.0, "the notice", 0.002)
        ws.send_json({"type": "samples", "seq": 1, "t_s": [10.0], "x": [0.0]})
        out = ws.receive_json()
        assert out["type"] == "error" and out["status"] == 401, out
        with pytest.raises(WebSocketDisconnect) as closed:
            ws.receive_json()
    assert closed.value.code == 1008
    assert time.monotonic() - revoked < 1.0


def test_the_listener_reconnects_after_its_connection_is_killed_and_refreshes(
    two_apps, db_engine, caplog, monkeypatch
):
    from service.serving import listener as listener_module

    monkeypatch.setattr(listener_module, "BACKOFF_S", 1.0)  # a window to change things in
    a, b = two_apps
    listener = b.app.state.change_listener
    cache = b.app.state.model_cache
    before = cache.refreshes
    cache.watch("PUSH-1", 2)  # PUSH-1's notices came moments ago: watching reads once
    wait_until(lambda: cache.refreshes == before + 1, 5.0, "the refresh at the watch")
    refreshes = cache.refreshes
    try:
        with db_engine.begin() as conn:
            conn.execute(text("SELECT pg_terminate_backend(:pid)"), {"pid": listener.backend_pid})
        wait_until(lambda: not cache.listening, 5.0, "the listener to notice the drop")
        # the poller reads once at once (and then every 60 s)
        wait_until(lambda: cache.refreshes == refreshes + 1, 5.0, "the refresh at the drop")
        # while nobody listens in B: an activation whose notice B never gets
        with db_engine.begin() as conn:
            conn.execute(update(Device).where(Device.serial == "PUSH-1").values(active_version=1))
            publish(conn, Activation("PUSH-1", 1))
        assert cache.active_version("PUSH-1") == 2
        wait_until(lambda: listener.connections == 2, 10.0, "the listener to reconnect")
        _seen_within(cache, "PUSH-1", 1, 2.0)  # the refresh after reconnecting
        assert cache.refreshes == refreshes + 2
        # and notices flow again
        r = a.post("/v1/devices/PUSH-1/models/2/activate", headers=ADMIN)
        assert r.status_code == 200
        assert _seen_within(cache, "PUSH-1", 2, 1.0) < 1.0
    finally:
        cache.unwatch("PUSH-1")
    warnings = [r for r in caplog.records if r.name == "service.serving.listener"]
    assert any(r.levelname == "WARNING" and "disconnected" in r.message for r in warnings)
