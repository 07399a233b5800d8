"""One stream against a real `drift serve` process: train, then stream JSON and binary, on
the API port and on the data plane."""

from __future__ import annotations

import json
import subprocess

import httpx
import numpy as np
from websockets.sync.client import connect

from service.cli.stream import read_csv, replay, stream_url
from tests.processes import ADMIN_TOKEN, drift_command, drift_serve_process
from tests.service.helpers import run_body, sim_runs

HEADERS = {"Authorization": f"Bearer {ADMIN_TOKEN}"}


def test_stream_against_a_live_server(tmp_path, port):
    with drift_serve_process(tmp_path) as server:
        _stream_against(server["url"], server["url" if port == "api" else "stream_url"], tmp_path)


def _stream_against(live_server: str, stream_base: str, tmp_path) -> None:
    """Train through the API at `live_server`, then stream through `stream_base`."""
    http = httpx.Client(base_url=live_server, headers=HEADERS, timeout=60)
    for run in sim_runs(3, n_samples=256, axes=("x", "y"), seed=3):
        r = http.post("/v1/devices/E2E-1/runs", json=run_body(run))
        assert r.status_code == 201, r.text
    r = http.post("/v1/devices/E2E-1/models?wait=true", json={"params": {"sigma": 15.0}})
    assert r.status_code == 201, r.text
    assert r.json()["version"] == 1

    fresh = sim_runs(1, n_samples=300, axes=("x", "y"), seed=9)[0]
    t = 2.0 + np.asarray(fresh.t_s)
    axes = {a: np.asarray(v) for a, v in fresh.axes.items()}
    expected = http.post(
        "/v1/devices/E2E-1/compensate",
        json={"t_s": t.tolist(), "axes": {a: v.tolist() for a, v in axes.items()}},
    ).json()

    url = stream_url(stream_base, "E2E-1")
    assert url.startswith("ws://") and url.endswith("/v1/devices/E2E-1/stream")
    got = []
    with connect(url, additional_headers=HEADERS) as ws:
        ws.send(json.dumps({"type": "start", "axes": ["x", "y"], "format": "json"}))
        assert json.loads(ws.recv())["model_version"] == 1
        for seq, lo in enumerate(range(0, 300, 128)):
            sl = slice(lo, lo + 128)
            ws.send(
                json.dumps(
                    {
                        "type": "samples",
                        "seq": seq,
                        "t_s": t[sl].tolist(),
                        "x": axes["x"][sl].tolist(),
                        "y": axes["y"][sl].tolist(),
                    }
                )
            )
            out = json.loads(ws.recv())
            assert out["seq"] == seq
            got += out["x"]
        ws.send(json.dumps({"type": "stop"}))
    assert got == expected["axes"]["x"]

    # the `drift stream` replay, binary frames, over the same server
    csv_path = tmp_path / "replay.csv"
    rows = np.column_stack([t, axes["x"] / 1000, axes["y"] / 1000])
    np.savetxt(csv_path, rows, delimiter=",", header="t_s,ax_g,ay_g", comments="", fmt="%.17g")
    data = read_csv(csv_path)
    assert data.unit_hint == "g" and list(data.axes) == ["x", "y"]
    result = replay(url, ADMIN_TOKEN, data, unit="g", frame=64, fmt="binary")
    assert result.frames == 5 and result.samples_sent == 300 and result.versions == [1]
    x = np.concatenate(result.out["x"]) * 1000
    assert np.allclose(x, expected["axes"]["x"], atol=1e-9)

    cli = subprocess.run(
        [
            *drift_command(),
            "stream",
            "--url",
            stream_base,
            "--serial",
            "E2E-1",
            "--token",
            ADMIN_TOKEN,
            "--csv",
            str(csv_path),
            "--frame",
            "100",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert cli.returncode == 0, cli.stderr
    assert "frames: 3" in cli.stdout and "model version: 1" in cli.stdout
    assert "p50" in cli.stdout
