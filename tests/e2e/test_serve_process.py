"""A real `drift serve` process: health, readiness, upload, list, simulate over HTTP."""

from __future__ import annotations

import subprocess

import httpx

from tests.processes import ADMIN_TOKEN, drift_command, free_port, wait_until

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


def test_serve_is_quiet_unless_asked(tmp_path):
    """By default `drift serve` logs one line, where it serves (no migration or library
    chatter); -v brings back the INFO lines of the service and its libraries."""
    from tests.processes import Proc, drift_env

    env = drift_env(f"sqlite:///{tmp_path / 'quiet.db'}")
    env.pop("DRIFT_LOG_LEVEL", None)
    port = free_port()
    quiet = Proc(
        ["serve", "--port", str(port)], env, tmp_path / "q.log", f"http://127.0.0.1:{port}"
    )
    try:
        quiet.wait_healthy()
    finally:
        quiet.stop(timeout=10)
    lines = [line for line in quiet.log().splitlines() if line.strip()]
    assert len(lines) == 1 and f"serving on http://127.0.0.1:{port}" in lines[0], lines

    verbose = Proc(["serve", "-v", "--port", str(free_port())], env, tmp_path / "v.log", None)
    try:
        wait_until(lambda: "Application startup complete" in verbose.log(), 30, "startup")
    finally:
        verbose.stop(timeout=10)
    log = verbose.log()
    assert "INFO alembic" in log and "INFO service.app app started" in log, log


def test_simulate_writes_the_example_device(tmp_path):
    """The shipped simulated device is what `drift simulate --csv` writes, byte for byte."""
    from pathlib import Path

    shipped = Path(__file__).resolve().parents[2] / "examples" / "simulated" / "SIM-0001"
    args = ["simulate", "--csv", str(tmp_path), "--devices", "1", "--runs", "9", "--axes", "x,y"]
    proc = subprocess.run([*drift_command(), *args], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    written = sorted((tmp_path / "SIM-0001").glob("*.csv"))
    assert [p.name for p in written] == sorted(p.name for p in shipped.glob("*.csv"))
    for path in written:
        assert path.read_bytes() == (shipped / path.name).read_bytes(), path.name
