"""Tests of models.kernels.lattice_sums: the exact scaled sums far from the centres."""

from __future__ import annotations

import numpy as np
import pytest

import models.kernels as kernels
from models.kernels import lattice_sums


def _log_sums(q, c, a, b, width):
    """log Σ b·k and Σ a·k / Σ b·k by the plain sum over every centre (log-sum-exp)."""
    e = -0.5 * ((q[:, None] - c[None, :]) / width) ** 2
    top = e.max(axis=1, keepdims=True)
    k = np.exp(e - top)
    den = (k * b).sum(axis=1)
    return np.log(den) + top[:, 0], (k * a).sum(axis=1) / den


def _lattice(rng, n_blocks: int, sparse: bool):
    """Integer centres in blocks with gaps between them (some blocks with holes)."""
    cells, start = [], 0
    for _ in range(n_blocks):
        start += int(rng.integers(0, 3000))
        length = int(rng.integers(1, 900))
        block = np.arange(start, start + length)
        if sparse:
            block = block[rng.random(length) < 0.4]
        cells.append(block)
        start += length
    return np.unique(np.concatenate(cells))


@pytest.mark.parametrize("seed", range(6))
def test_lattice_sums_match_the_plain_sum(seed):
    rng = np.random.default_rng(seed)
    for _ in range(25):
        c = _lattice(rng, int(rng.integers(1, 5)), sparse=bool(rng.random() < 0.3))
        if c.size == 0:
            continue
        b = rng.integers(1, 20, c.size).astype(float)
        a = b * (rng.normal(0.0, 3.0, c.size) + 5.0 * np.sin(c / 50.0))
        q = rng.integers(c.min() - 4000, c.max() + 4000, 400)
        width = float(np.exp(rng.uniform(np.log(0.3), np.log(6000.0))))
        num, den, log_scale = lattice_sums(q, c, a, b, width)
        log_den, y = _log_sums(q.astype(float), c.astype(float), a, b, width)
        np.testing.assert_allclose(num / den, y, rtol=0, atol=1e-9)
        np.testing.assert_allclose(np.log(den) + log_scale, log_den, rtol=0, atol=1e-9)
        # the scale is the nearest centre's weight: the denominator is at least its count
        assert np.all(den >= b.min() * (1 - 1e-12))


def test_far_gaps_take_the_fft_bands(monkeypatch):
    # A block held out between two others, σ = 300 cells: all but the few cells next to
    # the data are summed by the tilted FFT bands, and still match the plain sum.
    c = np.concatenate([np.arange(0, 13_000), np.arange(26_000, 39_000)])
    rng = np.random.default_rng(3)
    b = rng.integers(1, 4, c.size).astype(float)
    a = b * rng.normal(0.0, 2.0, c.size)
    q = np.arange(13_000, 26_000)
    direct = []
    original = kernels._window_sums
    monkeypatch.setattr(
        kernels,
        "_window_sums",
        lambda c, a, b, w, near, *rest: (
            direct.append(near.size) or original(c, a, b, w, near, *rest)
        ),
    )
    num, den, log_scale = lattice_sums(q, c, a, b, 300.0)
    assert sum(direct) < 0.01 * q.size
    some = slice(None, None, 7)
    log_den, y = _log_sums(q[some].astype(float), c.astype(float), a, b, 300.0)
    np.testing.assert_allclose((num / den)[some], y, rtol=0, atol=1e-9)
    np.testing.assert_allclose((np.log(den) + log_scale)[some], log_den, rtol=0, atol=1e-9)


def test_lattice_sums_of_no_query():
    num, den, scale = lattice_sums(np.array([], dtype=int), np.arange(3), np.ones(3), np.ones(3), 1)
    assert num.shape == den.shape == scale.shape == (0,)
