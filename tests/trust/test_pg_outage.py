"""PostgreSQL stopped and restarted under load (our own throwaway cluster, never the shared
one): open streams keep being compensated from the cached model, uploads during the outage
get 503 problem+json with Retry-After and succeed on retry, nothing is stored twice or
lost, /readyz is 503 while the database is down, and everything works again after.
"""

from __future__ import annotations

import json
import threading
import time

import httpx
import pytest
from sqlalchemy import create_engine, func, select, text
from websockets.sync.client import connect

from tests.processes import wait_until
from tests.service.helpers import run_body, sim_runs
from tests.streams import PORTS
from tests.trust.conftest import ADMIN
from tests.trust.helpers import seed_runs, train, ws_url

pytestmark = pytest.mark.slow


class Uploader(threading.Thread):
    """Uploads distinct runs one after another, retrying each until it is stored."""

    def __init__(self, url: str, bodies: list[dict], tally) -> None:
        super().__init__(daemon=True)
        self.url, self.bodies, self.tally = url, bodies, tally
        self.ids: list[str] = []
        self.statuses: list[int] = []
        self.errors = 0
        self.bad_503 = 0

    def run(self) -> None:
        with httpx.Client(timeout=15) as http:
            for body in self.bodies:
                while True:
                    try:
                        r = http.post(f"{self.url}/v1/devices/OUT-1/runs", json=body, headers=ADMIN)
                    except httpx.HTTPError:
                        self.errors += 1
                        self.tally("outage: uploads", "transport error, retried")
                        time.sleep(0.2)
                        continue
                    self.statuses.append(r.status_code)
                    if r.status_code == 503:
                        ok = (
                            r.headers["content-type"].startswith("application/problem+json")
                            and int(r.headers.get("Retry-After", "0")) >= 1
                            and r.json()["status"] == 503
                        )
                        self.bad_503 += not ok
                        self.tally("outage: uploads", "503 problem+json, retried")
                        time.sleep(0.2)  # Retry-After says 2 s; the test is impatient
                        continue
                    self.tally("outage: uploads", f"{r.status_code} final")
                    assert r.status_code in (200, 201), r.text
                    self.ids.append(r.json()["id"])
                    time.sleep(0.05)
                    break


class Streamer(threading.Thread):
    """A JSON stream sending a frame every 50 ms; counts answers, remembers failures."""

    def __init__(self, url: str) -> None:
        super().__init__(daemon=True)
        self.ws = connect(url, additional_headers=ADMIN, legacy=True)
        self.ws.send(json.dumps({"type": "start", "axes": ["x"]}))
        self.ready = json.loads(self.ws.recv(timeout=10))
        self.answered = 0
        self.switched_to: int | None = None
        self.failure: str | None = None
        self.stop = threading.Event()
        self.t = 5.0

    def run(self) -> None:
        seq = 0
        try:
            while not self.stop.is_set():
                seq += 1
                t = [self.t + 0.01 * i for i in range(5)]
                self.t += 0.1
                self.ws.send(json.dumps({"type": "samples", "seq": seq, "t_s": t, "x": [0.2] * 5}))
                out = json.loads(self.ws.recv(timeout=5))
                if out["type"] == "model":
                    self.switched_to = out["model_version"]
                    out = json.loads(self.ws.recv(timeout=5))
                assert out["type"] == "compensated" and out["seq"] == seq, out
                self.answered += 1
                time.sleep(0.05)
        except Exception as exc:  # noqa: BLE001 - recorded and asserted by the test
            self.failure = f"{type(exc).__name__}: {exc}"


def _ready(url: str) -> int:
    try:
        return httpx.get(url + "/readyz", timeout=5).status_code
    except httpx.HTTPError:
        return 0


def test_postgres_outage_streams_continue_uploads_503_then_stored_once(own_pg, procs, tally):
    from service.platform.db import upgrade
    from service.platform.tables import RunRecord

    admin = create_engine(own_pg.url, isolation_level="AUTOCOMMIT")
    with admin.connect() as connection:
        connection.execute(text("CREATE DATABASE drift"))
    admin.dispose()
    url = own_pg.url.rsplit("/", 1)[0] + "/drift"
    upgrade(url)
    fast = dict(db_connect_timeout_s=2, activation_poll_s=0.2)
    api = procs("serve", url, in_process_worker="false", **fast)
    procs("worker", url, worker_poll_s=0.2, job_lease_s=5, db_connect_timeout_s=2)
    seed_runs(api.url, "OUT-1", axes=("x",))
    assert train(api.url, "OUT-1")["model_version"] == 1

    streams = [Streamer(ws_url(api.base(port), "OUT-1")) for port in (*PORTS, *PORTS)]
    for s in streams:
        assert s.ready["type"] == "ready"
        s.start()
    bodies = [
        run_body(r) for r in sim_runs(30, n_samples=128, axes=("x",), seed=1000)
    ]  # 30 distinct runs, uploaded throughout
    uploader = Uploader(api.url, bodies, tally)
    uploader.start()
    wait_until(lambda: len(uploader.ids) >= 5, 30, "uploads before the outage")
    assert _ready(api.url) == 200

    # ------------------------------------------------------------------ outage
    own_pg.stop("fast")
    tally("outage: PostgreSQL stopped (pg_ctl -m fast)", "stopped")
    down_at = time.monotonic()
    wait_until(lambda: _ready(api.url) == 503, 10, "/readyz to say not ready")
    r = httpx.get(api.url + "/readyz", timeout=5)
    assert r.headers["content-type"].startswith("application/problem+json")
    tally("outage: /readyz during the outage", str(r.status_code))
    answered_at_stop = [s.answered for s in streams]
    # a read and a new stream during the outage: 503 / 1013, not 500
    r = httpx.get(f"{api.url}/v1/devices/OUT-1", headers=ADMIN, timeout=15)
    tally("outage: GET during the outage", str(r.status_code))
    assert r.status_code == 503 and "Retry-After" in r.headers, r.text
    for port in PORTS:
        with connect(ws_url(api.base(port), "OUT-1"), additional_headers=ADMIN) as ws:
            ws.send(json.dumps({"type": "start", "axes": ["x"]}))
            error = json.loads(ws.recv(timeout=15))
            try:
                ws.recv(timeout=10)
            except Exception as closed:  # noqa: BLE001
                code = getattr(getattr(closed, "rcvd", None), "code", None)
        outcome = f"closed {code} + error {error.get('status')}"
        tally(f"outage: new stream during the outage ({port} port)", outcome)
        assert error["type"] == "error" and error["status"] == 503 and code == 1013
    wait_until(lambda: uploader.statuses.count(503) >= 3, 20, "uploads to meet the outage")
    time.sleep(max(0.0, 3.0 - (time.monotonic() - down_at)))  # ≥ 3 s of outage
    during = [s.answered - a for s, a in zip(streams, answered_at_stop, strict=True)]
    for n in during:
        tally("outage: stream frames answered during the outage (per stream)", str(n > 0))
    tally("outage: stream frames answered during the outage", "frames", sum(during))
    assert all(n > 5 for n in during), during
    assert all(s.failure is None for s in streams), [s.failure for s in streams]

    # ------------------------------------------------------------------ recovery
    own_pg.start()
    tally("outage: PostgreSQL restarted", "started")
    wait_until(lambda: _ready(api.url) == 200, 30, "/readyz to be ready again")
    tally("outage: /readyz after the restart", "200")
    uploader.join(120)
    assert not uploader.is_alive()
    # the service is whole again: training and an activation seen by the open streams
    job = train(api.url, "OUT-1", {"activate": True})
    assert job["status"] == "succeeded" and job["model_version"] == 2
    wait_until(lambda: all(s.switched_to == 2 for s in streams), 5, "streams to switch to v2")
    tally("outage: open streams switched to the version trained after the restart", "yes", 3)
    for s in streams:
        s.stop.set()
        s.join(10)
        s.ws.close()
        assert s.failure is None, s.failure
        tally("outage: frames answered per stream in total", "answered", s.answered)

    engine = create_engine(url)
    with engine.connect() as connection:
        stored = connection.scalar(select(func.count()).select_from(RunRecord))
        distinct = connection.scalar(select(func.count(func.distinct(RunRecord.sha256))))
    engine.dispose()
    expected = len(bodies) + 3  # + the 3 training runs seeded first
    lost = expected - distinct
    tally("outage: runs lost", str(lost))
    tally("outage: runs stored twice", str(stored - distinct))
    assert len(uploader.ids) == len(bodies) and len(set(uploader.ids)) == len(bodies)
    assert stored == distinct == expected, (stored, distinct, expected)
    assert uploader.bad_503 == 0
    assert uploader.statuses.count(503) >= 3
    assert "Traceback" not in api.log(), api.log()[-4000:]
