"""A real `drift serve` process: health, readiness, upload, list, simulate over HTTP."""

from __future__ import annotations

import subprocess

import httpx

from tests.processes import ADMIN_TOKEN, drift_command

HEADERS = {"Authorization": f"Bearer {ADMIN_TOKEN}"}


def test_serve_health_upload_list(live_server):
    with httpx.Client(base_url=live_server, timeout=10) as http:
        assert http.get("/healthz").json() == {"status": "ok"}
        assert http.get("/readyz").status_code == 200
        body = {"sample_rate_hz": 1.0, "axes": {"x": [0.1, 0.3], "y": [-0.2, 0.0]}}
        r = http.post("/v1/devices/E2E-1/runs", json=body, headers=HEADERS)
        assert r.status_code == 201, r.text
        assert r.headers["location"].endswith(r.json()["id"])
        assert http.post("/v1/devices/E2E-1/runs", json=body, headers=HEADERS).status_code == 200
        runs = http.get("/v1/devices/E2E-1/runs", headers=HEADERS).json()
        assert [x["id"] for x in runs["items"]] == [r.json()["id"]]
        assert http.get("/v1/devices", headers=HEADERS).json()["items"][0]["n_runs"] == 1
        assert http.get("/v1/devices").status_code == 401
        assert "x-request-id" in http.get("/healthz").headers


def test_simulate_uploads(live_server):
    proc = subprocess.run(
        [
            *drift_command(),
            "simulate",
            "--url",
            live_server,
            "--token",
            ADMIN_TOKEN,
            "--devices",
            "2",
            "--runs",
            "2",
            "--samples",
            "64",
            "--serial-prefix",
            "SIMT-",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    assert "4/4" in proc.stderr
    devices = httpx.get(live_server + "/v1/devices?q=SIMT-", headers=HEADERS).json()["items"]
    assert [(d["serial"], d["n_runs"]) for d in devices] == [("SIMT-0001", 2), ("SIMT-0002", 2)]
