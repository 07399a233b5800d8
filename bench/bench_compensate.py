"""`POST /compensate` of a long body against a fresh `drift serve` (SQLite): time and memory.

A three-axis device trained on three simulated power-ons (the automatic choice); then
bodies of 100,000 and 1,000,000 samples of one axis, and 600,000 of three axes with a
temperature per sample and the uncertainty asked (the largest answer a body can ask for;
600,000 such samples are a 52 MB body, under the 64 MiB limit on bodies),
each posted once, smallest first: the request's wall time and the server's peak RSS (VmHWM,
which only grows, so each row's peak includes the earlier ones') over its RSS before the
first. Reference, same run: the method's own compensation (and uncertainty) of the same
samples in this process, from the version's artifact, and the body's bytes.
`--quick`: the first body only.

    python -m bench.bench_compensate [--quick]
"""

from __future__ import annotations

import json
import sys
import tempfile
import time

import httpx
import numpy as np

from bench.bench_upload import _rss_mb
from bench.loadgen import drift_server
from models.simulate import simulate_runs

SERIAL = "BENCH-COMP-1"
AXES = ("x", "y", "z")
#: What a /compensate of a million samples may cost the server.
TARGET_MB_PER_M = 200.0
TARGET_S_PER_M = 2.0


def body(n: int, axes: tuple[str, ...] = ("x",), full: bool = False) -> bytes:
    """A compensate body of `n` samples at 100 Hz, a still device's noise about 3 mg;
    `full`: also a temperature per sample and the uncertainty asked."""
    rng = np.random.default_rng(n)
    doc = {
        "t_s": (np.arange(n) / 100.0).tolist(),
        "unit": "mg",
        "axes": {a: (3.0 + rng.normal(0, 1, n)).tolist() for a in axes},
    }
    if full:
        doc["temperature_c"] = (25.0 + rng.normal(0, 0.05, n)).tolist()
        doc["uncertainty"] = True
    return json.dumps(doc).encode()


def train(srv) -> None:
    """A three-axis device from three simulated power-ons, trained by the automatic choice."""
    with httpx.Client(base_url=srv.base, headers=srv.headers(), timeout=300) as c:
        for run in simulate_runs(3, seed=5, n_samples=3000, axes=AXES):
            c.post(
                f"/v1/devices/{SERIAL}/runs",
                json={
                    "t_s": run.t_s.tolist(),
                    "unit": "mg",
                    "axes": {a: run.axes[a].tolist() for a in AXES},
                    "reference": run.reference_mg,
                },
            ).raise_for_status()
        c.post(f"/v1/devices/{SERIAL}/models?wait=true", json={}).raise_for_status()


#: (samples, axes, temperature and uncertainty too), smallest first.
CASES = ((100_000, ("x",), False), (1_000_000, ("x",), False), (600_000, AXES, True))


def measure(cases) -> list[dict]:
    out = []
    with tempfile.TemporaryDirectory() as tmp, drift_server(tmp) as srv:
        train(srv)
        model = srv.load_model(SERIAL, 1)
        headers = {**srv.headers(), "Content-Type": "application/json"}
        url = f"{srv.base}/v1/devices/{SERIAL}/compensate"
        with httpx.Client(timeout=600) as client:
            client.post(url, content=body(1000), headers=headers).raise_for_status()
            before_mb, _ = _rss_mb(srv.pid)
            for n, axes, full in cases:
                data = body(n, axes, full)
                started = time.perf_counter()
                r = client.post(url, content=data, headers=headers)
                wall = time.perf_counter() - started
                _, peak_mb = _rss_mb(srv.pid)
                doc = json.loads(data)
                t = np.asarray(doc["t_s"])
                values = {a: np.asarray(doc["axes"][a]) for a in axes}
                clock = time.perf_counter()
                model.compensate(t, values)
                if full:
                    for a in axes:
                        model.uncertainty(a, t)
                method_s = time.perf_counter() - clock
                out.append(
                    {
                        "n": n,
                        "what": ", ".join(("t_s", *axes, *(("temp_c", "σ") if full else ()))),
                        "status": r.status_code,
                        "wall_s": wall,
                        "extra_mb": peak_mb - before_mb,
                        "body_mb": len(data) / 1e6,
                        "method_s": method_s,
                    }
                )
    return out


def rows(quick: bool = False) -> list[dict]:
    out = []
    for r in measure(CASES[:1] if quick else CASES):
        per_m = 1e6 / r["n"]
        what = f"/compensate of {r['n']:,} samples ({r['what']}; {r['body_mb']:.0f} MB of JSON)"
        ok = r["status"] == 200
        judged = r["n"] >= 500_000  # the bounds are per million samples; small bodies: reported
        out.append(
            {
                "benchmark": f"server peak RSS over its idle, {what}",
                "measured": r["extra_mb"],
                "unit": "MB",
                "reference": f"HTTP {r['status']}; the body itself {r['body_mb']:.0f} MB",
                "target": f"≤ {TARGET_MB_PER_M:.0f} MB per 1e6 samples" if judged else "(reported)",
                "ok": ok and r["extra_mb"] * per_m <= TARGET_MB_PER_M if judged else None,
            }
        )
        out.append(
            {
                "benchmark": f"wall time, {what}",
                "measured": r["wall_s"],
                "unit": "s",
                "reference": f"the method's compensation of the same samples {r['method_s']:.3f} s "
                f"(× {r['wall_s'] / r['method_s']:.0f})",
                "target": f"≤ {TARGET_S_PER_M:.0f} s per 1e6 samples" if judged else "(reported)",
                "ok": ok and r["wall_s"] * per_m <= TARGET_S_PER_M if judged else None,
            }
        )
    return out


if __name__ == "__main__":
    from bench.run import format_rows

    print(format_rows(rows(quick="--quick" in sys.argv)))
