"""`drift serve` with several API processes on one port (DRIFT_PROCESSES)."""

from __future__ import annotations

import json
import time
from concurrent.futures import ThreadPoolExecutor
from urllib.parse import urlsplit

import httpx
import psutil
from websockets.sync.client import connect

from service.cli.stream import stream_url
from tests.conftest import ADMIN_TOKEN, drift_serve_process
from tests.service.helpers import run_body, sim_runs

HEADERS = {"Authorization": f"Bearer {ADMIN_TOKEN}"}


def _serving_processes(port: int) -> list[psutil.Process]:
    """The processes that listen on `port`, the supervisor excluded."""
    me = psutil.Process()
    found = []
    for proc in me.children(recursive=True):
        try:
            listening = any(
                c.status == psutil.CONN_LISTEN and c.laddr.port == port
                for c in proc.net_connections(kind="tcp")
            )
        except psutil.Error:
            continue
        if listening and "spawn_main" in " ".join(proc.cmdline()):
            found.append(proc)
    return found


def test_two_processes_serve_one_port(tmp_path):
    with drift_serve_process(tmp_path, processes=2, log_level="INFO") as server:
        url = server["url"]
        workers = _serving_processes(urlsplit(url).port)
        assert len(workers) == 2, [p.cmdline() for p in workers]
        # and each runs its data plane on the stream port (SO_REUSEPORT)
        # each process tuned its own garbage collector (they are fresh interpreters); the
        # fixture returns once one of them answers, the other may still be starting
        deadline = time.monotonic() + 60
        while True:
            log = server["log_path"].read_text(errors="replace")
            if log.count("Application startup complete") >= 2 or time.monotonic() > deadline:
                break
            time.sleep(0.2)
        assert log.count("startup objects frozen") == 2, log
        assert "with 2 processes" in log
        planes = _serving_processes(urlsplit(server["stream_url"]).port)
        assert sorted(p.pid for p in planes) == sorted(p.pid for p in workers)

        with httpx.Client(base_url=url, headers=HEADERS, timeout=60) as http:
            for run in sim_runs(3, n_samples=256, seed=4):
                assert http.post("/v1/devices/MP-1/runs", json=run_body(run)).status_code == 201
            r = http.post("/v1/devices/MP-1/models?wait=true", json={"params": {"sigma": 15.0}})
            assert r.status_code == 201, r.text
            expected = http.post(
                "/v1/devices/MP-1/compensate", json={"t_s": [1.0, 2.0], "axes": {"x": [0.5, 0.7]}}
            ).json()["axes"]["x"]

        def one_stream(i: int) -> list[float]:
            base = (url, server["stream_url"])[i % 2]  # the API port, the data plane
            with connect(stream_url(base, "MP-1"), additional_headers=HEADERS) as ws:
                ws.send(json.dumps({"type": "start", "axes": ["x"], "format": "json"}))
                assert json.loads(ws.recv())["model_version"] == 1
                frame = {"type": "samples", "seq": 0, "t_s": [1.0, 2.0], "x": [0.5, 0.7]}
                ws.send(json.dumps(frame))
                out = json.loads(ws.recv())["x"]
                ws.send(json.dumps({"type": "stop"}))
                return out

        # whichever process and port accepts a stream, it loads the same model and answers
        # the same
        with ThreadPoolExecutor(8) as pool:
            answers = list(pool.map(one_stream, range(16)))
        assert answers == [expected] * 16
