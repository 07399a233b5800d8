"""Database plumbing: engines, sessions, naming convention, UTC timestamps."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta, timezone

import pytest
from sqlalchemy import text

from service.platform.db import (
    is_postgres,
    make_engine,
    make_session_factory,
    naming_convention,
    session_scope,
)
from service.platform.tables import Base, Device


def test_sqlite_pragmas(tmp_path):
    engine = make_engine(f"sqlite:///{tmp_path / 'x.db'}")
    with engine.connect() as c:
        assert c.execute(text("PRAGMA journal_mode")).scalar() == "wal"
        assert c.execute(text("PRAGMA foreign_keys")).scalar() == 1
        assert c.execute(text("PRAGMA busy_timeout")).scalar() >= 1000
    assert not is_postgres(engine)
    engine.dispose()


def test_naming_convention():
    assert Base.metadata.naming_convention == naming_convention
    names = {c.name for t in Base.metadata.tables.values() for c in t.constraints}
    assert {"pk_runs", "uq_runs_device_id_sha256", "fk_runs_device_id_devices"} <= names


def test_session_scope_commits_and_rolls_back(db_engine, settings):
    factory = make_session_factory(db_engine)
    with session_scope(factory) as s:
        s.add(Device(serial="A"))
    with pytest.raises(RuntimeError), session_scope(factory) as s:
        s.add(Device(serial="B"))
        s.flush()
        raise RuntimeError("boom")
    with session_scope(factory) as s:
        assert [d.serial for d in s.query(Device).all()] == ["A"]


def test_timestamps_are_aware_utc(db_engine, settings):
    factory = make_session_factory(db_engine)
    local = datetime(2026, 1, 1, 12, 0, tzinfo=timezone(timedelta(hours=2)))
    with session_scope(factory) as s:
        s.add(Device(serial="T", last_upload_at=local))
    with session_scope(factory) as s:
        d = s.query(Device).filter_by(serial="T").one()
        assert d.created_at.tzinfo is not None and d.created_at.utcoffset() == timedelta(0)
        assert d.last_upload_at == local and d.last_upload_at.tzinfo == UTC
