"""A single run's folds (models.folds.interleaved_folds) and the fold errors taken over their
scored samples only, in the lattice's sums as in a direct GRNN (models.grnn.LatticeCV)."""

from __future__ import annotations

import numpy as np
import pytest

from models.folds import BLOCKS_PER_FOLD, interleaved_folds
from models.grnn import GRNN, LatticeCV


@pytest.mark.parametrize("n, min_buffer_s", [(8640, 0.0), (6400, 0.0), (1000, 60.0), (40, 0.0)])
def test_every_scored_sample_is_a_buffer_away_from_what_the_other_folds_train_on(n, min_buffer_s):
    t = np.arange(n) * 10.0
    folds, scored, buffer_s = interleaved_folds(t, 5, min_buffer_s)
    assert len(folds) == 5
    every = np.sort(np.concatenate(folds))
    np.testing.assert_array_equal(every, np.arange(n))  # each sample in one fold
    assert buffer_s >= min_buffer_s
    for k, (rows, core) in enumerate(zip(folds, scored, strict=True)):
        assert core.any()
        others = np.concatenate([f for j, f in enumerate(folds) if j != k])
        gap = np.min(np.abs(t[rows][core][:, None] - t[others][None, :]), axis=1)
        assert np.all(gap >= buffer_s)  # no scored sample within the buffer of training
        if n >= 8 * 5 * 2:  # blocks dealt round-robin: a fold spans the run, not a stretch
            assert t[rows].max() - t[rows].min() > 0.5 * t[-1]
    if n >= 8 * 5 * BLOCKS_PER_FOLD and min_buffer_s == 0.0:
        # BLOCKS_PER_FOLD blocks a fold, the middle half of each scored
        assert buffer_s == pytest.approx(t[-1] / (5 * BLOCKS_PER_FOLD) / 4)
        assert sum(c.sum() for c in scored) == pytest.approx(n / 2, rel=0.05)


def test_lattice_fold_errors_over_scored_samples_equal_a_direct_grnn():
    """The lattice's fold error of a group over its scored samples is the RMS, over those
    samples, of a GRNN fitted on the other groups (every sample of theirs training)."""
    rng = np.random.default_rng(3)
    n = 600
    t = np.arange(n, dtype=np.float64)
    y = np.sin(t / 90.0) + 0.2 * rng.standard_normal(n)
    folds, scored, _ = interleaved_folds(t, 5)
    groups = np.empty(n, dtype=np.int64)
    mask = np.empty(n, dtype=bool)
    for g, (rows, core) in enumerate(zip(folds, scored, strict=True)):
        groups[rows], mask[rows] = g, core
    sigma = 12.0
    cv = LatticeCV(t[:, None], y, groups, 5, np.array([1.0]), scored=mask)
    errors = cv.fold_errors(np.array([sigma]))
    for g in range(5):
        train, held = groups != g, (groups == g) & mask
        model = GRNN(sigma=sigma).fit(t[train, None], y[train])
        direct = np.sqrt(np.mean((y[held] - model.predict(t[held, None])) ** 2))
        assert errors[g] == pytest.approx(direct, rel=1e-6)
    # every sample scored: the plain fold errors
    plain = LatticeCV(t[:, None], y, groups, 5, np.array([1.0])).fold_errors(np.array([sigma]))
    everything = LatticeCV(t[:, None], y, groups, 5, np.array([1.0]), scored=np.ones(n, bool))
    np.testing.assert_allclose(everything.fold_errors(np.array([sigma])), plain, rtol=1e-12)
    assert not np.allclose(errors, plain)
