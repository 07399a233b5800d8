"""Benchmarks of models.grnn: compensation speed, fast-predictor throughput, σ search.

``rows(quick)`` returns one dict per benchmark with keys benchmark, measured, unit,
reference, target, ok.  Run as a script to print a table.
"""

from __future__ import annotations

import time
import tracemalloc
import warnings

import numpy as np

from bench.timing import best_of_s
from models.grnn import GRNN

PAPER_S_PER_SAMPLE = 6.7e-5  # the paper's compensation time per sample (anchor only)


def _runs(n_groups: int, n: int, rate_hz: float, seed: int, jitter: float = 0.0):
    """Groups sharing one warm-up curve plus noise, on (optionally jittered) time grids."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / rate_hz
    xs, ys, gs = [], [], []
    for g in range(n_groups):
        tg = t + rng.uniform(-jitter, jitter, n) if jitter else t.copy()
        xs.append(np.clip(tg, 0.0, None))
        ys.append(6.0 * (1.0 - np.exp(-xs[-1] / 250.0)) + rng.normal(0.0, 1.5, n))
        gs.append(np.full(n, g))
    return np.concatenate(xs)[:, None], np.concatenate(ys), np.concatenate(gs)


def rows(quick: bool = False) -> list[dict]:
    """Run the benchmarks; ``quick`` shrinks the large σ-search case to 6 × 100 k."""
    out: list[dict] = []

    # 1. compensation of an 8 × 1024-pattern model vs statsmodels KernelReg
    x, y, _ = _runs(8, 1024, 1.0, seed=1)
    model = GRNN(sigma=60.0).fit(x, y)
    fast = model.make_fast_predictor()
    rng = np.random.default_rng(2)
    q = rng.uniform(0.0, 1023.0, 1_000_000)
    n_kr = 500 if quick else 2000
    t_fast = best_of_s(lambda: fast(q)) / q.shape[0]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        from statsmodels.nonparametric.kernel_regression import KernelReg

        kr = KernelReg(endog=y, exog=x[:, 0], var_type="c", reg_type="lc", bw=[60.0])
        start = time.perf_counter()
        kr_pred = kr.fit(q[:n_kr])[0]
        t_kr = (time.perf_counter() - start) / n_kr
    ratio = t_kr / t_fast
    out.append(
        {
            "benchmark": "compensation 8x1024 patterns, s/sample (fast predictor)",
            "measured": t_fast,
            "unit": "s/sample",
            "reference": (
                f"statsmodels KernelReg lc {t_kr:.3g} s/sample on {n_kr} queries "
                f"(ratio {ratio:.0f}x); paper 6.7e-5 s/sample"
            ),
            "target": "KernelReg / fast >= 1000x",
            "ok": bool(ratio >= 1000.0),
        }
    )
    exact = model.predict(q[:100_000, None])
    diff = float(np.abs(fast(q[:100_000]) - exact).max())
    diff_kr = float(np.abs(exact[:n_kr] - kr_pred).max())
    out.append(
        {
            "benchmark": "compensation 8x1024, max |fast - exact predict|",
            "measured": diff,
            "unit": "mg",
            "reference": f"exact predict vs KernelReg: {diff_kr:.2g} mg on {n_kr} queries",
            "target": "<= 1e-6 mg",
            "ok": bool(diff <= 1e-6 and diff_kr <= 1e-9),
        }
    )

    # 2. throughput on a 1 M-sample batch
    t_batch = best_of_s(lambda: fast(q))
    out.append(
        {
            "benchmark": "fast predictor throughput, 1 M-sample batch",
            "measured": q.shape[0] / t_batch / 1e6,
            "unit": "M samples/s",
            "reference": f"exact windowed predict {100_000 / best_of_s(lambda: model.predict(q[:100_000, None]), 1) / 1e6:.2f} M samples/s",  # noqa: E501
            "target": ">= 10 M samples/s",
            "ok": bool(q.shape[0] / t_batch >= 10e6),
        }
    )

    # 3. σ search: 9 × 1024 at 1 Hz, and 6 × 1 M at 100 Hz (jittered)
    x9, y9, g9 = _runs(9, 1024, 1.0, seed=3)
    holder: dict[str, GRNN] = {}
    t9 = best_of_s(lambda: holder.__setitem__("m", GRNN().fit(x9, y9, groups=g9)))
    m9 = holder["m"]
    out.append(
        {
            "benchmark": "fit(sigma='auto') 9 x 1024 @ 1 Hz",
            "measured": t9,
            "unit": "s",
            "reference": f"sigma_={m9.sigma_:.3g} s, {m9.cv_sigmas_.shape[0]} CV evaluations",
            "target": "< 0.3 s (spec: well under 1 s)",
            "ok": bool(t9 < 0.3),
        }
    )
    n_big = 100_000 if quick else 1_000_000
    xb, yb, gb = _runs(6, n_big, 100.0, seed=4, jitter=0.002)
    tracemalloc.start()
    start = time.perf_counter()
    mb = GRNN().fit(xb, yb, groups=gb)
    t_big = time.perf_counter() - start
    peak = tracemalloc.get_traced_memory()[1] / 2**30
    tracemalloc.stop()
    out.append(
        {
            "benchmark": f"fit(sigma='auto') 6 x {n_big} @ 100 Hz (jittered)",
            "measured": t_big,
            "unit": "s",
            "reference": (
                f"tracemalloc peak {peak:.3f} GiB (inputs excluded); sigma_={mb.sigma_:.3g} s, "
                f"{mb.centres_.shape[0]} centres, h={mb.grid_step_[0]:.3g} s"
            ),
            "target": "<= 10 s and peak <= 2 GiB",
            "ok": bool(t_big <= 10.0 and peak <= 2.0),
        }
    )
    return out


if __name__ == "__main__":
    import sys

    table = rows(quick="--quick" in sys.argv)
    width = max(len(r["benchmark"]) for r in table)
    for r in table:
        flag = "ok  " if r["ok"] else "FAIL"
        print(f"{flag} {r['benchmark']:<{width}}  {r['measured']:<12.4g} {r['unit']:<12}")
        print(f"     {'':<{width}}  target: {r['target']}; reference: {r['reference']}")
