"""Engine benchmarks: streaming per mode, drift-model training (docs/method.md §8).

python -m bench.bench_engine [--quick]
"""

from __future__ import annotations

import resource
import sys
import time

import numpy as np

from bench.timing import best_of_s, min_interleaved
from models.drift import DriftModel, Run
from models.simulate import simulate_runs
from models.streaming import MIN_LAG, StreamCompensator

#: Asking for the uncertainty may cost at most this much per sample.
UNCERTAINTY_RATIO = 1.3


def _stream_rate(
    model: DriftModel, run: Run, denoise: str, frame: int, uncertainty: bool = False
) -> tuple[float, float]:
    """Samples per second through one StreamCompensator, and seconds per frame."""
    sc = StreamCompensator(model, denoise=denoise, uncertainty=uncertainty)
    n = run.n_samples
    started = time.perf_counter()
    frames = 0
    for a in range(0, n, frame):
        sc.push(run.t_s[a : a + frame], {"x": run.axes["x"][a : a + frame]})
        frames += 1
    sc.flush()
    elapsed = time.perf_counter() - started
    return n / elapsed, elapsed / frames


def _small_frame_rates(model: DriftModel, t: np.ndarray, x: np.ndarray, frame: int):
    """Samples per second of frames of `frame` samples through push_rows (one array of
    rows, as the service views a binary frame) and through push (named columns), in the
    same run."""
    rows = np.column_stack([t, x])
    frames = [rows[a : a + frame] for a in range(0, len(t), frame)]
    sc = StreamCompensator(model)
    started = time.perf_counter()
    for block in frames:
        sc.push_rows(block)
    rows_rate = len(t) / (time.perf_counter() - started)
    sc = StreamCompensator(model)
    started = time.perf_counter()
    for a in range(0, len(t), frame):
        sc.push(t[a : a + frame], {"x": x[a : a + frame]})
    return rows_rate, len(t) / (time.perf_counter() - started)


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def rows(quick: bool = False) -> list[dict]:
    out: list[dict] = []
    # --- streaming: a paper-sized model, a long 100 Hz stream
    train = simulate_runs(n_runs=8, seed=0)
    model = DriftModel().fit(train).prepare()
    n_stream = 200_000 if quick else 2_000_000
    t = np.arange(n_stream) / 100.0
    x = np.random.default_rng(0).normal(0.0, 1.5, n_stream) - 3.0
    stream_run = Run(t_s=t, axes={"x": x})
    batch_started = time.perf_counter()
    model.compensate(t, {"x": x})
    batch_rate = n_stream / (time.perf_counter() - batch_started)
    for denoise, frame, target in (
        ("off", 4096, 10e6),
        ("off", 512, None),
        ("causal", 512, 500e3),
        ("lag", 512, 500e3),
        ("lag", 256, None),
    ):
        rate, per_frame = _stream_rate(model, stream_run, denoise, frame)
        delay = {"off": "0 samples", "causal": "0 samples", "lag": f"{MIN_LAG} samples"}[denoise]
        out.append(
            {
                "benchmark": f"stream {denoise}, frames of {frame} (adds {delay})",
                "measured": rate,
                "unit": "samples/s",
                "reference": f"batch compensate {batch_rate:.3g} samples/s; "
                f"{per_frame * 1e3:.3f} ms per frame",
                "target": f"≥ {target:.3g} samples/s" if target else "(shown for context)",
                "ok": None if target is None else bool(rate >= target),
            }
        )

    # --- with the uncertainty (σ per sample and axis): batch, and frames of 4096
    def batch_with_sigma() -> None:
        model.compensate(t, {"x": x})
        model.uncertainty("x", t)

    plain_s, sigma_s = min_interleaved(
        lambda: best_of_s(lambda: model.compensate(t, {"x": x}), 1),
        lambda: best_of_s(batch_with_sigma, 1),
    )
    plain_per_sample, sigma_per_sample = min_interleaved(  # seconds per sample
        lambda: 1.0 / _stream_rate(model, stream_run, "off", 4096)[0],
        lambda: 1.0 / _stream_rate(model, stream_run, "off", 4096, True)[0],
    )
    plain_rate, sigma_rate = 1.0 / plain_per_sample, 1.0 / sigma_per_sample
    for label, ratio, rate in (
        ("batch compensate + uncertainty", sigma_s / plain_s, n_stream / sigma_s),
        ("stream off with uncertainty, frames of 4096", plain_rate / sigma_rate, sigma_rate),
    ):
        out.append(
            {
                "benchmark": label,
                "measured": rate,
                "unit": "samples/s",
                "reference": f"× {ratio:.2f} per sample of the same without it (same run)",
                "target": f"≤ × {UNCERTAINTY_RATIO} per sample",
                "ok": bool(ratio <= UNCERTAINTY_RATIO),
            }
        )
    # --- the fleet's frames: 10 samples (100 Hz, 10 frames/s), as rows
    n_small = 20_000 if quick else 200_000
    for label, start_s in (("after power-on", 0.0), ("2 h after power-on (tail table)", 7200.0)):
        rows_rate, push_rate = _small_frame_rates(model, t[:n_small] + start_s, x[:n_small], 10)
        out.append(
            {
                "benchmark": f"stream off, frames of 10 rows (push_rows), {label}",
                "measured": rows_rate,
                "unit": "samples/s",
                "reference": f"push() of the same frames as named arrays: {push_rate:.3g} "
                f"samples/s (push_rows × {rows_rate / push_rate:.2f}); "
                f"{10 / rows_rate * 1e6:.1f} µs per frame",
                "target": "(shown for context)",
                "ok": None,
            }
        )
    # --- training with sigma="auto"
    paper = simulate_runs(n_runs=9, seed=1)
    started = time.perf_counter()
    DriftModel().fit(paper)
    paper_s = time.perf_counter() - started
    out.append(
        {
            "benchmark": 'DriftModel.fit, sigma="auto", 9 runs × 1024 samples',
            "measured": paper_s,
            "unit": "s",
            "reference": "paper-sized device (1 Hz, 17 min runs)",
            "target": "≤ 1 s",
            "ok": bool(paper_s <= 1.0),
        }
    )
    n_big = 100_000 if quick else 1_000_000
    rss_before = _peak_rss_mb()
    big = simulate_runs(
        n_runs=6, seed=2, n_samples=n_big, sample_rate_hz=100.0, with_temperature=False
    )
    started = time.perf_counter()
    fitted = DriftModel().fit(big)
    big_s = time.perf_counter() - started
    rss_after = _peak_rss_mb()
    out.append(
        {
            "benchmark": f'DriftModel.fit, sigma="auto", 6 runs × {n_big:,} samples at 100 Hz',
            "measured": big_s,
            "unit": "s",
            "reference": f"peak RSS {rss_after:.0f} MB (before the data: {rss_before:.0f} MB); "
            + (
                f"serves {fitted.choice_['x']}"
                if fitted.sigma_["x"] is None
                else f"σ = {fitted.sigma_['x']:.3g} s"
            ),
            "target": "≤ 30 s, peak memory ≤ 2 GB",
            "ok": bool(big_s <= 30.0 and rss_after <= 2048),
        }
    )
    return out


if __name__ == "__main__":
    from bench.run import format_rows

    print(format_rows(rows(quick="--quick" in sys.argv)))
