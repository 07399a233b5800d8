"""Benchmark of models.wavelet.wp_denoise (offline run and streaming windows).

Each row times the vectorised implementation and, beside it, a naive reference built on a
``pywt.WaveletPacket`` object tree (one Python object and one transform call per node),
measured in the same run. Run ``python bench/bench_wavelet.py [--quick]`` for a table.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable

import numpy as np
import pywt

from models.wavelet import best_basis, bm_threshold, noise_sigma, wp_denoise

WAVELET = "sym6"
LEVEL = 6


def _signal(n: int, seed: int = 0) -> np.ndarray:
    """Drift-like test signal in mg: warm-up exponential plus white noise (docs/method.md §10)."""
    t = np.arange(n, dtype=float)
    rng = np.random.default_rng(seed)
    return -3.0 + 6.0 * (1.0 - np.exp(-t / 250.0)) + rng.normal(0.0, 1.5, n)


def _naive_denoise(x: np.ndarray, threshold_value: float | None = None) -> np.ndarray:
    """The denoiser written on pywt.WaveletPacket nodes (soft, BM, Shannon best basis)."""
    wp = pywt.WaveletPacket(x, WAVELET, mode="symmetric", maxlevel=LEVEL)
    nodes = {"": x}
    for depth in range(1, LEVEL + 1):
        nodes.update({node.path: node.data for node in wp.get_level(depth, order="natural")})
    leaves = best_basis(nodes, LEVEL)
    if threshold_value is None:
        details = np.concatenate([nodes[p] for p in leaves[1:]])
        n = sum(nodes[p].size for p in leaves)
        threshold_value = bm_threshold(details, noise_sigma(nodes["d"]), 2.0, n=n)
    rebuilt = pywt.WaveletPacket(x, WAVELET, mode="symmetric", maxlevel=LEVEL)
    for path in leaves:
        data = rebuilt[path].data
        if path != leaves[0]:
            data = np.sign(data) * np.maximum(np.abs(data) - threshold_value, 0.0)
        rebuilt[path].data = data
    return rebuilt.reconstruct(update=False)[: x.size]


def _best_time(func: Callable[[], object], number: int, repeat: int) -> float:
    """Best over ``repeat`` runs of the mean time of ``number`` calls, in seconds."""
    best = float("inf")
    for _ in range(repeat):
        start = time.perf_counter()
        for _ in range(number):
            func()
        best = min(best, (time.perf_counter() - start) / number)
    return best


def rows(quick: bool = False) -> list[dict]:
    """Benchmark rows: keys benchmark, measured, unit, reference, target, ok."""
    out = []

    n_offline = 1_000_000
    x = _signal(n_offline)
    fast = wp_denoise(x)  # also warms up caches
    repeat = 1 if quick else 3
    measured = _best_time(lambda: wp_denoise(x), 1, repeat)
    start = time.perf_counter()
    reference = _naive_denoise(x)
    naive = time.perf_counter() - start
    # The two paths must agree, or the comparison is meaningless.
    if not np.allclose(fast.signal, reference, rtol=0, atol=1e-9):
        raise RuntimeError("fast and pywt.WaveletPacket denoising disagree")
    out.append(
        {
            "benchmark": "offline denoise, 1 M samples, level 6, defaults",
            "measured": measured,
            "unit": "s",
            "reference": f"pywt.WaveletPacket path: {naive:.2f} s",
            "target": "≤ 0.5 s",
            "ok": measured <= 0.5,
        }
    )

    frozen = wp_denoise(_signal(8192, seed=1)).threshold  # threshold frozen at "training"
    number, repeat = (200, 3) if quick else (1000, 7)
    for n_window in (1900, 1024):
        window = _signal(n_window, seed=2)
        measured = _best_time(
            lambda w=window: wp_denoise(w, threshold_value=frozen), number, repeat
        )
        naive = _best_time(
            lambda w=window: _naive_denoise(w, threshold_value=frozen), number // 10, repeat
        )
        out.append(
            {
                "benchmark": f"window {n_window} samples, frozen threshold",
                "measured": measured * 1e3,
                "unit": "ms",
                "reference": f"pywt.WaveletPacket path: {naive * 1e3:.2f} ms",
                "target": "≤ 0.4 ms (goal; < 1 ms required)",
                "ok": measured * 1e3 < 1.0,
            }
        )
    return out


def _table(results: list[dict]) -> str:
    header = ("benchmark", "measured", "reference", "target", "ok")
    lines = [
        (
            r["benchmark"],
            f"{r['measured']:.4g} {r['unit']}",
            r["reference"],
            r["target"],
            "yes" if r["ok"] else "NO",
        )
        for r in results
    ]
    widths = [max(len(row[i]) for row in [header, *lines]) for i in range(len(header))]
    fmt = " | ".join(f"{{:{w}}}" for w in widths)
    return "\n".join(
        [fmt.format(*header), "-+-".join("-" * w for w in widths)]
        + [fmt.format(*row) for row in lines]
    )


if __name__ == "__main__":
    sys.stdout.write(_table(rows(quick="--quick" in sys.argv[1:])) + "\n")
