"""Upload memory: a fresh `drift serve` (SQLite) taking many large JSON uploads at once.

50 concurrent uploads of 100,000-sample runs with three axes, per-sample `t_s` and
`temperature_c` (a factory line's full form, each body a distinct run, over ten devices),
then the same again (bench_load's upload load: each run stored once): the server's peak
RSS (VmHWM of the process, which `drift serve` with one process is), against its idle RSS
after one small upload and the bytes of the bodies, and the wall time of the 50 uploads.
`--quick`: 10 uploads of 50,000 samples.

    python -m bench.bench_upload [--quick]
"""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path

import httpx
import numpy as np

from bench.bench_load import upload_load
from bench.loadgen import drift_server

TARGET_MB = 500.0
AXES = ("x", "y", "z")


def _rss_mb(pid: int) -> tuple[float, float]:
    """(current, peak) resident set of process `pid` in MB (Linux /proc)."""
    fields = dict(
        line.split(":", 1) for line in Path(f"/proc/{pid}/status").read_text().splitlines()
    )
    kib = {k: int(fields[k].split()[0]) for k in ("VmRSS", "VmHWM")}
    return kib["VmRSS"] * 1024 / 1e6, kib["VmHWM"] * 1024 / 1e6


def body(i: int, n: int) -> bytes:
    """Upload `i`, a distinct run of `n` samples: t_s at 100 Hz, x, y, z in mg at full
    float64 precision (noise, as a still device gives), temperature per sample."""
    rng = np.random.default_rng(i)
    return json.dumps(
        {
            "t_s": (np.arange(n) / 100.0).tolist(),
            "unit": "mg",
            "axes": {a: (rng.normal(0, 5, n) + (a == "z") * 1000.0).tolist() for a in AXES},
            "reference": {"x": 0.0, "y": 0.0, "z": 1000.0},
            "temperature_c": (25.0 + 0.01 * i + rng.normal(0, 0.05, n)).tolist(),
        }
    ).encode()


def measure(count: int, n: int) -> dict:
    """Idle and peak RSS of a fresh server around `count` concurrent uploads of `n` samples
    (bench_load's upload load: then the same again, each run stored once)."""
    with tempfile.TemporaryDirectory() as tmp, drift_server(tmp) as srv:
        small = {"sample_rate_hz": 1.0, "axes": {a: [0.0, 1.0] for a in AXES}}
        httpx.post(
            srv.base + "/v1/devices/BENCH-UP-IDLE/runs", json=small, headers=srv.headers()
        ).raise_for_status()
        idle_mb, _ = _rss_mb(srv.pid)
        load = upload_load(srv, count, n, body=body)
        _, peak_mb = _rss_mb(srv.pid)
    return {
        "count": count,
        "n": n,
        "idle_mb": idle_mb,
        "peak_mb": peak_mb,
        "wall_s": load["elapsed_s"],
        "body_mb": load["mb_per_s"] * load["elapsed_s"],
        "arrays_mb": count * n * (len(AXES) + 2) * 8 / 1e6,
        "ok": load["ok"],
    }


def rows(quick: bool = False) -> list[dict]:
    r = measure(10, 50_000) if quick else measure(50, 100_000)
    what = f"{r['count']} concurrent JSON uploads of {r['n']:,}-sample runs (t_s, x, y, z, temp)"

    return [
        {
            "benchmark": f"peak server RSS, {what}",
            "measured": r["peak_mb"],
            "unit": "MB",
            "reference": f"idle server {r['idle_mb']:.0f} MB; bodies {r['body_mb']:.0f} MB, "
            f"their float64 arrays {r['arrays_mb']:.0f} MB; each run stored once: {r['ok']}",
            "target": f"≤ {TARGET_MB:.0f} MB",
            "ok": bool(r["ok"] and r["peak_mb"] <= TARGET_MB),
        },
        {
            "benchmark": f"wall time, {what}",
            "measured": r["wall_s"],
            "unit": "s",
            "reference": f"{r['body_mb'] / r['wall_s']:.1f} MB of JSON per second; "
            f"{r['count'] * r['n'] / r['wall_s']:,.0f} samples per second",
            "target": "(reported)",
            "ok": None,
        },
    ]


if __name__ == "__main__":
    from bench.run import format_rows

    print(format_rows(rows(quick="--quick" in sys.argv)))
