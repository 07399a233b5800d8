"""Bad input, generated: the Schemathesis CLI against the service's own `/openapi.json`.

The command a user would run: every check, every phase (examples, coverage, fuzzing,
stateful), 40 examples per operation, with three seeds, against a real `drift serve` on
SQLite and another on PostgreSQL (with its `drift worker`), each holding a device with runs
and a trained version. Where a check's premise does not hold by design, the exception and
its reason are in `schemathesis.toml`, which the CLI reads from the repository root. The
SQLite and PostgreSQL runs of a seed go side by side (two servers on two CPUs). Every
response's status goes to the trust tally.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest

from tests.conftest import ADMIN_TOKEN
from tests.processes import Proc
from tests.trust.conftest import fresh_pg_database
from tests.trust.helpers import seed_runs, train

pytestmark = pytest.mark.slow(minutes=4)

ROOT = Path(__file__).parents[2]
SEEDS = (1, 2, 3)
EXAMPLES = int(os.environ.get("DRIFT_SCHEMATHESIS_EXAMPLES", "40"))
CLI = Path(sys.executable).with_name("schemathesis")


def _seed(proc: Proc) -> None:
    proc.wait_healthy()
    seed_runs(proc.url, "S-1")
    assert train(proc.url, "S-1")["status"] == "succeeded"


@pytest.fixture(scope="module")
def servers(tmp_path_factory):
    """{"sqlite": Proc, "postgresql": Proc}, each with a trained device; every process is
    started before any is waited for (their imports take seconds)."""
    workdir = tmp_path_factory.mktemp("fuzz")
    with fresh_pg_database() as url:
        procs = {
            "sqlite": Proc.serve(workdir, "sqlite"),
            "postgresql": Proc.serve(workdir, "postgresql", url),
        }
        worker = Proc.worker(workdir, "postgresql", url)
        try:
            for proc in procs.values():
                _seed(proc)
            yield procs
        finally:
            for proc in (*procs.values(), worker):
                proc.stop()
            for proc in (*procs.values(), worker):
                log = proc.log()
                assert "Traceback" not in log, log[-4000:]


def _start(url: str, seed: int, reports: Path) -> subprocess.Popen:
    command = [
        str(CLI), "run", f"{url}/openapi.json",
        "-H", f"Authorization: Bearer {ADMIN_TOKEN}",
        "-n", str(EXAMPLES), "-c", "all",
        "--phases", "examples,coverage,fuzzing,stateful",
        "--seed", str(seed), "--no-color",
        "--report", "json,har", "--report-dir", str(reports),
    ]  # fmt: skip
    return subprocess.Popen(
        command, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )


def _report(reports: Path, kind: str) -> dict:
    (path,) = reports.glob(f"{kind}-*.json")
    return json.loads(path.read_text())


@pytest.mark.parametrize("seed", SEEDS)
def test_schemathesis_finds_nothing(servers, tmp_path, tally, seed):
    if not CLI.exists():
        pytest.fail(f"the schemathesis CLI is not installed next to {sys.executable}")
    running = {db: _start(s.url, seed, tmp_path / db) for db, s in servers.items()}
    problems = []
    for db, cli in running.items():
        output, _ = cli.communicate(timeout=900)
        summary = _report(tmp_path / db, "json")
        statuses = Counter(
            f"{entry['response']['status'] // 100}xx"
            for entry in _report(tmp_path / db, "har")["log"]["entries"]
        )
        cases = summary["test_cases"]
        for outcome, n in statuses.items():
            tally(f"schemathesis CLI, {db}", outcome, n)
        tally(f"schemathesis CLI, {db}", "unique failures", cases["unique_failures"])
        print(
            f"\nschemathesis seed {seed} on {db}: {cases['generated']} cases, "
            f"{cases['unique_failures']} unique failures, {len(summary['errors'])} errors, "
            f"responses {dict(sorted(statuses.items()))}, {summary['running_time']:.0f} s"
        )
        phases = {name: phase["status"] for name, phase in summary["phases"].items()}
        if (
            cli.returncode != 0
            or cases["unique_failures"]
            or summary["errors"]
            or set(phases.values()) != {"success"}
            or summary["operations"]["tested"] != summary["operations"]["total"]
        ):
            problems.append(f"{db}, seed {seed} (exit {cli.returncode}, {phases}):\n{output}")
    assert not problems, "\n\n".join(p[-12000:] for p in problems)
