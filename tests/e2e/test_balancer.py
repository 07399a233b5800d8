"""HAProxy (Debian's package, the project's deploy/haproxy.cfg) in front of two `drift serve`
on PostgreSQL: requests and streams pass through it, a device stays on one replica, and
when that replica stops its streams resume on the other with nothing lost or repeated.
Each test runs twice: the config's stream backend pointed at the replicas' data planes (as
deployed) and at their API ports."""

from __future__ import annotations

import json
import threading
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import httpx
import numpy as np
import pytest
from websockets.sync.client import connect

from service.cli.stream import Replay, Result, replay, stream_url
from tests.balancer import REPLICA_HEADER, SERVERS, Balancer, haproxy_executable
from tests.conftest import _empty_tables
from tests.processes import ADMIN_TOKEN, Proc, wait_until
from tests.service.helpers import run_body, sim_runs

pytestmark = pytest.mark.slow

HEADERS = {"Authorization": f"Bearer {ADMIN_TOKEN}"}


@dataclass
class Stack:
    lb: Balancer
    replicas: dict[str, Proc]  # by the balancer's server name

    def http(self) -> httpx.Client:
        return httpx.Client(base_url=self.lb.url, headers=HEADERS, timeout=60)


@pytest.fixture
def stack(tmp_path: Path, _pg_database: str, port: str) -> Iterator[Stack]:
    haproxy_executable()  # skip (or fail in CI) before starting anything
    from service.platform.db import make_engine, upgrade

    upgrade(_pg_database)  # once, before two replicas would both migrate
    engine = make_engine(_pg_database)
    _empty_tables(engine)  # the session's database: each run of a test starts empty
    engine.dispose()
    replicas = {
        name: Proc.serve(tmp_path, name, _pg_database, in_process_worker="true") for name in SERVERS
    }
    lb = None
    try:
        for proc in replicas.values():
            proc.wait_healthy()
        lb = Balancer(
            tmp_path,
            [replicas[name].url for name in SERVERS],
            [replicas[name].base(port) for name in SERVERS],  # where streams go
        )
        lb.wait_ready()
        yield Stack(lb, replicas)
    finally:
        if lb is not None:
            lb.stop()
        for proc in replicas.values():
            proc.stop(timeout=5)


def seed_and_train(http: httpx.Client, serial: str, versions: int = 1) -> set[str]:
    """Upload three runs and train `versions` models (the last one active) through the
    balancer; the replica header of every answer."""
    seen = set()
    for run in sim_runs(3, n_samples=256, seed=zlib.crc32(serial.encode()) % 1000):
        r = http.post(f"/v1/devices/{serial}/runs", json=run_body(run))
        assert r.status_code == 201, r.text
        seen.add(r.headers[REPLICA_HEADER])
    for sigma in (15.0, 25.0)[:versions]:
        r = http.post(f"/v1/devices/{serial}/models?wait=true", json={"params": {"sigma": sigma}})
        assert r.status_code == 201, r.text
        seen.add(r.headers[REPLICA_HEADER])
    return seen


def test_requests_and_streams_pass_through_and_a_device_stays_on_one_replica(stack):
    serials = [f"LB-{i}" for i in range(6)]
    owner = {}
    with stack.http() as http:
        for serial in serials:
            seen = seed_and_train(http, serial)
            r = http.get(f"/v1/devices/{serial}/runs")
            assert r.status_code == 200 and len(r.json()["items"]) == 3
            seen.add(r.headers[REPLICA_HEADER])
            assert len(seen) == 1, (serial, seen)  # uploads, training, listing: one replica
            owner[serial] = seen.pop()
        assert set(owner.values()) == set(SERVERS), owner  # the serials spread over both

        serial = serials[0]
        body = {"t_s": [1.0, 2.0, 3.0], "axes": {"x": [0.5, 0.7, 0.9]}}
        r = http.post(f"/v1/devices/{serial}/compensate", json=body)
        assert r.status_code == 200 and r.headers[REPLICA_HEADER] == owner[serial]
        expected = r.json()["axes"]["x"]

    url = stream_url(stack.lb.url, serial)
    for _ in range(3):
        with connect(url, additional_headers=HEADERS) as ws:
            assert ws.response.headers[REPLICA_HEADER] == owner[serial]
            ws.send('{"type": "start", "axes": ["x"]}')
            assert json.loads(ws.recv())["model_version"] == 1
            ws.send('{"type": "samples", "seq": 0, "t_s": [1, 2, 3], "x": [0.5, 0.7, 0.9]}')
            assert json.loads(ws.recv())["x"] == expected
            ws.send('{"type": "stop"}')

    # an operator drains the device's replica (runtime API): its requests and streams go to
    # the other, and come back when it is ready again (consistent hashing: to the same one)
    (other,) = set(SERVERS) - {owner[serial]}
    with stack.http() as http:
        for state, expected_replica in (("drain", other), ("ready", owner[serial])):
            assert stack.lb.runtime(f"set server api/{owner[serial]} state {state}").strip() == ""
            r = http.get(f"/v1/devices/{serial}/runs")
            assert r.status_code == 200 and r.headers[REPLICA_HEADER] == expected_replica
            with connect(url, additional_headers=HEADERS) as ws:  # its stream moves too
                assert ws.response.headers[REPLICA_HEADER] == expected_replica
                ws.send('{"type": "start", "axes": ["x"]}')
                assert json.loads(ws.recv())["type"] == "ready"


class Recorder:
    """A `connect` for `replay` that notes the replica of each connection and counts the
    messages received (to stop the replica mid-stream)."""

    def __init__(self) -> None:
        self.connections: list = []
        self.replicas: list[str] = []
        self.received = 0

    def connect(self, url: str, **kwargs):
        ws = connect(url, **kwargs)
        self.connections.append(ws)
        self.replicas.append(ws.response.headers[REPLICA_HEADER])
        recv = ws.recv

        def counted(*args, **kw):
            message = recv(*args, **kw)
            self.received += 1
            return message

        ws.recv = counted
        return ws


def test_a_stopped_replica_s_streams_resume_on_the_other(stack):
    serial = "LB-FAIL"
    with stack.http() as http:
        seen = seed_and_train(http, serial, versions=2)  # v2 active; the streams pin v1
        (owner,) = seen
        fresh = sim_runs(1, n_samples=2000, seed=5)[0]
        t = 2.0 + np.asarray(fresh.t_s)
        x = np.asarray(fresh.axes["x"])
        r = http.post(
            f"/v1/devices/{serial}/compensate",
            json={"t_s": t.tolist(), "axes": {"x": x.tolist()}, "version": 1},
        )
        assert r.status_code == 200 and r.json()["model_version"] == 1, r.text
        expected = r.json()["axes"]["x"]
    (other,) = set(SERVERS) - {owner}

    data = Replay(t, {"x": x}, None, "mg")
    recorders = [Recorder() for _ in range(3)]
    results: dict[int, Result | BaseException] = {}

    def one_stream(i: int) -> None:
        try:  # 40 frames of 50 samples, paced over 2.5 s
            results[i] = replay(
                stream_url(stack.lb.url, serial),
                ADMIN_TOKEN,
                data,
                unit="mg",
                frame=50,
                rate_hz=800,
                version=1,
                connect=recorders[i].connect,
            )
        except BaseException as exc:  # noqa: BLE001 - asserted below
            results[i] = exc

    threads = [threading.Thread(target=one_stream, args=(i,), daemon=True) for i in range(3)]
    for thread in threads:
        thread.start()
    wait_until(lambda: all(r.received >= 10 for r in recorders), 20, "the streams to run")
    stack.replicas[owner].stop(timeout=5)  # SIGTERM, SIGKILL after 5 s
    for thread in threads:
        thread.join(30)

    for i, recorder in enumerate(recorders):
        result = results.get(i)
        assert isinstance(result, Result), result
        assert recorder.replicas[0] == owner and recorder.replicas[-1] == other
        assert recorder.connections[0].close_code == 1012  # the server's on SIGTERM, relayed
        assert result.reconnects >= 1
        assert result.versions == [1]
        assert result.answered == list(range(40))  # every frame once, in order
        assert np.array_equal(np.concatenate(result.t_s), t)  # no sample lost or repeated
        assert np.concatenate(result.out["x"]).tolist() == expected

    # the health checks took the stopped replica out; the device now lives on the other
    wait_until(lambda: not stack.lb.server_up(owner), 10, f"haproxy to mark {owner} down")
    with stack.http() as http:
        r = http.get(f"/v1/devices/{serial}/runs")
        assert r.status_code == 200 and r.headers[REPLICA_HEADER] == other
    assert "Traceback" not in stack.replicas[other].log()
