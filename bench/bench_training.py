"""Training benchmarks: real-sized devices, from runs to a ready version.

- 5 runs × 10,000 s at 1 Hz × 3 axes, anchored (anchor_s 60): in process, split into
  selection + evaluation, fit and tables; then through the API (`drift serve`, SQLite) to a
  ready version, and the first compensation (which loads the version and builds its
  tables);
- 6 runs × 1,000,000 samples at 100 Hz × 3 axes, evaluation included, in a fresh process
  (its peak RSS is the job's);
- 20 such 1 Hz devices queued at once, one `drift worker` then two, on PostgreSQL.

    python -m bench.bench_training [--quick]
"""

from __future__ import annotations

import json
import resource
import subprocess
import sys
import tempfile
import time
from unittest import mock

import httpx
import numpy as np

from models import evaluation
from models.drift import DriftModel
from models.evaluation import axis_entry, fit_and_evaluate
from models.kernels import nw_1d
from models.simulate import simulate_runs
from models.wavelet import wp_denoise

AXES = ("x", "y", "z")
ANCHOR_S = 60.0


def device_runs(seed: int, n_runs: int, n_samples: int, rate_hz: float):
    """A simulated device whose turn-on offset and warm-up vary between power-ons."""
    return simulate_runs(
        n_runs,
        seed=seed,
        n_samples=n_samples,
        sample_rate_hz=rate_hz,
        axes=AXES,
        sigma_b0_mg=1.0,
        A_jitter=0.2,
        tau_jitter=0.2,
    )


def train_in_process(runs, params: dict) -> dict:
    """Seconds of each stage of a training job, done as the worker does it. The evaluation
    tables are built axis after axis in the calling thread (while the next axes' engines
    may be built on another): their time is timed there, the rest is the selection's."""
    evaluating = {"s": 0.0}

    def timed_entry(engine):
        started = time.perf_counter()
        try:
            return axis_entry(engine)
        finally:
            evaluating["s"] += time.perf_counter() - started

    started = time.perf_counter()
    model = DriftModel(**params, axes=list(AXES))
    with mock.patch.object(evaluation, "axis_entry", timed_entry):
        metrics = fit_and_evaluate(model, runs)
    fitted = time.perf_counter()
    model.prepare()  # the streaming tables (built when a version is first used)
    tabled = time.perf_counter()
    return {
        "selection_s": fitted - started - evaluating["s"],
        "evaluation_s": evaluating["s"],
        "fit_and_evaluate_s": fitted - started,
        "tables_s": tabled - fitted,
        "total_s": tabled - started,
        "choices": dict(model.choice_),
        "gate": all(e["gate"]["passed"] for e in metrics["axes"].values()),
    }


def exact_fold_s(runs, sigma: float) -> float:
    """Seconds of one exact GRNN prediction of a held-out run from the others (what each
    fold of the evaluation cost when it summed kernels directly)."""
    train = runs[1:]
    c = np.concatenate([r.t_s for r in train])
    y = np.concatenate([r.drift("x") for r in train])
    order = np.argsort(c, kind="stable")
    started = time.perf_counter()
    nw_1d(runs[0].t_s, c[order], y[order], np.ones(c.size), sigma)
    return time.perf_counter() - started


def _split(r: dict) -> str:
    return (
        f"denoising, σ searches, choice and fit {r['selection_s']:.1f} s + evaluation "
        f"tables {r['evaluation_s']:.1f} s + streaming tables {r['tables_s']:.1f} s"
    )


def one_hertz_rows(quick: bool) -> list[dict]:
    n = 2_000 if quick else 10_000
    runs = device_runs(seed=1, n_runs=5, n_samples=n, rate_hz=1.0)
    params = {"anchor_s": ANCHOR_S}
    r = train_in_process(runs, params)
    ref = exact_fold_s(runs, sigma=300.0)
    rows = [
        {
            "benchmark": f"training in process, 5 runs × {n:,} s at 1 Hz × 3 axes, anchored",
            "measured": r["total_s"],
            "unit": "s",
            "reference": f"{_split(r)}; one exact fold prediction {ref:.2f} s "
            f"(× {r['total_s'] / ref:.1f}); chose {r['choices']}",
            "target": "(split reported)",
            "ok": None,
        }
    ]
    api = _through_the_api(runs, params)
    rows.append(
        {
            "benchmark": f"training through the API, 5 runs × {n:,} s at 1 Hz × 3 axes, "
            "anchored, to a ready version",
            "measured": api["ready_s"],
            "unit": "s",
            "reference": f"in process {r['total_s']:.1f} s "
            f"(× {api['ready_s'] / r['total_s']:.2f}); "
            f"first /compensate after it {api['first_compensate_s']:.2f} s (loads the version "
            "and builds its tables)",
            "target": "≤ 15 s",
            "ok": bool(api["status"] == 201 and api["ready_s"] <= 15.0),
        }
    )
    return rows


def _through_the_api(runs, params: dict) -> dict:
    from bench.loadgen import drift_server

    serial = "BENCH-LONG"
    with (
        tempfile.TemporaryDirectory() as tmp,
        drift_server(tmp) as srv,
        httpx.Client(base_url=srv.base, headers=srv.headers(), timeout=120) as client,
    ):
        for run in runs:
            body = {
                "sample_rate_hz": 1.0,
                "t0_s": float(run.t_s[0]),
                "unit": "mg",
                "axes": {a: run.axes[a].tolist() for a in AXES},
                "reference": dict(run.reference_mg),
            }
            client.post(f"/v1/devices/{serial}/runs", json=body).raise_for_status()
        started = time.perf_counter()
        r = client.post(f"/v1/devices/{serial}/models?wait=true", json={"params": params})
        ready = time.perf_counter() - started
        started = time.perf_counter()
        comp = {"t_s": [100.0, 101.0], "unit": "mg", "axes": {a: [0.0, 0.0] for a in AXES}}
        client.post(f"/v1/devices/{serial}/compensate", json=comp).raise_for_status()
        first = time.perf_counter() - started
    return {"status": r.status_code, "ready_s": ready, "first_compensate_s": first}


def big_job(quick: bool) -> dict:
    """The 100 Hz job, run in this process (called in a fresh one by `big_rows`)."""
    n = 100_000 if quick else 1_000_000
    runs = device_runs(seed=2, n_runs=6, n_samples=n, rate_hz=100.0)
    rss_inputs = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    started = time.perf_counter()
    for run in runs:  # the floor: denoising every run once, per axis
        for axis in AXES:
            wp_denoise(run.drift(axis))
    denoise_s = time.perf_counter() - started
    r = train_in_process(runs, {})
    r.update(
        n=n,
        denoise_s=denoise_s,
        rss_inputs_mb=rss_inputs,
        peak_rss_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
    )
    return r


def big_rows(quick: bool) -> list[dict]:
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "bench.bench_training",
            "--big-job",
            *(["--quick"] if quick else []),
        ],
        check=True,
        capture_output=True,
        text=True,
    )
    r = json.loads(out.stdout.strip().splitlines()[-1])
    gib = r["peak_rss_mb"] / 1024.0
    return [
        {
            "benchmark": f"training in process, 6 runs × {r['n']:,} samples at 100 Hz × 3 axes, "
            "evaluation included",
            "measured": r["total_s"],
            "unit": "s",
            "reference": f"{_split(r)}; denoising the 18 series alone {r['denoise_s']:.1f} s "
            f"(× {r['total_s'] / r['denoise_s']:.1f}); chose {r['choices']}",
            "target": "≤ 60 s",
            "ok": bool(r["total_s"] <= 60.0),
        },
        {
            "benchmark": "peak memory of that job (fresh process, inputs included)",
            "measured": gib,
            "unit": "GiB",
            "reference": f"after simulating the inputs {r['rss_inputs_mb'] / 1024.0:.2f} GiB",
            "target": "≤ 2 GB",
            "ok": bool(r["peak_rss_mb"] * 2**20 <= 2e9),
        },
    ]


def queue_rows(quick: bool) -> list[dict]:
    from bench.bench_load import drift_server, pg_database, train_with_workers, worker_rows

    n_devices = 4 if quick else 20
    n = 2_000 if quick else 10_000
    serials = [f"LONG-{i:03d}" for i in range(n_devices)]
    with (
        tempfile.TemporaryDirectory() as tmp,
        pg_database() as url,
        drift_server(tmp, database_url=url, env={"DRIFT_IN_PROCESS_WORKER": "false"}) as srv,
    ):
        with httpx.Client(base_url=srv.base, headers=srv.headers(), timeout=120) as client:
            for d, serial in enumerate(serials):
                for run in device_runs(seed=100 + d, n_runs=5, n_samples=n, rate_hz=1.0):
                    body = {
                        "sample_rate_hz": 1.0,
                        "unit": "mg",
                        "axes": {a: run.axes[a].tolist() for a in AXES},
                        "reference": dict(run.reference_mg),
                    }
                    client.post(f"/v1/devices/{serial}/runs", json=body).raise_for_status()
        results = train_with_workers(srv, url, serials, {"params": {"anchor_s": ANCHOR_S}})
    label = f"training {n_devices} devices of 5 × {n:,} s at 1 Hz × 3 axes queued at once"
    return worker_rows(results, label, n_devices)


def rows(quick: bool = False) -> list[dict]:
    return one_hertz_rows(quick) + big_rows(quick) + queue_rows(quick)


if __name__ == "__main__":
    if "--big-job" in sys.argv:
        print(json.dumps(big_job(quick="--quick" in sys.argv)))
    else:
        from bench.run import format_rows

        print(format_rows(rows(quick="--quick" in sys.argv)))
