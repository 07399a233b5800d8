"""Tests of models.held_out: LatticeCV's exact held-out sums far from the training groups,
against the plain GRNN trained on each fold."""

from __future__ import annotations

import numpy as np
import pytest

from models.grnn import GRNN, LatticeCV
from models.held_out import HeldOutSums


def _plain_folds(x, y, folds, sigma, excluded=(), shifts=None):
    """Each fold's RMS from the plain GRNN trained on the other folds but `excluded`."""
    target = y if shifts is None else y - np.asarray(shifts)[folds]
    out = np.full(int(folds.max()) + 1, np.nan)
    for f in np.unique(folds):
        if f in excluded:
            continue
        test, train = folds == f, (folds != f) & ~np.isin(folds, excluded)
        m = GRNN(sigma=sigma, clustered=False).fit(x[train], target[train])
        out[f] = np.sqrt(np.mean((m.predict(x[test]) - target[test]) ** 2))
    return out


@pytest.fixture
def spy(monkeypatch):
    """How many held-out cells the exact sums predicted."""
    seen = []
    original = HeldOutSums.predict

    def predict(self, sigma, target, rows, *args, **kwargs):
        seen.append(len(rows))
        return original(self, sigma, target, rows, *args, **kwargs)

    monkeypatch.setattr(HeldOutSums, "predict", predict)
    return seen


@pytest.mark.parametrize(
    ("sigma", "exact_share"), [(0.7, 0.5), (4.0, 0.5), (30.0, 0.5), (120.0, 0)]
)
def test_blocked_single_run_matches_the_plain_grnn(sigma, exact_share, spy):
    # One 1 Hz run in 5 contiguous blocks: a held-out block lies several σ from the
    # others, where the FFT sums cannot be trusted, and with a nested level left out the
    # gap is two blocks wide.
    rng = np.random.default_rng(5)
    n = 1500
    x = np.arange(n, dtype=np.float64)[:, None]
    y = 4.0 * np.sin(x[:, 0] / 90.0) + rng.normal(0.0, 1.0, n)
    blocks = (np.arange(n) * 5) // n
    cv = LatticeCV(x, y, blocks, 5, steps=[1.0])
    shifts = np.array([0.3, -1.0, 2.0, 0.0, 1.5])
    for excluded in ((), (1,), (2,), (0, 4)):
        for sh in (None, shifts):
            np.testing.assert_allclose(
                cv.fold_errors(sigma, excluded, sh),
                _plain_folds(x, y, blocks, sigma, excluded, sh),
                rtol=1e-9,
                atol=1e-12,
            )
    m = GRNN(sigma=sigma, clustered=False).fit(x[blocks >= 3], y[blocks >= 3])
    np.testing.assert_allclose(
        cv.predict_group(sigma, 1, excluded=(0, 2)), m.predict(x[blocks == 1]), atol=1e-9
    )
    assert sum(spy) >= exact_share * n  # for narrow σ, most held-out cells summed exactly


@pytest.mark.parametrize("sigma", [(2.0, 0.6), (25.0, 1.5), (40.0, 8.0)])
def test_blocked_single_run_in_two_features_matches_the_plain_grnn(sigma, spy):
    # (t, temperature) of one run in 5 blocks on an exact lattice (1 s, 0.25 °C): the
    # lines of cells across the time axis are summed along it and combined across.
    rng = np.random.default_rng(6)
    n = 900
    t = np.arange(n, dtype=np.float64)
    temp = np.round((12.0 + 6.0 * np.sin(t / 70.0) + rng.normal(0.0, 0.3, n)) * 4.0) / 4.0
    x = np.column_stack([t, temp])
    y = 0.3 * (temp - 12.0) + 0.002 * t + rng.normal(0.0, 0.2, n)
    blocks = (np.arange(n) * 5) // n
    sig = np.asarray(sigma)
    for order in ([0, 1], [1, 0]):  # the longer axis first, then second
        cv = LatticeCV(x[:, order], y, blocks, 5, steps=np.array([1.0, 0.25])[order])
        for excluded in ((), (2,)):
            np.testing.assert_allclose(
                cv.fold_errors(sig[order], excluded),
                _plain_folds(x / sig, y, blocks, 1.0, excluded),
                rtol=1e-8,
                atol=1e-10,
            )
    assert sum(spy) > 0


def test_a_longer_run_and_a_far_group_match_the_plain_grnn(spy):
    # Runs of different lengths (the held-out one outlasts the others) and one group far
    # from the rest, in two features: the cells past the others' end are exact too.
    rng = np.random.default_rng(7)
    parts = [np.arange(0, 300), np.arange(0, 120), np.arange(0, 140), np.arange(700, 760)]
    t = np.concatenate(parts).astype(float)
    g = np.concatenate([np.full(p.size, i) for i, p in enumerate(parts)])
    temp = np.round(rng.uniform(10.0, 14.0, t.size) * 2.0) / 2.0
    x = np.column_stack([t, temp])
    y = np.sin(t / 40.0) + 0.2 * temp + rng.normal(0.0, 0.1, t.size)
    cv = LatticeCV(x, y, g, 4, steps=[1.0, 0.5])
    for sigma in ([3.0, 0.8], [20.0, 3.0]):
        sig = np.asarray(sigma)
        np.testing.assert_allclose(
            cv.fold_errors(sig, excluded=(1,)),
            _plain_folds(x / sig, y, g, 1.0, excluded=(1,)),
            rtol=1e-8,
            atol=1e-10,
        )
    assert sum(spy) > 0
