"""Several replicas on one PostgreSQL (loopback): two `drift serve` and two `drift worker`.

Train through A, stream through B; an activation through A reaches B's open streams within
1 s (pushed by LISTEN/NOTIFY); a run uploaded through B is listed through A; a key revoked
(CLI) is refused at once by both replicas.
"""

from __future__ import annotations

import json
import subprocess
import threading
import time

import httpx
import pytest
from sqlalchemy import create_engine, select
from websockets.sync.client import connect

from tests.processes import drift_command, wait_until
from tests.streams import PORTS
from tests.trust.conftest import ADMIN
from tests.trust.helpers import seed_runs, train, wait_job, ws_url

pytestmark = pytest.mark.slow


class Watcher(threading.Thread):
    """A stream on replica B sending a frame every 20 ms; notes when each switch arrives."""

    def __init__(self, url: str) -> None:
        super().__init__(daemon=True)
        self.ws = connect(url, additional_headers=ADMIN, legacy=True)
        self.ws.send(json.dumps({"type": "start", "axes": ["x", "y"]}))
        self.ready = json.loads(self.ws.recv(timeout=10))
        self.switches: list[tuple[int, float]] = []
        self.versions_seen: set[int] = set()
        self.failure: str | None = None
        self.halt = threading.Event()

    def run(self) -> None:
        seq, t = 0, 5.0
        try:
            while not self.halt.is_set():
                seq += 1
                self.ws.send(
                    json.dumps(
                        {
                            "type": "samples",
                            "seq": seq,
                            "t_s": [t, t + 0.01],
                            "x": [0.1, 0.1],
                            "y": [0.0, 0.0],
                        }
                    )
                )
                t += 0.02
                out = json.loads(self.ws.recv(timeout=5))
                if out["type"] == "model":
                    self.switches.append((out["model_version"], time.monotonic()))
                    out = json.loads(self.ws.recv(timeout=5))
                assert out["type"] == "compensated" and out["seq"] == seq, out
                self.versions_seen.add(out["model_version"])
                time.sleep(0.02)
        except Exception as exc:  # noqa: BLE001 - asserted by the test
            self.failure = f"{type(exc).__name__}: {exc}"


def test_two_serve_two_workers_on_one_postgres(pg_url, procs, tally):
    a = procs("serve", pg_url, in_process_worker="false")
    b = procs("serve", pg_url, in_process_worker="false")
    workers = [procs("worker", pg_url, worker_poll_s=0.2) for _ in range(2)]

    # a run uploaded through B is listed through A (and the reverse)
    ids_b = seed_runs(b.url, "REP-1", n_runs=3, seed=1)
    ids_a = seed_runs(a.url, "REP-2", n_runs=3, seed=2)
    listed_a = {
        r["id"] for r in httpx.get(f"{a.url}/v1/devices/REP-1/runs", headers=ADMIN).json()["items"]
    }
    listed_b = {
        r["id"] for r in httpx.get(f"{b.url}/v1/devices/REP-2/runs", headers=ADMIN).json()["items"]
    }
    tally("replicas: runs uploaded through B listed through A", f"{len(listed_a & set(ids_b))}/3")
    tally("replicas: runs uploaded through A listed through B", f"{len(listed_b & set(ids_a))}/3")
    assert listed_a == set(ids_b) and listed_b == set(ids_a)

    # train through A (a worker takes it), stream through B
    assert train(a.url, "REP-1")["model_version"] == 1
    watchers = [Watcher(ws_url(b.base(port), "REP-1")) for port in (*PORTS, *PORTS)]
    for w in watchers:
        assert w.ready["model_version"] == 1
        w.start()
    r = httpx.post(f"{a.url}/v1/devices/REP-1/models", json={"activate": False}, headers=ADMIN)
    assert wait_job(a.url, r.json()["job"]["id"])["model_version"] == 2

    latencies = []
    for target in (2, 1, 2, 1, 2):
        before = time.monotonic()
        r = httpx.post(f"{a.url}/v1/devices/REP-1/models/{target}/activate", headers=ADMIN)
        assert r.status_code == 200, r.text
        activated = time.monotonic()

        def arrived(target=target, since=before):
            return all(any(v == target and t >= since for v, t in w.switches) for w in watchers)

        wait_until(arrived, 3.0, f"B's streams to switch to v{target}", step=0.01)
        for w in watchers:
            seen = min(t for v, t in w.switches if v == target and t >= before)
            latencies.append(seen - activated)
            tally(
                "replicas: activation through A seen by a stream on B",
                "within 1 s" if seen - activated <= 1.0 else "LATE",
            )
    for w in watchers:
        w.halt.set()
        w.join(10)
        w.ws.close()
        assert w.failure is None, w.failure
    worst = max(latencies)
    tally("replicas: worst activation latency A -> B streams (ms)", str(round(worst * 1000)))
    assert worst <= 1.0, latencies

    # both workers share the queue: train five devices through either replica
    for i in range(5):
        seed_runs((a, b)[i % 2].url, f"REP-Q{i}", n_runs=2, seed=10 + i)
    jobs = [
        httpx.post(
            f"{(b, a)[i % 2].url}/v1/devices/REP-Q{i}/models", json={}, headers=ADMIN
        ).json()["job"]["id"]
        for i in range(5)
    ]
    done = [wait_job(a.url, j, 60) for j in jobs]
    assert all(j["status"] == "succeeded" and j["model_version"] == 1 for j in done)
    from service.platform.tables import Job

    engine = create_engine(pg_url)
    with engine.connect() as connection:
        by = [connection.scalar(select(Job.worker_id).where(Job.id == j)) for j in jobs]
    engine.dispose()
    for w in workers:
        n = sum(f":{w.pid}:" in x for x in by)
        tally("replicas: jobs trained per worker (of 5)", f"worker pid {w.pid}: {n}")
    assert sum(any(f":{w.pid}:" in x for w in workers) for x in by) == 5

    # a key revoked with the CLI is refused at once by both replicas
    env = a.env
    token = subprocess.run(
        [*drift_command(), "keys", "create", "--name", "rep", "--scopes", "read"],
        env=env,
        capture_output=True,
        text=True,
        check=True,
        timeout=60,
    ).stdout.strip()
    for s in (a, b):
        assert (
            httpx.get(
                f"{s.url}/v1/devices", headers={"Authorization": f"Bearer {token}"}
            ).status_code
            == 200
        )
    listed = subprocess.run(
        [*drift_command(), "keys", "list"],
        env=env,
        capture_output=True,
        text=True,
        check=True,
        timeout=60,
    ).stdout
    key_id = next(line.split()[0] for line in listed.splitlines() if " rep " in f" {line} ")
    subprocess.run(
        [*drift_command(), "keys", "revoke", key_id],
        env=env,
        check=True,
        timeout=60,
        capture_output=True,
    )
    for name, s in (("A", a), ("B", b)):
        code = httpx.get(
            f"{s.url}/v1/devices", headers={"Authorization": f"Bearer {token}"}
        ).status_code
        tally("replicas: revoked key, first request after revoke", f"{name} {code}")
        assert code == 401
    for s in (a, b, *workers):
        assert "Traceback" not in s.log(), s.log()[-3000:]
