"""Faults, injected for real: a worker SIGKILLed mid-training, identical uploads and training
requests in parallel, SIGTERM to `drift serve` with open streams and in-flight requests.

Training is made slow enough to kill with the fault-injection setting
DRIFT_TRAINING_DELAY_S (every fit sleeps that long first); leases are short
(DRIFT_JOB_LEASE_S=2) so the takeover is quick.
"""

from __future__ import annotations

import json
import signal
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import httpx
import pytest
from sqlalchemy import create_engine, func, select
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from tests.processes import wait_until
from tests.service.helpers import run_body, sim_runs
from tests.streams import PORTS
from tests.trust.conftest import ADMIN
from tests.trust.helpers import seed_runs, wait_job, ws_url

pytestmark = pytest.mark.slow


def _count(url: str, table: str, **where) -> int:
    from service.platform import tables

    model = {
        "runs": tables.RunRecord,
        "model_versions": tables.ModelVersion,
        "jobs": tables.Job,
        "run_data": tables.RunData,
    }[table]
    engine = create_engine(url)
    try:
        with engine.connect() as connection:
            stmt = select(func.count()).select_from(model)
            for k, v in where.items():
                stmt = stmt.where(getattr(model, k) == v)
            return connection.scalar(stmt)
    finally:
        engine.dispose()


def _job_row(url: str, job_id: str) -> dict:
    from service.platform.tables import Job

    engine = create_engine(url)
    try:
        with engine.connect() as connection:
            row = connection.execute(select(Job).where(Job.id == job_id)).mappings().one()
            return dict(row)
    finally:
        engine.dispose()


def test_worker_sigkilled_mid_training_job_taken_over_once(pg_url, procs, tally):
    """Two `drift worker`s; the one that claims the job is SIGKILLed while it trains; the
    other takes the job after its lease and exactly one version results."""
    lease = dict(job_lease_s=2, worker_poll_s=0.2, training_delay_s=4)
    api = procs("serve", pg_url, in_process_worker="false")
    workers = [procs("worker", pg_url, **lease) for _ in range(2)]
    seed_runs(api.url, "KILL-1")
    r = httpx.post(f"{api.url}/v1/devices/KILL-1/models", json={}, headers=ADMIN)
    assert r.status_code == 202, r.text
    job_id = r.json()["job"]["id"]

    def claimed():
        row = _job_row(pg_url, job_id)
        return row if row["status"] == "running" and row["worker_id"] else None

    row = wait_until(claimed, 30, "a worker to claim the job")
    victim = next(w for w in workers if f":{w.pid}:" in row["worker_id"])
    survivor = next(w for w in workers if w is not victim)
    time.sleep(1.0)  # well inside its 4 s fit
    assert _job_row(pg_url, job_id)["status"] == "running"
    victim.signal(signal.SIGKILL)
    victim.proc.wait(timeout=10)
    tally("faults: worker SIGKILLed mid-training", "killed")
    job = wait_job(api.url, job_id, timeout=60)
    row = _job_row(pg_url, job_id)
    versions = _count(pg_url, "model_versions")
    tally("faults: SIGKILLed job outcome", f"{job['status']} attempts={row['attempts']}")
    tally("faults: versions after a SIGKILL takeover", str(versions))
    assert job["status"] == "succeeded", job
    assert f":{survivor.pid}:" in row["worker_id"], row
    assert row["attempts"] == 2
    assert versions == 1 and job["model_version"] == 1
    assert "Traceback" not in survivor.log()
    # the device still trains normally afterwards: version 2, never reused
    r = httpx.post(f"{api.url}/v1/devices/KILL-1/models", json={}, headers=ADMIN)
    assert wait_job(api.url, r.json()["job"]["id"], 60)["model_version"] == 2


@pytest.mark.parametrize("backend", ["sqlite", "postgresql"])
def test_parallel_identical_uploads_and_training_requests(backend, request, procs, tally, tmp_path):
    url = request.getfixturevalue("pg_url" if backend == "postgresql" else "sqlite_url")
    # PostgreSQL: no worker yet, so all 20 training requests meet a queued job
    api = procs(
        "serve",
        url,
        in_process_worker="false" if backend == "postgresql" else "true",
        training_delay_s=2,
    )
    body = run_body(sim_runs(1, n_samples=512, axes=("x", "y"), seed=5)[0])
    barrier = threading.Barrier(50)

    def upload(_):
        with httpx.Client(timeout=60) as http:
            barrier.wait()
            return http.post(f"{api.url}/v1/devices/PAR-1/runs", json=body, headers=ADMIN)

    with ThreadPoolExecutor(50) as pool:
        answers = list(pool.map(upload, range(50)))
    codes = sorted(r.status_code for r in answers)
    for c in codes:
        tally(f"faults: 50 identical uploads in parallel ({backend})", str(c))
    assert codes == [200] * 49 + [201], codes
    assert len({r.json()["id"] for r in answers}) == 1
    assert _count(url, "runs") == 1 and _count(url, "run_data") == 1
    tally(f"faults: runs stored by 50 identical uploads ({backend})", str(_count(url, "runs")))

    seed_runs(api.url, "PAR-1", n_runs=2, seed=7)
    barrier20 = threading.Barrier(20)

    def trainit(_):
        with httpx.Client(timeout=60) as http:
            barrier20.wait()
            return http.post(f"{api.url}/v1/devices/PAR-1/models", json={}, headers=ADMIN)

    with ThreadPoolExecutor(20) as pool:
        answers = list(pool.map(trainit, range(20)))
    assert all(r.status_code == 202 for r in answers), [r.text for r in answers]
    job_ids = {r.json()["job"]["id"] for r in answers}
    tally(f"faults: jobs from 20 parallel training requests ({backend})", str(len(job_ids)))
    assert len(job_ids) == 1
    assert _count(url, "jobs") == 1
    if backend == "postgresql":
        procs("worker", url, worker_poll_s=0.2)
    job = wait_job(api.url, job_ids.pop(), 60)
    assert job["status"] == "succeeded"
    versions = _count(url, "model_versions")
    tally(f"faults: versions from 20 parallel training requests ({backend})", str(versions))
    assert versions == 1


def test_sigterm_closes_streams_1012_and_completes_in_flight(sqlite_url, procs, tally):
    api = procs("serve", sqlite_url, training_delay_s=3)
    seed_runs(api.url, "TERM-1")
    r = httpx.post(
        f"{api.url}/v1/devices/TERM-1/models?wait=true", json={}, headers=ADMIN, timeout=60
    )
    assert r.status_code == 201, r.text
    streams = []
    for port in (*PORTS, *PORTS):  # two on each port
        ws = connect(ws_url(api.base(port), "TERM-1"), additional_headers=ADMIN, legacy=True)
        ws.send(json.dumps({"type": "start", "axes": ["x"]}))
        assert json.loads(ws.recv(timeout=10))["type"] == "ready"
        ws.send(json.dumps({"type": "samples", "seq": 1, "t_s": [5.0], "x": [0.1]}))
        assert json.loads(ws.recv(timeout=10))["type"] == "compensated"
        streams.append(ws)
    # in flight at SIGTERM: a training request that waits (its fit takes ≥ 3 s) and an
    # upload whose body is still arriving (sent slowly, in 20 chunks over ~2 s)
    results: dict[str, httpx.Response] = {}
    big = json.dumps(run_body(sim_runs(1, n_samples=20_000, axes=("x",), seed=3)[0])).encode()
    sending = threading.Event()

    def slow_body():
        step = len(big) // 20 + 1
        for i in range(0, len(big), step):
            yield big[i : i + step]
            sending.set()
            time.sleep(0.1)

    def call(name, method, path, headers=ADMIN, **kw):
        results[name] = httpx.request(method, api.url + path, headers=headers, timeout=60, **kw)

    threads = [
        threading.Thread(
            target=call,
            args=("train", "POST", "/v1/devices/TERM-1/models?wait=true"),
            kwargs={"json": {}},
        ),
        threading.Thread(
            target=call,
            args=("upload", "POST", "/v1/devices/TERM-1/runs"),
            kwargs={
                "content": slow_body(),
                "headers": {**ADMIN, "Content-Type": "application/json"},
            },
        ),
    ]
    for t in threads:
        t.start()
    wait_until(
        lambda: any(j["status"] == "running" for j in _jobs(sqlite_url, "TERM-1")),
        20,
        "the second training job to run",
    )
    assert sending.wait(10)
    api.signal(signal.SIGTERM)
    tally("faults: SIGTERM to drift serve", "sent")
    codes = []
    for ws in streams:
        try:
            while True:
                ws.recv(timeout=15)
        except ConnectionClosed as closed:
            codes.append(closed.rcvd.code if closed.rcvd else None)
    for c in codes:
        tally("faults: open streams at SIGTERM", f"closed {c}")
    for t in threads:
        t.join(60)
    for name, resp in results.items():
        tally("faults: in-flight requests at SIGTERM", f"{name} {resp.status_code}")
    api.proc.wait(timeout=30)
    tally("faults: drift serve exit after SIGTERM", f"exit {api.proc.returncode}")
    assert codes == [1012] * 4, codes
    assert results["train"].status_code == 201, results["train"].text
    assert results["train"].json()["version"] == 2
    assert results["upload"].status_code == 201, results["upload"].text
    # uvicorn shuts down gracefully, then re-raises the signal: exit by SIGTERM (143)
    assert api.proc.returncode in (0, -signal.SIGTERM)
    assert "Application shutdown complete" in api.log()
    assert _count(sqlite_url, "model_versions") == 2
    assert "Traceback" not in api.log(), api.log()[-3000:]


def _jobs(url: str, serial: str) -> list[dict]:
    from service.platform.tables import Device, Job

    engine = create_engine(url)
    try:
        with engine.connect() as connection:
            rows = (
                connection.execute(
                    select(Job.status)
                    .join(Device, Device.id == Job.device_id)
                    .where(Device.serial == serial)
                )
                .mappings()
                .all()
            )
            return [dict(r) for r in rows]
    finally:
        engine.dispose()
