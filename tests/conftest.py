"""Shared fixtures: databases (SQLite and PostgreSQL), app, client, keys, uploads, live server."""

from __future__ import annotations

import os
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from sqlalchemy import Engine, create_engine, func, select, text
from sqlalchemy.engine import make_url

from tests.processes import ADMIN_TOKEN, drift_serve_process
from tests.skips import unavailable
from tests.streams import PORTS, connect
from tests.tally import TALLY

DEFAULT_PG_URL = "postgresql+psycopg://postgres@127.0.0.1:5432/test"

# ------------------------------------------------------------------- order and tally


def pytest_collection_modifyitems(config, items) -> None:
    """The files holding a `slow` test first, the longest first (`slow(minutes=…)`, a rough
    figure; 1 unless given), each file's tests together and in order: pytest-xdist deals
    files out in this order, so the long ones start at once instead of running alone at
    the end."""
    minutes: dict = {}
    for item in items:
        marker = item.get_closest_marker("slow")
        if marker is not None:
            given = float(marker.kwargs.get("minutes", 1))
            minutes[item.path] = max(minutes.get(item.path, 0.0), given)
    items.sort(key=lambda item: -minutes.get(item.path, 0.0))  # stable: order kept within


def pytest_sessionfinish(session) -> None:
    """A pytest-xdist worker sends its tally to the controller."""
    output = getattr(session.config, "workeroutput", None)
    if output is not None:
        output["trust_tally"] = TALLY.dumps()


@pytest.hookimpl(optionalhook=True)
def pytest_testnodedown(node, error) -> None:
    """The controller adds up a finished worker's tally."""
    sent = getattr(node, "workeroutput", {}).get("trust_tally")
    if sent:
        TALLY.merge(sent)


def pytest_terminal_summary(terminalreporter, exitstatus, config) -> None:
    counts = TALLY.counts
    if not counts:
        return
    tr = terminalreporter
    tr.section("trust tally (inputs tried / faults injected → outcomes)")
    for kind in sorted(counts):
        outcomes = ", ".join(f"{o}={n}" for o, n in sorted(counts[kind].items()))
        total = sum(counts[kind].values())
        tr.write_line(f"{kind:<44} total={total:<6} {outcomes}")
    path = os.environ.get("DRIFT_TRUST_REPORT")
    if path:
        Path(path).write_text(TALLY.dumps())


@pytest.fixture(scope="session")
def _pg_database() -> Iterator[str]:
    """A throwaway PostgreSQL database for this test session (dropped at the end)."""
    base = make_url(os.environ.get("DRIFT_TEST_POSTGRES_URL", DEFAULT_PG_URL))
    name = f"drift_test_{os.getpid()}_{uuid.uuid4().hex[:8]}"
    try:
        admin = create_engine(
            base, isolation_level="AUTOCOMMIT", connect_args={"connect_timeout": 3}
        )
        with admin.connect() as connection:
            connection.execute(text(f'CREATE DATABASE "{name}"'))
    except Exception as exc:
        unavailable("PostgreSQL", f"{type(exc).__name__}: {exc}".splitlines()[0])
    try:
        yield base.set(database=name).render_as_string(hide_password=False)
    finally:
        with admin.connect() as connection:
            connection.execute(text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
        admin.dispose()


@pytest.fixture(scope="session", params=["sqlite", "postgresql"])
def db_url(request, tmp_path_factory) -> str:
    """A migrated database URL, once per backend and test session."""
    from service.platform.db import upgrade

    if request.param == "sqlite":
        url = f"sqlite:///{tmp_path_factory.mktemp('db') / 'drift.db'}"
    else:
        url = request.getfixturevalue("_pg_database")
    upgrade(url)
    return url


@pytest.fixture(scope="session")
def _engines() -> Iterator[dict[str, Engine]]:
    engines: dict[str, Engine] = {}
    yield engines
    for engine in engines.values():
        engine.dispose()


@pytest.fixture
def db_engine(db_url: str, _engines: dict[str, Engine]) -> Engine:
    """An engine on the test database (shared per session; for assertions and cleanup)."""
    from service.platform.db import make_engine

    if db_url not in _engines:
        _engines[db_url] = make_engine(db_url)
    return _engines[db_url]


def _empty_tables(engine: Engine) -> None:
    from service.platform.tables import Base

    with engine.begin() as connection:
        for table in reversed(Base.metadata.sorted_tables):
            connection.execute(table.delete())


@pytest.fixture
def row_counts(db_engine: Engine) -> Callable[[], dict[str, int]]:
    """A function returning {table: number of rows} (to check that bad input wrote nothing)."""
    from service.platform.tables import Base

    def counts() -> dict[str, int]:
        with db_engine.connect() as connection:
            return {
                t.name: connection.scalar(select(func.count()).select_from(t))
                for t in Base.metadata.sorted_tables
            }

    return counts


@pytest.fixture
def settings(db_url: str, db_engine: Engine):
    """Settings for the test database, with the admin token, an in-process worker and a data
    plane on a free port."""
    from service.platform.settings import Settings

    _empty_tables(db_engine)
    yield Settings(
        database_url=db_url, admin_token=ADMIN_TOKEN, in_process_worker=True, stream_port=0
    )
    _empty_tables(db_engine)


@pytest.fixture
def app(settings):
    """The application for `settings` (lifespan not started; use `client`)."""
    from service.app import create_app

    return create_app(settings)


@pytest.fixture
def client(app):
    """A TestClient with the lifespan running (WebSockets work through it too)."""
    from fastapi.testclient import TestClient

    with TestClient(app) as test_client:
        yield test_client


@pytest.fixture(params=PORTS)
def port(request) -> str:
    """The port a stream test runs against: "api" or "dataplane" (tests/streams.py)."""
    return request.param


@pytest.fixture
def open_ws(port):
    """open_ws(client, url, headers=None): a WebSocket to the client's app on `port`, with
    the test client's interface."""
    return lambda client, url, headers=None: connect(client, url, port, headers)


@pytest.fixture
def admin_headers() -> dict[str, str]:
    """Headers authenticating with the admin token (every scope)."""
    return {"Authorization": f"Bearer {ADMIN_TOKEN}"}


@pytest.fixture
def make_key(client) -> Callable[..., str]:
    """make_key(scopes, serial_pattern=None) -> a new token with those scopes."""
    from service.platform.db import session_scope
    from service.queries.keys import create_key

    def make(scopes, serial_pattern: str | None = None, name: str = "test") -> str:
        if isinstance(scopes, str):
            scopes = [scopes]
        with session_scope(client.app.state.session_factory) as session:
            _key, token = create_key(session, name, list(scopes), serial_pattern)
        return token

    return make


@pytest.fixture
def upload_run(admin_headers) -> Callable:
    """upload_run(client, serial, body) -> the response of POST /v1/devices/{serial}/runs."""

    def upload(client, serial: str, body: dict, headers: dict | None = None):
        return client.post(
            f"/v1/devices/{serial}/runs",
            json=body,
            headers=admin_headers if headers is None else headers,
        )

    return upload


@pytest.fixture
def live_server(tmp_path) -> Iterator[str]:
    """A real `drift serve` process on a free port with a temporary SQLite DB; yields its URL."""
    with drift_serve_process(tmp_path) as server:
        yield server["url"]
