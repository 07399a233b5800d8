"""Service benchmarks against a real `drift serve` process:

- upload of a 1 M-sample three-axis run, JSON and CSV, end to end; stored bytes per sample;
- training through the API on the paper-sized device (9 × 1024) to a ready version;
- one WebSocket stream, frames of 256 samples, binary and JSON: samples/s, round trip p50/p99.

    python -m bench.bench_service [--quick]
"""

from __future__ import annotations

import contextlib
import io
import json
import sqlite3
import sys
import tempfile
import time
from pathlib import Path

import httpx
import numpy as np
from websockets.sync.client import connect

from bench.loadgen import TOKEN, drift_server
from models.simulate import simulate_runs
from service.streaming import wire


@contextlib.contextmanager
def serve(workdir: Path):
    """A `drift serve` subprocess on a free port with its own SQLite file: (URL, file)."""
    with drift_server(workdir) as server:
        yield server.base, Path(server.database_url.removeprefix("sqlite:///"))


def _headers(**extra) -> dict:
    return {"Authorization": f"Bearer {TOKEN}", **extra}


def _timed_upload(client: httpx.Client, path: str, content, content_type: str) -> float:
    """Seconds of one upload (which must succeed)."""
    started = time.perf_counter()
    r = client.post(path, content=content, headers=_headers(**{"Content-Type": content_type}))
    seconds = time.perf_counter() - started
    r.raise_for_status()
    return seconds


def _upload_rows(client: httpx.Client, db: Path, n: int) -> list[dict]:
    rng = np.random.default_rng(0)
    t = np.arange(n) / 100.0
    axes = {a: np.round(rng.normal(0, 5, n), 3) for a in ("x", "y", "z")}
    # A 100 Hz run given by its rate (docs/api.md); per-sample t_s at full precision would push a
    # 1 M × 3-axis body past the 64 MiB default limit.
    body = json.dumps(
        {
            "sample_rate_hz": 100.0,
            "t0_s": 0.0,
            "unit": "mg",
            "axes": {a: v.tolist() for a, v in axes.items()},
        }
    )
    json_s = _timed_upload(client, "/v1/devices/BENCH-UP-JSON/runs", body, "application/json")
    csv = io.StringIO()
    csv.write("t_s,x,y,z\n")
    np.savetxt(
        csv, np.column_stack([t, axes["x"] + 1, axes["y"], axes["z"]]), fmt="%.3f", delimiter=","
    )
    csv_bytes = csv.getvalue().encode()
    csv_s = _timed_upload(client, "/v1/devices/BENCH-UP-CSV/runs?unit=mg", csv_bytes, "text/csv")
    with sqlite3.connect(db) as con:
        stored = con.execute("select sum(length(data)) from run_data").fetchone()[0]
    per_sample = stored / (2 * n)
    return [
        {
            "benchmark": f"upload, JSON, {n:,} samples × 3 axes",
            "measured": json_s,
            "unit": "s",
            "reference": f"body {len(body) / 1e6:.0f} MB",
            "target": "≤ 3 s",
            "ok": bool(json_s <= 3.0),
        },
        {
            "benchmark": f"upload, CSV, {n:,} samples × 3 axes",
            "measured": csv_s,
            "unit": "s",
            "reference": f"body {len(csv_bytes) / 1e6:.0f} MB",
            "target": "≤ 2 s",
            "ok": bool(csv_s <= 2.0),
        },
        {
            "benchmark": "stored bytes per sample (t + 3 axes, compressed)",
            "measured": per_sample,
            "unit": "B",
            "reference": "raw float64: 32 B",
            "target": "(reported)",
            "ok": None,
        },
    ]


def _train_row(client: httpx.Client, serial: str, with_temperature: bool) -> dict:
    for run in simulate_runs(n_runs=9, seed=0, with_temperature=with_temperature):
        body = {
            "t_s": run.t_s.tolist(),
            "unit": "mg",
            "axes": {"x": run.axes["x"].tolist()},
            "reference": {"x": run.reference_mg["x"]},
        }
        if with_temperature:
            body["temperature_c"] = run.temperature_c.tolist()
        client.post(f"/v1/devices/{serial}/runs", headers=_headers(), json=body).raise_for_status()
    started = time.perf_counter()
    r = client.post(f"/v1/devices/{serial}/models?wait=true", headers=_headers(), json={})
    elapsed = time.perf_counter() - started
    ok = r.status_code == 201
    if with_temperature:
        what = "with temperature (1 °C of swing: too little for the temperature candidates)"
        target, met = "(reported)", None
    else:
        what = "constant temperature, as in the paper"
        target, met = "≤ 2 s", bool(ok and elapsed <= 2.0)
    return {
        "benchmark": f"training through the API, 9 × 1024, {what}, to a ready version",
        "measured": elapsed,
        "unit": "s",
        "reference": f"HTTP {r.status_code}; includes the choice and the nested "
        "leave-one-run-out evaluation",
        "target": target,
        "ok": met,
    }


def _stream_rows(base: str, serial: str, n_frames: int) -> list[dict]:
    rows = []
    ws_url = base.replace("http", "ws") + f"/v1/devices/{serial}/stream"
    frame = 256
    for fmt in ("binary", "json"):
        rtts = []
        with connect(ws_url, additional_headers=_headers(), max_size=2**24) as ws:
            ws.send(
                json.dumps(
                    {"type": "start", "axes": ["x"], "unit": "mg", "denoise": "off", "format": fmt}
                )
            )
            ready = json.loads(ws.recv())
            assert ready["type"] == "ready", ready
            rng = np.random.default_rng(1)
            started = time.perf_counter()
            for seq in range(n_frames):
                t = (seq * frame + np.arange(frame)) / 100.0
                x = rng.normal(-3, 1.5, frame)
                sent = time.perf_counter()
                if fmt == "binary":
                    ws.send(wire.encode_columns(seq, [t, x]))
                    reply = ws.recv()
                    assert wire.decode(reply, 2)[0] == seq
                else:
                    ws.send(
                        json.dumps(
                            {"type": "samples", "seq": seq, "t_s": t.tolist(), "x": x.tolist()}
                        )
                    )
                    reply = json.loads(ws.recv())
                    assert reply["seq"] == seq, reply
                rtts.append(time.perf_counter() - sent)
            elapsed = time.perf_counter() - started
            ws.send(json.dumps({"type": "stop"}))
        rtt = np.array(rtts) * 1e3
        rows.append(
            {
                "benchmark": f"WebSocket, one stream, {fmt} frames of {frame}, one frame in flight",
                "measured": n_frames * frame / elapsed,
                "unit": "samples/s",
                "reference": f"round trip p50 {np.percentile(rtt, 50):.2f} ms, "
                f"p99 {np.percentile(rtt, 99):.2f} ms",
                "target": "(reported)",
                "ok": None,
            }
        )
    return rows


def rows(quick: bool = False) -> list[dict]:
    with (
        tempfile.TemporaryDirectory() as tmp,
        serve(Path(tmp)) as (base, db),
        httpx.Client(base_url=base, timeout=120) as client,
    ):
        out = _upload_rows(client, db, 100_000 if quick else 1_000_000)
        out.append(_train_row(client, "BENCH-PAPER", with_temperature=False))
        out.append(_train_row(client, "BENCH-PAPER-T", with_temperature=True))
        out.extend(_stream_rows(base, "BENCH-PAPER", 200 if quick else 2000))
    return out


if __name__ == "__main__":
    from bench.run import format_rows

    print(format_rows(rows(quick="--quick" in sys.argv)))
