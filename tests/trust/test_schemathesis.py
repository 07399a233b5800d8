"""Bad input, generated: schemathesis against the service's own /openapi.json.

A real `drift serve` (SQLite) with a device, runs and a trained model; every operation of
the schema, authorised with the admin token, positive and negative examples (bounded by
DRIFT_TRUST_MAX_EXAMPLES, default 15 per operation). Checks: no 5xx, and every response
conforms to the schema (status documented → body matches). Counts go to the trust tally.
"""

from __future__ import annotations

import os

import pytest
import schemathesis
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st
from schemathesis import GenerationMode
from schemathesis.checks import not_a_server_error
from schemathesis.specs.openapi.checks import response_schema_conformance

from tests.trust.conftest import ADMIN, Proc
from tests.trust.helpers import seed_runs, train

MAX_EXAMPLES = int(os.environ.get("DRIFT_TRUST_MAX_EXAMPLES", "15"))


@pytest.fixture(scope="module")
def fuzz_server(tmp_path_factory):
    proc = Proc.serve_sqlite(tmp_path_factory.mktemp("fuzz"), "fuzz")
    try:
        proc.wait_healthy()
        run_ids = seed_runs(proc.url, "S-1")
        job = train(proc.url, "S-1")
        assert job["status"] == "succeeded"
        proc.known = {
            "serial": "S-1",
            "run_id": run_ids[0],
            "version": 1,
            "job_id": job.get("id", "x"),
        }
        yield proc
    finally:
        proc.stop()
        log = proc.log()
        assert "Traceback" not in log, log[-4000:]


def _operations() -> list[tuple[str, str]]:
    """(METHOD, path) of every operation of the schema (built in-process at collection)."""
    from service.app import create_app
    from service.settings import Settings

    spec = create_app(Settings(database_url="sqlite://")).openapi()
    return [
        (method.upper(), path)
        for path, ops in spec["paths"].items()
        for method in ops
        if method in ("get", "post", "put", "patch", "delete")
    ]


@pytest.fixture(scope="module")
def api_schema(fuzz_server):
    return schemathesis.openapi.from_url(fuzz_server.url + "/openapi.json")


# schemathesis' own pytest loader (`from_fixture` + `parametrize`) reads `Function._nodeid`,
# which pytest 9 no longer has; so each operation is its own test that runs Hypothesis over
# the operation's strategies (positive and negative examples).
@pytest.mark.parametrize(("method", "path"), _operations(), ids=lambda v: v)
def test_every_operation_no_5xx_and_conforms(api_schema, fuzz_server, tally, method, path):
    operation = api_schema[path][method]
    kind = f"schemathesis {method} {path}"
    strategy = st.tuples(
        st.one_of(
            operation.as_strategy(GenerationMode.POSITIVE),
            operation.as_strategy(GenerationMode.NEGATIVE),
        ),
        st.booleans(),
    )
    failures: list[str] = []

    @given(case_and_real=strategy)
    @settings(
        max_examples=MAX_EXAMPLES,
        deadline=None,
        derandomize=True,
        database=None,
        suppress_health_check=list(HealthCheck),
        phases=[Phase.explicit, Phase.generate],
    )
    def run(case_and_real):
        case, real = case_and_real
        if real and case.path_parameters:
            # Half the examples name the seeded device and its objects, so the handlers
            # behind the 404s are fuzzed too.
            params = dict(case.path_parameters)
            params.update({k: v for k, v in fuzz_server.known.items() if k in params})
            if method == "DELETE":
                params.pop("run_id", None)  # keep the seeded runs for the other operations
                params["run_id"] = case.path_parameters.get("run_id", "x")
            case.path_parameters = params
        try:
            response = case.call_and_validate(
                base_url=fuzz_server.url,
                headers=ADMIN,
                checks=[not_a_server_error, response_schema_conformance],
            )
        except Exception as exc:
            tally("schemathesis (all operations)", "check failed")
            tally(kind, "check failed")
            failures.append(f"{type(exc).__name__}: {str(exc)[:1500]}")
            return
        outcome = f"{response.status_code // 100}xx"
        tally("schemathesis (all operations)", outcome)
        tally(kind, outcome)

    run()
    assert not failures, f"{len(failures)} failing examples; first:\n{failures[0]}"
