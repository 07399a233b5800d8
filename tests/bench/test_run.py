"""bench.run: a partial run replaces its suites in the docs and keeps the others."""

import json

import pytest

from bench import run


def _run(value: float) -> dict:
    row = {"benchmark": "b", "measured": value, "unit": "s", "target": "—", "reference": "r"}
    return {"when": "2026-01-01 00:00 UTC", "commit": "abc", "seconds": 1.0, "rows": [row]}


def test_partial_run_replaces_only_its_suites(tmp_path):
    run.write_docs(tmp_path, {"load": _run(1.0), "wavelet": _run(2.0)}, {})
    run.write_docs(tmp_path, {"load": _run(3.0)}, {"extra.md": "# Extra\n"})
    stored = json.loads((tmp_path / "benchmarks.json").read_text())["suites"]
    assert list(stored) == ["wavelet", "load"]  # the order of run.SUITES
    assert stored["load"]["rows"][0]["measured"] == 3.0
    assert stored["wavelet"]["rows"][0]["measured"] == 2.0
    table = (tmp_path / "benchmarks.md").read_text()
    assert "| b | 2 s |" in table and "| b | 3 s |" in table and "| b | 1 s |" not in table
    assert (tmp_path / "extra.md").read_text().startswith("<!-- written by make bench -->")


def test_quick_runs_are_not_written_into_the_docs(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        run.main(["--quick", "--docs", str(tmp_path)])
    assert exc.value.code == 2
    assert not (tmp_path / "benchmarks.md").exists()
