"""Alembic: upgrade, downgrade, upgrade again, and no difference from service.platform.tables."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from alembic import command
from sqlalchemy import inspect

from service.platform.db import (
    alembic_config,
    current_revision,
    head_revision,
    make_engine,
    upgrade,
)

TABLES = {"devices", "runs", "run_data", "model_versions", "jobs", "api_keys"}


def test_up_down_up_check(db_url, db_engine, settings):
    config = alembic_config(db_url)
    command.check(config)  # autogenerate finds nothing to do
    command.downgrade(config, "base")
    engine = make_engine(db_url)
    try:
        assert not TABLES & set(inspect(engine).get_table_names())
        upgrade(db_url)
        assert set(inspect(engine).get_table_names()) >= TABLES
        assert current_revision(engine) == head_revision()
        indexes = {i["name"] for i in inspect(engine).get_indexes("jobs")}
        assert "uq_jobs_active_device" in indexes
    finally:
        engine.dispose()
    command.check(config)


def test_alembic_ini_works_from_any_cwd(tmp_path):
    """`script_location` is relative to the ini file, not to the working directory."""
    url = f"sqlite:///{tmp_path / 'cwd.db'}"
    code = "from service.platform.db import upgrade; import sys; upgrade(sys.argv[1])"
    subprocess.run([sys.executable, "-c", code, url], cwd=tmp_path, check=True, env=os.environ)
    engine = make_engine(url)
    assert current_revision(engine) == head_revision()
    engine.dispose()


def test_migrations_are_static_and_reversible():
    versions = Path(__file__).parents[2] / "migrations" / "versions"
    paths = [p for p in versions.glob("*.py") if not p.name.startswith("_")]
    assert paths
    for path in paths:
        source = path.read_text()
        assert "def downgrade()" in source
        assert "service.platform.tables" not in source  # migrations do not import the live tables
