"""Trust tests: fixtures for real processes, throwaway databases, and a tally.

Every test counts what it tried and what happened through the `tally` fixture; the counts
are printed at the end of the session ("trust tally") and, when DRIFT_TRUST_REPORT names a
file, written there as JSON.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import uuid
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
from sqlalchemy import create_engine, text
from sqlalchemy.engine import make_url

from tests.conftest import DEFAULT_PG_URL
from tests.processes import ADMIN_TOKEN, Proc, free_port
from tests.skips import unavailable
from tests.tally import TALLY, Tally

ADMIN = {"Authorization": f"Bearer {ADMIN_TOKEN}"}
PG_BIN = Path(os.environ.get("DRIFT_TEST_PG_BIN", "/usr/lib/postgresql/15/bin"))

# ------------------------------------------------------------------------------- tally


@pytest.fixture(scope="session")
def tally() -> Tally:
    """The session's trust tally (`tests.tally`; printed by `tests/conftest.py`)."""
    return TALLY


# ---------------------------------------------------------------------------- processes


@pytest.fixture
def procs(tmp_path) -> Iterator[Callable[..., Proc]]:
    """procs("serve"|"worker", database_url, **settings) -> a started Proc (stopped at the end).

    Settings are given as DRIFT_* names without the prefix, e.g. job_lease_s=2.
    """
    started: list[Proc] = []

    def start(kind: str, database_url: str, *, wait: bool = True, **settings) -> Proc:
        name = f"{kind}{len(started)}"
        settings = {"log_level": "INFO", **settings}
        if kind == "serve":
            proc = Proc.serve(tmp_path, name, database_url, **settings)
        else:
            proc = Proc.worker(tmp_path, name, database_url, **settings)
        started.append(proc)
        if wait and kind == "serve":
            proc.wait_healthy()
        return proc

    yield start
    for proc in reversed(started):
        proc.stop()


# ---------------------------------------------------------------------------- databases


def _pg_admin_engine():
    base = make_url(os.environ.get("DRIFT_TEST_POSTGRES_URL", DEFAULT_PG_URL))
    return base, create_engine(
        base, isolation_level="AUTOCOMMIT", connect_args={"connect_timeout": 3}
    )


@contextmanager
def fresh_pg_database() -> Iterator[str]:
    """A fresh, migrated database on the shared PostgreSQL, dropped afterwards (skipped if
    PostgreSQL is unreachable, failed under CI)."""
    from service.platform.db import upgrade

    base, admin = _pg_admin_engine()
    name = f"drift_trust_{uuid.uuid4().hex[:10]}"
    try:
        with admin.connect() as connection:
            connection.execute(text(f'CREATE DATABASE "{name}"'))
    except Exception as exc:
        unavailable("PostgreSQL", f"{type(exc).__name__}: {exc}".splitlines()[0])
    url = base.set(database=name).render_as_string(hide_password=False)
    upgrade(url)
    try:
        yield url
    finally:
        with admin.connect() as connection:
            connection.execute(text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
        admin.dispose()


@pytest.fixture
def pg_url() -> Iterator[str]:
    """A fresh, migrated database on the shared PostgreSQL, dropped afterwards."""
    with fresh_pg_database() as url:
        yield url


@pytest.fixture
def sqlite_url(tmp_path) -> str:
    return f"sqlite:///{tmp_path / 'trust.db'}"


class PgCluster:
    """A throwaway PostgreSQL cluster of our own (initdb + pg_ctl, run as `postgres`)."""

    def __init__(self, root: Path, port: int) -> None:
        self.root, self.port = root, port
        self.data = root / "data"
        self.logfile = root / "pg.log"
        self.url = f"postgresql+psycopg://postgres@127.0.0.1:{port}/postgres"

    def _run(self, *args: str, check: bool = True) -> subprocess.CompletedProcess:
        cmd = [str(a) for a in args]
        if os.geteuid() == 0:
            cmd = ["runuser", "-u", "postgres", "--", *cmd]
        return subprocess.run(cmd, check=check, capture_output=True, text=True, timeout=60)

    def init(self) -> None:
        self._run(
            PG_BIN / "initdb", "-D", self.data, "-U", "postgres", "--auth=trust", "-E", "UTF8"
        )

    def start(self) -> None:
        self._run(
            PG_BIN / "pg_ctl",
            "-D",
            self.data,
            "-l",
            self.logfile,
            "-w",
            "-t",
            "30",
            "-o",
            f"-p {self.port} -c listen_addresses=127.0.0.1 -k {self.root} "
            "-c fsync=off -c max_connections=200",
            "start",
        )

    def stop(self, mode: str = "fast") -> None:
        self._run(
            PG_BIN / "pg_ctl", "-D", self.data, "-m", mode, "-w", "-t", "30", "stop", check=False
        )

    def running(self) -> bool:
        return self._run(PG_BIN / "pg_ctl", "-D", self.data, "status", check=False).returncode == 0


@pytest.fixture
def own_pg() -> Iterator[PgCluster]:
    """Our own PostgreSQL cluster on a free port (skipped when the binaries are absent)."""
    if not (PG_BIN / "initdb").exists() or not (PG_BIN / "pg_ctl").exists():
        print(f"\nskipping: no PostgreSQL binaries in {PG_BIN}", file=sys.stderr)
        pytest.skip(f"no initdb/pg_ctl in {PG_BIN}")
    if os.geteuid() == 0 and not shutil.which("runuser"):
        pytest.skip("running as root without runuser: cannot start postgres")
    root = Path(tempfile.mkdtemp(prefix="drift-pg-"))
    if os.geteuid() == 0:
        shutil.chown(root, "postgres", "postgres")
    cluster = PgCluster(root, free_port())
    try:
        cluster.init()
        cluster.start()
        yield cluster
    finally:
        if cluster.running():
            cluster.stop("immediate")
        shutil.rmtree(root, ignore_errors=True)


# ------------------------------------------------------------------ one shared live server

OWN, OTHER = "LINE3-001", "OTHER-001"


@pytest.fixture(scope="module")
def trained_server(tmp_path_factory) -> Iterator[Proc]:
    """A real `drift serve` (SQLite, in-process worker) with two trained devices (x, y):
    `LINE3-001` and `OTHER-001`. Module-scoped; the log must hold no traceback."""
    from tests.trust.helpers import seed_runs, train

    proc = Proc.serve(tmp_path_factory.mktemp("served"), "served")
    try:
        proc.wait_healthy()
        for serial in (OWN, OTHER):
            seed_runs(proc.url, serial)
            assert train(proc.url, serial)["status"] == "succeeded"
        yield proc
    finally:
        proc.stop()
    log = proc.log()
    assert "Traceback" not in log, log[-4000:]
