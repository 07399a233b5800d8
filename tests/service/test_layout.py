"""The house rules a reader relies on, checked: SQL lives in `service/queries/`, and the
routers reach the process's objects only through `service/api/deps.py`."""

from __future__ import annotations

import ast
from pathlib import Path

SERVICE = Path(__file__).resolve().parents[2] / "service"
#: SQLAlchemy's statement builders: a module that imports one writes SQL.
SQL = {"select", "insert", "update", "delete", "text"}
#: Besides queries/: the schema itself, the engine's set-up, and the one NOTIFY statement.
SQL_ALLOWED = {"platform/tables.py", "platform/db.py", "serving/notify.py"}


def _modules():
    for path in sorted(SERVICE.rglob("*.py")):
        yield path.relative_to(SERVICE).as_posix(), ast.parse(path.read_text())


def test_sql_lives_in_the_queries():
    writers = []
    for name, tree in _modules():
        if name.startswith("queries/") or name in SQL_ALLOWED:
            continue
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("sqlalchemy"):
                found = SQL & {alias.name for alias in node.names}
                if found:
                    writers.append(f"{name}: {sorted(found)}")
    assert not writers, writers


def test_routers_reach_app_state_only_through_deps():
    reach = []
    for name, tree in _modules():
        if not name.startswith("api/") or name == "api/deps.py":
            continue
        for node in ast.walk(tree):
            if isinstance(node, ast.Attribute) and node.attr == "state":
                reach.append(f"{name}:{node.lineno}")
    assert not reach, reach
