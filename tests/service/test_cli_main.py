"""The `drift` command: parser, migrate, keys create/list/revoke."""

from __future__ import annotations

import pytest
from sqlalchemy import select

from service.cli import main as cli
from service.platform.settings import get_settings


@pytest.fixture
def drift(monkeypatch, tmp_path):
    """Run `drift ...` in-process against a temporary SQLite DB; returns (code, out, err)."""
    url = f"sqlite:///{tmp_path / 'cli.db'}"
    monkeypatch.setenv("DRIFT_DATABASE_URL", url)
    get_settings.cache_clear()

    def run(*argv: str) -> int:
        return cli.main(list(argv))

    yield run, url
    get_settings.cache_clear()


def test_parser_subcommands():
    parser = cli.build_parser()
    for argv in (
        ["serve"],
        ["serve", "--host", "0.0.0.0", "--port", "9"],
        ["migrate"],
        ["worker"],
        ["keys", "list"],
        ["keys", "revoke", "3"],
        ["keys", "create", "--name", "n", "--scopes", "read"],
        ["simulate", "--devices", "2", "--runs", "3", "--train"],
    ):
        assert parser.parse_args(argv).func
    with pytest.raises(SystemExit):
        parser.parse_args(["frobnicate"])


def test_migrate(drift):
    run, url = drift
    assert run("migrate") == 0
    from service.platform.db import current_revision, head_revision, make_engine

    engine = make_engine(url)
    assert current_revision(engine) == head_revision()
    engine.dispose()


def test_keys_lifecycle(drift, capsys):
    from service.platform.auth import hash_token
    from service.platform.db import make_engine, make_session_factory, session_scope
    from service.platform.tables import ApiKey
    from service.queries.keys import authenticate

    run, url = drift
    assert (
        run(
            "keys",
            "create",
            "--name",
            "line3",
            "--scopes",
            "runs:write,read",
            "--serial",
            "LINE3-*",
        )
        == 0
    )
    out = capsys.readouterr()
    token = out.out.strip()
    assert token.startswith("drk_") and "\n" not in token
    engine = make_engine(url)
    with session_scope(make_session_factory(engine)) as s:
        key = s.scalar(select(ApiKey))
        assert key.token_hash == hash_token(token) and key.serial_pattern == "LINE3-*"
        assert key.scopes == ["runs:write", "read"]
        principal = authenticate(s, token)
        assert principal is not None and principal.allows_serial("LINE3-9")
        key_id = key.id

    assert run("keys", "list") == 0
    listing = capsys.readouterr().out
    assert "line3" in listing and "LINE3-*" in listing and "active" in listing
    assert token not in listing

    assert run("keys", "revoke", str(key_id)) == 0
    assert run("keys", "list") == 0
    assert "revoked" in capsys.readouterr().out
    with session_scope(make_session_factory(engine)) as s:
        assert authenticate(s, token) is None
    engine.dispose()
    assert run("keys", "revoke", "999") == 1


def test_keys_create_rejects_bad_input(drift, capsys):
    run, _ = drift
    assert run("keys", "create", "--name", "x", "--scopes", "root") == 2
    assert run("keys", "create", "--name", "x", "--scopes", "read", "--serial", "A[1]") == 2
    assert capsys.readouterr().out == ""


def test_serve_tunes_the_garbage_collector():
    import gc

    thresholds = gc.get_threshold()
    try:
        frozen = cli.tune_gc()
        assert frozen == gc.get_freeze_count() > 10_000  # the imports: numpy, FastAPI, …
        assert gc.get_threshold() == cli.GC_THRESHOLDS
    finally:  # the rest of the suite collects as usual
        gc.unfreeze()
        gc.set_threshold(*thresholds)


def test_serve_app_tunes_the_collector_of_its_own_process(drift):
    """`drift serve` builds each process's app through serve_app (uvicorn spawns the
    processes, so the tuning must happen there, not in the parent)."""
    import gc

    from fastapi import FastAPI

    thresholds = gc.get_threshold()
    try:
        app = cli.serve_app()
        assert isinstance(app, FastAPI)
        assert gc.get_threshold() == cli.GC_THRESHOLDS
        assert gc.get_freeze_count() > 10_000
    finally:
        gc.unfreeze()
        gc.set_threshold(*thresholds)


def test_serve_processes_option():
    parser = cli.build_parser()
    assert parser.parse_args(["serve", "--processes", "2"]).processes == 2
    assert parser.parse_args(["serve"]).processes is None  # then DRIFT_PROCESSES (default 1)
    for bad in ("0", "-1", "two"):
        with pytest.raises(SystemExit):
            parser.parse_args(["serve", "--processes", bad])


def test_evaluate_reads_like_a_report(capsys):
    """`drift evaluate` on the shipped simulated device: runs called runs, σ to four
    significant digits, and no anchor window claimed when none was given."""
    import re
    from pathlib import Path

    folder = Path(__file__).resolve().parents[2] / "examples" / "simulated" / "SIM-0001"
    files = sorted(str(p) for p in folder.glob("run-*.csv"))
    assert cli.main(["evaluate", "--csv", *files, "--axes", "x"]) == 0
    out = capsys.readouterr().out
    assert "trained on 8 runs" in out and "units" not in out
    assert "no anchor window" in out and "anchor window W =" not in out
    assert re.search(r"uncertainty: ±2σ holds \d+\.\d % of \d+ held-out 60 s means", out)
    # the GRNN rung's σ path: where the search stopped, and by which rule
    assert re.search(r"σ of paper: the lowest mean error over \d+ σ of its grid", out)
    for line in out.splitlines():
        if re.match(r"^[ *]\w+\s+-?\d+\.\d{4}\s", line):  # a row of the candidates' table
            sigma = line.split()[-1]
            assert sigma == "—" or len(sigma.replace(".", "").lstrip("0")) <= 4, line
