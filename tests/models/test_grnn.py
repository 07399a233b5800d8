"""Tests of models.grnn (docs/method.md §6)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from sklearn.utils.estimator_checks import parametrize_with_checks

from models.fast_predictor import SMALL_CALL as _SMALL_CALL
from models.fast_predictor import FastPredictor
from models.grnn import GRNN, LatticeCV, choose_sigma

with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    from statsmodels.nonparametric.kernel_regression import KernelReg


def _warmup(t: np.ndarray) -> np.ndarray:
    return 6.0 * (1.0 - np.exp(-t / 250.0))


def _runs(n_groups: int, n: int, seed: int, offsets: bool = False, shapes: bool = False):
    """Groups of 1 Hz runs on t = 0 … n−1, sharing one curve (plus options)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n, dtype=np.float64)
    xs, ys, gs = [], [], []
    for g in range(n_groups):
        curve = _warmup(t)
        if offsets:  # a per-run offset and no shared shape
            curve = np.full(n, rng.normal(0.0, 4.0))
        if shapes:
            curve = rng.normal(0.0, 4.0) * np.sin(2 * np.pi * t / rng.uniform(300, 3000) + g)
            curve += rng.normal(0.0, 3.0) * (t / n)
        xs.append(t)
        ys.append(curve + rng.normal(0.0, 1.5, n))
        gs.append(np.full(n, g))
    return np.concatenate(xs)[:, None], np.concatenate(ys), np.concatenate(gs)


def _kernelreg(x: np.ndarray, y: np.ndarray, q: np.ndarray, bw: list[float]) -> np.ndarray:
    var_type = "c" * x.shape[1]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        kr = KernelReg(endog=y, exog=x, var_type=var_type, reg_type="lc", bw=bw)
        return kr.fit(q)[0]


# ------------------------------------------------------------------- exact form


@pytest.mark.parametrize("clustered", [False, "auto"])
def test_matches_statsmodels_1d(clustered):
    rng = np.random.default_rng(0)
    x = np.sort(rng.uniform(0.0, 100.0, 300))
    y = np.sin(x / 9.0) + rng.normal(0.0, 0.2, x.size)
    q = np.concatenate([np.linspace(-30.0, 130.0, 200), x[::7]])
    model = GRNN(sigma=2.5, clustered=clustered).fit(x[:, None], y)
    assert model.exact_ and model.grid_step_ is None  # irregular small data: plain form
    np.testing.assert_allclose(
        model.predict(q[:, None]), _kernelreg(x[:, None], y, q[:, None], [2.5]), atol=1e-9
    )


def test_matches_statsmodels_2d():
    rng = np.random.default_rng(1)
    x = rng.uniform(0.0, 10.0, (250, 2))
    y = np.cos(x[:, 0]) + 0.3 * x[:, 1] + rng.normal(0.0, 0.1, 250)
    q = rng.uniform(-3.0, 13.0, (150, 2))
    model = GRNN(sigma=1.3, clustered=False).fit(x, y)
    np.testing.assert_allclose(model.predict(q), _kernelreg(x, y, q, [1.3, 1.3]), atol=1e-9)


def test_feature_scales_equal_scaled_bandwidth():
    rng = np.random.default_rng(2)
    x = np.column_stack([rng.uniform(0, 600, 200), rng.uniform(20, 30, 200)])
    y = rng.normal(size=200)
    q = np.column_stack([rng.uniform(0, 600, 50), rng.uniform(20, 30, 50)])
    model = GRNN(sigma=2.0, feature_scales=[60.0, 0.5], clustered=False).fit(x, y)
    np.testing.assert_allclose(model.scales_, [60.0, 0.5])
    np.testing.assert_allclose(model.predict(q), _kernelreg(x, y, q, [120.0, 1.0]), atol=1e-9)


# --------------------------------------------------------------- clustered form


def test_clustered_exact_when_inputs_repeat_on_grid():
    x, y, _ = _runs(4, 300, seed=3)
    clustered = GRNN(sigma=7.0, clustered="auto").fit(x, y)
    plain = GRNN(sigma=7.0, clustered=False).fit(x, y)
    assert clustered.exact_ and clustered.grid_step_ is not None
    assert clustered.centres_.shape == (300, 1)
    np.testing.assert_array_equal(clustered.B_, np.full(300, 4.0))
    q = np.linspace(-50.0, 350.0, 401)[:, None]
    np.testing.assert_allclose(clustered.predict(q), plain.predict(q), atol=1e-12)


def _cluster_bound(x: np.ndarray, q: np.ndarray, y: np.ndarray, h: float, sigma: float) -> float:
    """R_y · tanh(δ(2D + δ) / 4σ²), δ = h/2, D = max distance query↔pattern (1-D)."""
    delta = h / 2.0
    dist = max(q.max() - x.min(), x.max() - q.min())
    return float(np.ptp(y) * np.tanh(delta * (2 * dist + delta) / (4 * sigma**2)))


def test_clustered_error_within_bound_and_shrinks_with_h():
    rng = np.random.default_rng(4)
    x = np.sort(rng.uniform(0.0, 200.0, 800))  # irregular: never on a grid
    y = _warmup(x * 5) + np.sin(x / 3.0) + rng.normal(0.0, 0.5, x.size)
    q = np.linspace(0.0, 200.0, 1001)
    sigma = 4.0
    exact = GRNN(sigma=sigma, clustered=False).fit(x[:, None], y).predict(q[:, None])
    errors, bounds = [], []
    for h in (2.0, 1.0, 0.5, 0.25, 0.125):
        model = GRNN(sigma=sigma, clustered=True, grid_step=h).fit(x[:, None], y)
        assert not model.exact_
        np.testing.assert_allclose(model.grid_step_, [h])
        # Grid aligned at the minimum: centres at min + k·h.
        k = (model.centres_[:, 0] - x.min()) / h
        np.testing.assert_allclose(k, np.rint(k), atol=1e-9)
        err = float(np.abs(model.predict(q[:, None]) - exact).max())
        bound = _cluster_bound(x, q, y, h, sigma)
        assert err <= bound
        errors.append(err)
        bounds.append(bound)
    assert all(b1 < b0 for b0, b1 in zip(bounds, bounds[1:], strict=False))
    assert all(e1 < e0 for e0, e1 in zip(errors, errors[1:], strict=False))
    assert errors[-1] < errors[0] / 8  # roughly linear in h


def test_auto_clusters_large_irregular_input():
    rng = np.random.default_rng(5)
    x = np.sort(rng.uniform(0.0, 1000.0, 5000))
    y = np.sin(x / 50.0)
    model = GRNN(sigma=20.0).fit(x[:, None], y)
    assert model.grid_step_ is not None and not model.exact_
    assert model.centres_.shape[0] < 5000
    assert np.all(np.isfinite(model.predict(np.array([[-1e9], [500.0], [1e9]]))))


# ---------------------------------------------------------------- shifted exponents


def test_far_queries_give_nearest_pattern_value():
    x = np.array([0.0, 1.0, 2.0, 3.0, 10.0])
    y = np.array([5.0, -1.0, 2.0, 7.0, 3.5])
    sigma = 0.5
    model = GRNN(sigma=sigma, clustered=False).fit(x[:, None], y)
    far = np.array([[-1e6 * sigma], [1e6 * sigma], [x.max() + 1e6 * sigma]])
    out = model.predict(far)
    assert np.all(np.isfinite(out))
    np.testing.assert_allclose(out, [5.0, 3.5, 3.5])
    # Clustered: the nearest centre's mean.
    xg, yg, _ = _runs(3, 50, seed=6)
    cl = GRNN(sigma=0.3).fit(xg, yg)
    assert cl.exact_
    left = yg[xg[:, 0] == 0.0].mean()
    right = yg[xg[:, 0] == 49.0].mean()
    np.testing.assert_allclose(cl.predict(np.array([[-1e6 * 0.3], [1e6 * 0.3]])), [left, right])
    # 2-D, dense path
    x2 = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    m2 = GRNN(sigma=0.1, clustered=False).fit(x2, np.array([1.0, 2.0, 3.0]))
    np.testing.assert_allclose(m2.predict(np.array([[1e5, 0.0], [0.0, 1e5]])), [2.0, 3.0])


def test_extrapolating_flags_beyond_range_plus_sigma():
    x, y, _ = _runs(2, 100, seed=7)
    model = GRNN(sigma=5.0).fit(x, y)
    q = np.array([[-6.0], [-4.0], [50.0], [103.0], [105.0]])
    np.testing.assert_array_equal(model.extrapolating(q), [True, False, False, False, True])


# ----------------------------------------------------------------- σ selection


def test_auto_sigma_on_shared_curve():
    x, y, g = _runs(9, 1024, seed=8)
    model = GRNN().fit(x, y, groups=g)
    assert model.cv_scheme_ == "leave-one-group-out"
    s, e, folds = model.cv_sigmas_, model.cv_errors_, model.cv_fold_errors_
    assert np.all(np.diff(s) > 0) and s.shape == e.shape and s.shape[0] >= 32
    assert folds.shape == (s.shape[0], 9)
    i = int(np.argmin(e))
    assert 0 < i < s.shape[0] - 1  # an interior minimum: not the flat model
    # the one-standard-error rule: the largest σ within one SE of the minimum
    se = np.std(folds[i], ddof=1) / 3.0
    chosen = int(np.flatnonzero(s == model.sigma_)[0])
    assert chosen >= i and e[chosen] <= e[i] + se
    assert np.all(e[chosen + 1 :] > e[i] + se)
    t = np.arange(1024.0)
    rms = np.sqrt(np.mean((model.predict(t[:, None]) - _warmup(t)) ** 2))
    assert rms < 0.3  # noise σ is 1.5 mg
    assert 2.0 <= model.sigma_ <= 1024.0
    # the plain minimum is still available
    assert GRNN(sigma_rule="min").fit(x, y, groups=g).sigma_ == s[i]


def test_choose_sigma_rule():
    grid = np.array([[1.0], [2.0], [4.0], [8.0]])
    folds = np.array([[3.0, 3.2], [1.0, 1.4], [1.1, 1.5], [2.0, 2.0]])
    # minimum at σ = 2 (mean 1.2, SE 0.2): σ = 4 (mean 1.3) is within reach, 8 is not
    assert choose_sigma(grid, folds, "min") == 1
    assert choose_sigma(grid, folds) == 2
    # NaN folds are not scored
    folds_nan = np.array([[3.0, np.nan], [1.0, np.nan], [1.1, np.nan], [2.0, np.nan]])
    assert choose_sigma(grid, folds_nan) == 1  # one fold: no standard error
    # several features: the largest geometric mean among those within reach
    grid2 = np.array([[1.0, 100.0], [10.0, 1.0], [10.0, 50.0]])
    folds2 = np.array([[1.0, 1.0], [1.0, 1.0], [5.0, 5.0]])
    assert choose_sigma(grid2, folds2) == 0


@pytest.mark.parametrize("kind", ["offsets", "shapes"])
def test_auto_sigma_flat_when_curves_do_not_repeat(kind):
    x, y, g = _runs(8, 1024, seed=9, offsets=kind == "offsets", shapes=kind == "shapes")
    model = GRNN().fit(x, y, groups=g)
    assert model.sigma_ > 1024.0  # beyond the span: a (nearly) flat model
    assert model.cv_sigmas_[-1] >= 100 * 1023.0
    pred = model.predict(np.arange(1024.0)[:, None])
    assert np.ptp(pred) < 1.0


def test_single_group_uses_blocked_folds():
    x, y, _ = _runs(1, 600, seed=10)
    for groups in (None, np.zeros(600)):
        model = GRNN(n_blocks=4).fit(x, y, groups=groups)
        assert model.cv_scheme_ == "blocked-k"
        assert np.isfinite(model.sigma_) and model.sigma_ > 0
    fixed = GRNN(sigma=3.0).fit(x, y)
    assert fixed.cv_scheme_ == "none"
    assert fixed.cv_sigmas_.shape == (0,) and fixed.cv_errors_.shape == (0,)


def _brute_force_folds(x, y, folds, sigma, excluded=(), shifts=None):
    """Each fold's RMS, trained on the other folds but `excluded`, by the plain GRNN."""
    target = y.copy()
    if shifts is not None:
        target -= np.asarray(shifts)[folds]
    out = np.full(int(folds.max()) + 1, np.nan)
    for f in np.unique(folds):
        if f in excluded:
            continue
        test = folds == f
        train = ~test & ~np.isin(folds, excluded)
        m = GRNN(sigma=sigma, clustered=False).fit(x[train], target[train])
        out[f] = np.sqrt(np.mean((m.predict(x[test]) - target[test]) ** 2))
    return out


def _brute_force_cv(x, y, folds, sigmas):
    return np.array([np.nanmean(_brute_force_folds(x, y, folds, s)) for s in sigmas])


def test_logo_fft_matches_brute_force():
    rng = np.random.default_rng(11)
    parts = [np.arange(0, 120), np.arange(30, 200), np.arange(0, 200, 2), np.arange(600, 640)]
    x = np.concatenate(parts).astype(float)[:, None]  # last group far away: FFT fallback
    g = np.concatenate([np.full(p.size, i) for i, p in enumerate(parts)])
    y = np.sin(x[:, 0] / 15.0) + 0.5 * g + rng.normal(0.0, 0.3, x.shape[0])
    sigmas = [0.2, 0.7, 2.0, 6.0, 20.0, 80.0, 1e4]
    model = GRNN(sigma_grid=sigmas).fit(x, y, groups=g)
    assert model.cv_scheme_ == "leave-one-group-out"
    np.testing.assert_allclose(model.cv_sigmas_, sigmas)
    np.testing.assert_allclose(
        model.cv_errors_, _brute_force_cv(x, y, g, sigmas), rtol=1e-9, atol=1e-12
    )


def test_blocked_cv_matches_brute_force():
    rng = np.random.default_rng(12)
    x = np.arange(250.0)[:, None]
    y = np.sin(x[:, 0] / 20.0) + rng.normal(0.0, 0.2, 250)
    sigmas = [0.5, 3.0, 30.0]
    model = GRNN(sigma_grid=sigmas, n_blocks=5).fit(x, y)
    blocks = (np.arange(250) * 5) // 250
    np.testing.assert_allclose(
        model.cv_errors_, _brute_force_cv(x, y, blocks, sigmas), rtol=1e-9, atol=1e-12
    )


@pytest.mark.parametrize("sigma", [0.7, 6.0, 1e4])
def test_lattice_cv_subsets_and_shifts_match_brute_force(sigma):
    # Any training subset (groups left out) and per-group target shifts (anchoring) from
    # the same per-group convolutions: what nested cross-validation needs.
    rng = np.random.default_rng(21)
    parts = [np.arange(0, 150), np.arange(20, 180), np.arange(0, 160, 2), np.arange(10, 90)]
    x = np.concatenate(parts).astype(float)[:, None]
    g = np.concatenate([np.full(p.size, i) for i, p in enumerate(parts)])
    y = np.sin(x[:, 0] / 15.0) + 2.0 * g + rng.normal(0.0, 0.3, x.shape[0])
    cv = LatticeCV(x, y, g, 4, steps=[1.0])
    shifts = np.array([0.1, 2.0, 4.2, 5.9])
    for excluded in ((), (1,), (0, 3)):
        for sh in (None, shifts):
            np.testing.assert_allclose(
                cv.fold_errors(sigma, excluded, sh),
                _brute_force_folds(x, y, g, sigma, excluded, sh),
                rtol=1e-9,
                atol=1e-12,
            )
    # the held-out predictions themselves, sample by sample
    m = GRNN(sigma=sigma, clustered=False).fit(x[g >= 2], (y - shifts[g])[g >= 2])
    np.testing.assert_allclose(
        cv.predict_group(sigma, 1, excluded=(0,), shifts=shifts),
        m.predict(x[g == 1]),
        rtol=1e-9,
        atol=1e-12,
    )


def test_per_feature_sigma_finds_the_feature_that_matters():
    # y depends on the second feature only: its σ is searched small, the first one's flat.
    rng = np.random.default_rng(22)
    g = np.repeat(np.arange(6), 300)
    t = np.tile(np.arange(300.0), 6)
    temp = rng.uniform(0.0, 20.0, t.size)
    y = 0.05 * (temp - 10.0) ** 2 + rng.normal(0.0, 0.2, t.size)
    model = GRNN().fit(np.column_stack([t, temp]), y, groups=g)
    assert model.sigma_.shape == (2,)
    assert model.sigma_[0] > 300.0  # time: beyond its span, flat
    assert model.sigma_[1] < 5.0  # temperature: a shape
    q = np.column_stack([np.full(50, 150.0), np.linspace(1.0, 19.0, 50)])
    truth = 0.05 * (q[:, 1] - 10.0) ** 2
    assert np.sqrt(np.mean((model.predict(q) - truth) ** 2)) < 0.3


def test_lattice_cv_2d_matches_brute_force():
    # inputs on a grid (1 s, 0.5 °C): the 2-D lattice is exact, σ one per feature
    rng = np.random.default_rng(23)
    g = np.repeat(np.arange(4), 120)
    t = np.tile(np.arange(120.0), 4)
    temp = np.round(rng.uniform(0.0, 10.0, t.size) * 2.0) / 2.0
    x = np.column_stack([t, temp])
    y = np.sin(temp) + 0.01 * t + rng.normal(0.0, 0.1, t.size)
    cv = LatticeCV(x, y, g, 4, steps=[1.0, 0.5])
    for sigma in ([3.0, 0.7], [50.0, 2.0]):
        sig = np.asarray(sigma)
        np.testing.assert_allclose(
            cv.fold_errors(sig, excluded=(2,)),
            _brute_force_folds(x / sig, y, g, 1.0, excluded=(2,)),
            rtol=1e-8,
            atol=1e-10,
        )


# -------------------------------------------------------------- fast predictor


@pytest.mark.parametrize("sigma", [3.0, 60.0, 1e6])
def test_fast_predictor_matches_predict(sigma):
    x, y, _ = _runs(8, 1024, seed=14)
    model = GRNN(sigma=sigma).fit(x, y)
    fast = model.make_fast_predictor()
    rng = np.random.default_rng(15)
    q = np.concatenate(
        [
            rng.uniform(0.0, 1023.0, 20000),
            rng.uniform(-5000.0, 10000.0, 5000),
            [-1e9, -1e5, 1e5, 1e9, 0.0, 1023.0],
        ]
    )
    np.testing.assert_allclose(fast(q), model.predict(q[:, None]), rtol=0, atol=1e-6)


def test_fast_predictor_irregular_scaled_and_deterministic():
    rng = np.random.default_rng(16)
    t = np.sort(rng.uniform(0.0, 3000.0, 600))
    t = np.concatenate([t[t < 1000], t[t > 2000]])  # a gap in the data
    y = np.sin(t / 200.0) + rng.normal(0.0, 0.1, t.size)
    model = GRNN(sigma=0.05, feature_scales=[1000.0]).fit(t[:, None], y)
    fast = model.make_fast_predictor()
    q = rng.uniform(-500.0, 3500.0, 20000)
    np.testing.assert_allclose(fast(q), model.predict(q[:, None]), rtol=0, atol=1e-6)
    # Rebuilt from the stored arrays only: the identical predictor.
    again = FastPredictor(model.centres_, model.A_, model.B_, model.sigma_, model.scales_)
    np.testing.assert_array_equal(again(q), fast(q))
    with pytest.raises(ValueError, match="finite"):
        fast(np.array([np.nan]))


@pytest.mark.parametrize("sigma", [3.0, 60.0, 1e6])
def test_fast_predictor_small_calls_equal_one_big_call(sigma):
    # Calls of at most _SMALL_CALL inputs take a plain-Python path: the same bits as the
    # array path, in the table, in the tails, beyond them and in intervals left exact.
    x, y, _ = _runs(8, 1024, seed=17)
    fast = GRNN(sigma=sigma).fit(x, y).make_fast_predictor()
    rng = np.random.default_rng(18)
    far = np.logspace(3.0, 10.0, 200)  # the tail tables, and past them (long streams)
    q = np.concatenate(
        [
            rng.uniform(0.0, 1023.0, 300),
            rng.uniform(-5000.0, 10000.0, 100),
            1023.0 + far,
            -far,
            [-1e9, -1e5, 1e5, 1e9, 0.0, 1023.0],
        ]
    )
    whole = fast(q)
    np.testing.assert_allclose(whole, fast.exact(q), rtol=0, atol=1e-6)
    for k in (1, 3, _SMALL_CALL, _SMALL_CALL + 1, 64):
        pieces = np.concatenate([fast(q[i : i + k]) for i in range(0, q.size, k)])
        np.testing.assert_array_equal(pieces, whole)
    with pytest.raises(ValueError, match="finite"):
        fast(np.array([1.0, np.inf]))
    with pytest.raises(ValueError, match="finite"):
        fast(np.array([-np.inf]))


@pytest.mark.parametrize("sigma", [3.0, 60.0, 1e6])
def test_fast_predictor_increasing_hint_gives_the_same_bits(sigma):
    # increasing=True (a validated stream frame) reads the ends instead of reducing: the
    # same values in the table, its tails, across both and past them.
    x, y, _ = _runs(8, 1024, seed=19)
    fast = GRNN(sigma=sigma).fit(x, y).make_fast_predictor()
    q = np.unique(
        np.concatenate(
            [
                np.random.default_rng(20).uniform(-3000.0, 5000.0, 2000),
                1023.0 + np.logspace(3.0, 10.0, 50),
                -np.logspace(3.0, 10.0, 50),
            ]
        )
    )
    for lo, hi in ((0, q.size), (100, 400), (q.size - 60, q.size), (0, 30)):
        np.testing.assert_array_equal(fast(q[lo:hi], increasing=True), fast(q[lo:hi]))


def test_fast_predictor_requires_one_feature():
    model = GRNN(sigma=1.0).fit(np.random.default_rng(0).normal(size=(20, 2)), np.arange(20.0))
    with pytest.raises(ValueError, match="one feature"):
        model.make_fast_predictor()


# ----------------------------------------------------------------- validation


@pytest.mark.parametrize(
    ("kwargs", "X", "y", "groups", "match"),
    [
        ({"sigma": 1.0}, [[np.nan], [1.0]], [1.0, 2.0], None, "NaN"),
        ({"sigma": 1.0}, [[0.0], [1.0]], [1.0, np.inf], None, "infinity"),
        ({"sigma": 1.0}, [[0.0], [1.0], [2.0]], [1.0, 2.0], None, "inconsistent"),
        ({"sigma": 1.0}, np.empty((0, 1)), np.empty(0), None, "0 sample"),
        ({"sigma": 0.0}, [[0.0], [1.0]], [1.0, 2.0], None, "sigma must be"),
        ({"sigma": -2.0}, [[0.0], [1.0]], [1.0, 2.0], None, "sigma must be"),
        ({"sigma": "big"}, [[0.0], [1.0]], [1.0, 2.0], None, "sigma must be"),
        ({}, [[0.0], [1.0], [2.0]], [1.0, 2.0, 3.0], None, "at least 2 distinct groups"),
        ({}, [[0.0], [1.0], [2.0]], [1.0, 2.0, 3.0], [0, 0, 0], "at least 2 distinct"),
        ({}, [[0.0], [1.0], [2.0]], [1.0, 2.0, 3.0], [0, 1], "groups must be"),
        ({"sigma": 1.0, "feature_scales": [1.0, 2.0]}, [[0.0], [1.0]], [1, 2], None, "scales"),
        ({"sigma": 1.0, "feature_scales": [0.0]}, [[0.0], [1.0]], [1, 2], None, "scales"),
        ({"sigma": 1.0, "grid_step": -1.0}, [[0.0], [1.0]], [1, 2], None, "grid_step"),
        ({"n_blocks": 1}, [[0.0], [1.0]], [1, 2], None, "n_blocks"),
    ],
)
def test_invalid_inputs_raise(kwargs, X, y, groups, match):
    with pytest.raises(ValueError, match=match):
        GRNN(**kwargs).fit(np.asarray(X, dtype=float), np.asarray(y, dtype=float), groups)


def test_predict_validates_and_never_nan():
    model = GRNN(sigma=1e-3, clustered=False).fit(np.array([[0.0], [1.0]]), np.array([1.0, 2.0]))
    with pytest.raises(ValueError):
        model.predict(np.array([[np.nan]]))
    with pytest.raises(ValueError, match="features"):
        model.predict(np.zeros((3, 2)))
    out = model.predict(np.array([[-1e6], [0.5], [1e6], [1e-300]]))
    assert np.all(np.isfinite(out))
    np.testing.assert_allclose(out[[0, 2, 3]], [1.0, 2.0, 1.0])
    # beyond double precision the two patterns are equidistant: still a finite mean
    huge = model.predict(np.array([[-1e300], [1e300]]))
    assert np.all(np.isfinite(huge)) and np.all((huge >= 1.0) & (huge <= 2.0))
    m2 = GRNN(sigma=1e-3, clustered=False).fit(np.eye(2), np.array([1.0, 2.0]))
    assert np.all(np.isfinite(m2.predict(np.array([[1e300, -1e300], [0.0, 1e200]]))))
    # constant inputs, auto σ: still finite
    const = GRNN().fit(np.zeros((40, 1)), np.arange(40.0), groups=np.repeat([0, 1], 20))
    assert np.all(np.isfinite(const.predict(np.array([[0.0], [5.0]]))))


# ------------------------------------------------------------- sklearn checks


@parametrize_with_checks([GRNN(sigma=1.0)])
def test_sklearn_compatible(estimator, check):
    check(estimator)


@pytest.fixture(scope="module")
def long_runs():
    """Five 1 Hz power-ons of 10,000 s: a real-sized device (10,000 centres)."""
    x, y, g = _runs(5, 10_000, seed=24, shapes=True)
    return x, y


@pytest.mark.parametrize("sigma", [8.0, 300.0, 3e4, 1e6])
def test_fast_predictor_of_a_long_model_is_within_its_bound(long_runs, sigma):
    # the table (FFT-built nodes, tails beyond the runs, the horizon) against the exact sum
    x, y = long_runs
    model = GRNN(sigma=sigma).fit(x, y)
    fast = model.make_fast_predictor()
    rng = np.random.default_rng(25)
    year = FastPredictor.HORIZON
    q = np.concatenate(
        [
            rng.uniform(0.0, 9999.0, 5000),  # in the data
            rng.uniform(-2e4, 3e4, 1500),  # just beyond
            9999.0 + np.logspace(0.0, np.log10(2 * year), 400),  # hours, days, past a year
            -np.logspace(0.0, np.log10(2 * year), 400),
        ]
    )
    np.testing.assert_allclose(fast(q), fast.exact(q), rtol=0, atol=1e-6)
    # the same bits in frames of any size (a stream) as in one call (/compensate)
    whole = fast(np.sort(q))
    for k in (1, 10, 256):
        qs = np.sort(q)
        pieces = np.concatenate(
            [fast(qs[i : i + k], increasing=True) for i in range(0, qs.size, k)]
        )
        np.testing.assert_array_equal(pieces, whole)
    # rebuilt from the stored arrays alone: the identical predictor
    again = FastPredictor(model.centres_, model.A_, model.B_, model.sigma_, model.scales_)
    np.testing.assert_array_equal(again(q), fast(q))


def test_fast_predictor_horizon_leaves_far_inputs_to_the_exact_sum():
    x, y, _ = _runs(3, 1024, seed=26)
    model = GRNN(sigma=1e5).fit(x, y)  # flat: its tail converges over ~1e10 s
    fast = FastPredictor(
        model.centres_, model.A_, model.B_, model.sigma_, model.scales_, horizon=1e5
    )
    beyond = np.array([1023.0 + 2e5, 1023.0 + 1e9])
    assert fast.predict_list(beyond.tolist()) is None  # past the tables: the array path
    np.testing.assert_array_equal(fast(beyond), fast.exact(beyond))


@pytest.mark.parametrize("start", [0.0, 500.004, 1023.0 - 0.05])
def test_fast_predictor_small_increasing_frames_give_the_array_bits(start):
    # frames of ten samples at 100 Hz, mostly inside one table interval, some across a
    # boundary or the table's end: the small call's plain Python gives the array's bits
    x, y, _ = _runs(8, 1024, seed=27)
    fast = GRNN(sigma=40.0).fit(x, y).make_fast_predictor()
    t = start + np.arange(2000) / 100.0
    whole = fast(t)
    frames = [fast.predict_list(t[i : i + 10].tolist()) for i in range(0, t.size, 10)]
    assert all(f is not None for f in frames)
    np.testing.assert_array_equal(np.concatenate(frames), whole)
    # in any order, across intervals and back: the interval held is each input's own
    scattered = np.random.default_rng(28).uniform(t[0], t[-1], 16)
    assert len(set(np.floor(scattered * fast._mul - fast._off))) > 3  # several intervals
    np.testing.assert_array_equal(fast.predict_list(scattered.tolist()), fast(scattered))


def test_fast_predictor_small_call_leaves_an_unchecked_interval_to_the_array():
    # an interval that failed its midpoint check is never read from the table
    x, y, _ = _runs(8, 1024, seed=27)
    fast = GRNN(sigma=40.0).fit(x, y).make_fast_predictor()
    i = fast.n_nodes // 2
    u = i + np.arange(1, 9) / 10.0  # eight inputs inside interval i, in table units
    t = ((u + fast._off) / fast._mul).tolist()
    assert fast.predict_list(t) is not None
    fast._bad = np.zeros(fast.n_nodes - 1, dtype=bool)
    fast._bad[i] = True
    assert fast.predict_list(t) is None
    np.testing.assert_allclose(fast(np.array(t)), fast.exact(np.array(t)), rtol=0, atol=1e-6)


def test_sigma_search_ignores_a_constant_shift_of_the_target():
    # What lets one σ search serve both an absolute and an anchored target (they differ
    # by a constant): the fold errors, and so the σ chosen, do not depend on it.
    x, y, _ = _runs(1, 900, seed=31, shapes=True)
    plain = GRNN(n_blocks=5).fit(x, y)
    shifted = GRNN(n_blocks=5).fit(x, y - 37.5)
    assert shifted.sigma_ == plain.sigma_
    np.testing.assert_allclose(shifted.cv_errors_, plain.cv_errors_, rtol=1e-9)


@pytest.mark.parametrize("sigma", [40.0, 127.0])
@pytest.mark.parametrize("start", [-3e4, 7200.0, 86400.0, 4e5])
def test_fast_predictor_tail_frames_give_the_batch_bits(sigma, start):
    # a stream hours or a day after power-on, beyond the training runs: its frames (ten
    # samples in plain Python, 256 as one table interval or across several) read the tail
    # tables or the end value, with the bits of one batch call and within tol of the sum
    x, y, _ = _runs(8, 1024, seed=29)
    fast = GRNN(sigma=sigma).fit(x, y).make_fast_predictor()
    t = start + np.arange(20_000) / 100.0
    u = t * fast._mul - fast._off
    assert np.all(u >= fast.n_nodes - 1) or np.all(u < 0.0)  # beyond the main table
    whole = fast(t)
    np.testing.assert_allclose(whole, fast.exact(t), rtol=0, atol=1e-6)
    small = [fast.predict_list(t[i : i + 10].tolist()) for i in range(0, t.size, 10)]
    assert all(f is not None for f in small)
    np.testing.assert_array_equal(np.concatenate(small), whole)
    for k in (17, 256, 4096):
        frames = [fast(t[i : i + k], increasing=True) for i in range(0, t.size, k)]
        np.testing.assert_array_equal(np.concatenate(frames), whole)
