"""Long runs: a day in a thermal chamber, trained and evaluated through the API.

The device (`models.simulate`) lies in a chamber that cycles ±10 °C around 15 °C every
6 h (20 °C of swing; the sensing element lags the sensor by 15 min). Its drift per axis:
the paper's warm-up, 0.3 mg/°C + 0.01 mg/°C², a hysteresis of ±1 mg, a turn-on offset
that varies by 1 mg between power-ons, a random walk of 0.002 mg/√s, white noise of 1 mg,
quantised to 1/1800 g. The cases, three axes each:

- one day-long run at 1 Hz (86,400 samples): a single power-on, so the σ searches and
  the evaluation run on 5 contiguous blocks of it;
- the same day at 10 Hz (864,000 samples);
- two such 1 Hz days, as two power-ons (leave-one-run-out, and inside each fold the
  single training run's own blocked search).

Each case is uploaded (in LSB, so the 10 Hz body stays small) to a fresh `drift serve`
(SQLite, its in-process worker) and trained with the default request (automatic choice,
evaluation included): the time runs from the POST to the ready version, and the memory is
the server process's peak RSS (uploads included). References measured in the same run:
the same training in this process, split into its stages; and one fold of the 1 Hz day's
blocked σ search (block 3 of 5 from the other four, at σ = 1,000 s) summed exactly by the
windowed direct sum (`models.kernels.nw_1d`): the cost that `models.held_out` avoids for
the far cells of every fold, nested level and σ.

    python -m bench.bench_long [--quick]
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import httpx
import numpy as np

from bench.bench_training import train_in_process
from models.kernels import nw_1d
from models.simulate import DeviceSpec, simulate_runs

AXES = ("x", "y", "z")
LSB_PER_G = 1800.0
DAY_S = 86_400
CHAMBER = DeviceSpec(
    lsb_per_g=LSB_PER_G,
    sigma_b0_mg=1.0,
    rw_mg_per_sqrt_s=0.002,
    temp0_c=15.0,
    temp_rise_c=0.0,
    temp_cycle_c=10.0,
    temp_cycle_s=6 * 3600.0,
    temp_coeff_mg_per_c=0.3,
    temp_quad_mg_per_c2=0.01,
    temp_lag_s=900.0,
    temp_hysteresis_mg=1.0,
    white_mg=1.0,
    spike_rate=0.0,
)


def chamber_runs(n_runs: int, rate_hz: float, seconds: int, seed: int = 7):
    """`n_runs` power-ons of the chamber device, each `seconds` long at `rate_hz`."""
    return simulate_runs(
        n_runs,
        seed=seed,
        spec=CHAMBER,
        n_samples=int(seconds * rate_hz),
        sample_rate_hz=rate_hz,
        axes=AXES,
    )


def _body(run, rate_hz: float) -> dict:
    lsb_mg = 1000.0 / LSB_PER_G
    return {
        "sample_rate_hz": rate_hz,
        "t0_s": float(run.t_s[0]),
        "unit": "lsb",
        "lsb_per_g": LSB_PER_G,
        "axes": {a: np.rint(run.axes[a] / lsb_mg).astype(int).tolist() for a in AXES},
        "temperature_c": run.temperature_c.tolist(),
    }


def _peak_rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return float(line.split()[1]) / 1024.0
    raise RuntimeError("no VmHWM in /proc status")


def through_the_api(runs, rate_hz: float, serial: str) -> dict:
    """Upload `runs`, train with the default request and wait for the ready version:
    seconds from the POST, the server's peak RSS, the job's outcome."""
    from bench.loadgen import drift_server

    with (
        tempfile.TemporaryDirectory() as tmp,
        drift_server(tmp) as srv,
        httpx.Client(base_url=srv.base, headers=srv.headers(), timeout=300) as client,
    ):
        for run in runs:
            client.post(f"/v1/devices/{serial}/runs", json=_body(run, rate_hz)).raise_for_status()
        started = time.perf_counter()
        r = client.post(f"/v1/devices/{serial}/models?wait=true", json={})
        if r.status_code == 202:  # still training after the longest wait: poll the job
            job = r.json()["job"]["id"]
            while client.get(f"/v1/jobs/{job}").json()["status"] not in ("succeeded", "failed"):
                time.sleep(0.05)
        ready = time.perf_counter() - started
        versions = client.get(f"/v1/devices/{serial}/models").json()
        peak = _peak_rss_mb(srv.proc.pid)
    return {"ready_s": ready, "peak_rss_mb": peak, "versions": len(versions.get("items", []))}


def direct_fold_s(run, sigma_s: float = 1000.0) -> float:
    """Seconds of one blocked fold summed by the windowed direct sum: block 3 of 5 of the
    run's x drift predicted from the other four blocks, at every sample of the block."""
    t, y = np.asarray(run.t_s), run.drift("x")
    block = (np.arange(t.size) * 5) // t.size == 2
    started = time.perf_counter()
    nw_1d(t[block], t[~block], y[~block], np.ones(int((~block).sum())), sigma_s)
    return time.perf_counter() - started


def _split(r: dict) -> str:
    return (
        f"in process {r['fit_and_evaluate_s']:.1f} s (evaluation tables "
        f"{r['evaluation_s']:.1f} s of it; then streaming tables {r['tables_s']:.1f} s); "
        f"chose {r['choices']}"
    )


def rows(quick: bool = False) -> list[dict]:
    seconds = DAY_S // 8 if quick else DAY_S
    hours = f"{seconds / 3600:g} h"
    cases = (
        (f"one {hours} run at 1 Hz", 1, 1.0, 10.0),
        (f"one {hours} run at 10 Hz", 1, 10.0, 60.0),
        (f"two {hours} runs at 1 Hz (two power-ons)", 2, 1.0, None),
    )
    out, peaks = [], []
    fold_s = None
    for i, (label, n_runs, rate, target) in enumerate(cases):
        print(f"[long] {label}", file=sys.stderr, flush=True)
        runs = chamber_runs(n_runs, rate, seconds)
        n = runs[0].n_samples
        if fold_s is None:
            fold_s = direct_fold_s(runs[0])
        api = through_the_api(runs, rate, f"CHAMBER-{i}")
        local = train_in_process(runs, {})
        peaks.append((label, api["peak_rss_mb"]))
        ok = api["versions"] == 1 and (target is None or api["ready_s"] <= target)
        out.append(
            {
                "benchmark": f"training through the API, {label} ({n:,} samples each) × 3 axes, "
                "20 °C thermal cycles, evaluation included, to a ready version",
                "measured": api["ready_s"],
                "unit": "s",
                "reference": f"{_split(local)}; server peak RSS {api['peak_rss_mb']:.0f} MB; "
                f"one blocked fold at σ = 1,000 s by the direct sum {fold_s:.2f} s",
                "target": "(reported)" if target is None else f"≤ {target:g} s",
                "ok": bool(ok) if target is not None else (None if ok else False),
            }
        )
    label, worst = max(peaks, key=lambda p: p[1])
    out.append(
        {
            "benchmark": "peak memory of the server through those trainings (fresh server each, "
            "uploads included)",
            "measured": worst / 1024.0,
            "unit": "GiB",
            "reference": "; ".join(f"{name} {mb:.0f} MB" for name, mb in peaks),
            "target": "≤ 2 GB",
            "ok": bool(worst * 2**20 <= 2e9),
        }
    )
    return out


if __name__ == "__main__":
    from bench.run import format_rows

    print(format_rows(rows(quick="--quick" in sys.argv)))
