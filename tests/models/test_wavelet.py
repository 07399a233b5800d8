"""Tests of models.wavelet against independent, straightforward implementations.

References used here: a brute-force loop for the Birgé–Massart criterion, an exhaustive
search over all admissible packet trees for the best basis, ``pywt.WaveletPacket`` for the
decomposition and reconstruction, and ``pywt.wavedec`` for the level-dependent thresholds.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Iterator

import numpy as np
import pytest
import pywt
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from models import wavelet as wv
from models.wavelet import (
    COSTS,
    best_basis,
    bm_level_thresholds,
    bm_threshold,
    node_cost,
    noise_sigma,
    wp_decompose,
    wp_denoise,
)

SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
COST_CASES = [
    ("shannon", None),
    ("log_energy", None),
    ("threshold", 0.7),
    ("sure", 0.5),
    ("norm", 1.0),
    ("norm", 1.5),
]


# --------------------------------------------------------------------------------------
# Independent references


def brute_force_crit(details: list[float], sigma: float, alpha: float, n: float):
    """c sorted decreasing and crit(t) for t = 1..len(c), by a plain loop."""
    c = sorted((abs(v) for v in details), reverse=True)
    crits, energy = [], 0.0
    for t in range(1, len(c) + 1):
        energy += c[t - 1] ** 2
        crits.append(2 * sigma**2 * t * (alpha + math.log(n / t)) - energy)
    return c, crits


def wp_nodes(x: np.ndarray, level: int, wavelet: str = "sym6") -> dict[str, np.ndarray]:
    wp = pywt.WaveletPacket(x, wavelet, mode="symmetric", maxlevel=level)
    nodes = {"": np.asarray(x, dtype=float)}
    for depth in range(1, level + 1):
        nodes.update({node.path: node.data for node in wp.get_level(depth, order="natural")})
    return nodes


def all_trees(path: str, levels_left: int) -> Iterator[list[str]]:
    """Every admissible pruning of the packet tree below ``path``, as leaf lists."""
    yield [path]
    if levels_left:
        for left in all_trees(path + "a", levels_left - 1):
            for right in all_trees(path + "d", levels_left - 1):
                yield left + right


def reference_bm_level(x, level, alpha, wavelet="sym6", m=None) -> np.ndarray:
    coeffs = pywt.wavedec(x, wavelet, mode="symmetric", level=level)
    big_m = len(coeffs[0]) if m is None else m
    out = []
    for j in range(1, level + 1):
        d = sorted(np.abs(coeffs[-j]).tolist(), reverse=True)
        n_j = min(int(math.floor(big_m / (level + 2 - j) ** alpha + 0.5)), len(d))
        out.append(0.0 if n_j == len(d) else d[n_j])
    return np.array(out)


def reference_denoise(
    x,
    level,
    cost="shannon",
    param=None,
    mode="soft",
    threshold="bm",
    alpha=None,
    wavelet="sym6",
):
    """The denoiser written the plain way, on a pywt.WaveletPacket object tree."""
    x = np.asarray(x, dtype=float)
    nodes = wp_nodes(x, level, wavelet)
    leaves = best_basis(nodes, level, cost, param)
    sigma = np.median(np.abs(nodes["d"])) / 0.6745
    if len(leaves) == 1:  # the root alone: nothing to threshold
        if threshold == "bm":
            return x.copy(), 0.0, leaves
        return x.copy(), reference_bm_level(x, level, 3.0 if alpha is None else alpha), leaves
    if threshold == "bm":
        details = np.concatenate([nodes[p] for p in leaves[1:]])
        n = sum(nodes[p].size for p in leaves)
        thr = bm_threshold(details, sigma, 2.0 if alpha is None else alpha, n=n)

        def thr_of(path):
            return thr

    else:
        thr = reference_bm_level(x, level, 3.0 if alpha is None else alpha, wavelet)

        def thr_of(path):
            return thr[len(path) - 1]

    rebuilt = pywt.WaveletPacket(x, wavelet, mode="symmetric", maxlevel=level)
    for path in leaves:
        data = rebuilt[path].data
        if path != leaves[0]:
            t = thr_of(path)
            if mode == "soft":
                data = np.sign(data) * np.maximum(np.abs(data) - t, 0.0)
            else:
                data = np.where(np.abs(data) > t, data, 0.0)
        rebuilt[path].data = data
    return rebuilt.reconstruct(update=False)[: x.size], thr, leaves


def noisy_signal(n: int, sigma: float = 1.5, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(n, dtype=float)
    truth = 6.0 * (1.0 - np.exp(-t / 250.0)) + 0.8 * np.sin(2 * np.pi * t / 700.0) - 3.0
    rng = np.random.default_rng(seed)
    return truth, truth + rng.normal(0.0, sigma, n)


# --------------------------------------------------------------------------------------
# Birgé–Massart threshold and σ


finite = st.floats(-100, 100, allow_nan=False, allow_infinity=False)
small_ints = st.integers(-4, 4).map(float)


@SETTINGS
@given(
    details=st.one_of(
        st.lists(finite, min_size=1, max_size=60), st.lists(small_ints, min_size=1, max_size=60)
    ),
    sigma=st.floats(0.05, 20),
    alpha=st.floats(1.01, 6),
    extra=st.one_of(st.just(0), st.integers(1, 5000)),
)
def test_bm_threshold_equals_brute_force(details, sigma, alpha, extra):
    n = len(details) + extra
    got = bm_threshold(np.array(details), sigma, alpha, n=n if extra else None)
    c, crits = brute_force_crit(details, sigma, alpha, n)
    best = min(crits)
    scale = 2 * sigma**2 * len(c) * (alpha + math.log(n)) + sum(v * v for v in c)
    near = [t for t, crit in enumerate(crits) if crit <= best + 1e-11 * scale]
    # The first minimiser; candidates only differ when criterion values tie to rounding.
    assert got in {c[t] for t in near}
    if len({c[t] for t in near}) == 1:
        assert got == c[crits.index(best)]


def test_bm_threshold_simple_cases():
    # One dominant coefficient among tiny ones: t* = 1, the threshold is that coefficient.
    assert bm_threshold([0.1, -10.0, 0.1, 0.1], sigma=1.0) == 10.0
    # Pure noise-sized coefficients: the penalty dominates, t* = 1 again, the largest |d|.
    assert bm_threshold([0.5, -0.4, 0.3], sigma=1.0, alpha=2.0) == 0.5
    # Many large coefficients, small σ: they are all "signal", the smallest is returned.
    assert bm_threshold([100.0, -90.0, 80.0], sigma=0.01) == 80.0
    # Ties: repeated values give the same threshold whichever of them is t*.
    assert bm_threshold([5.0, 5.0, -5.0, 0.0], sigma=0.1) == 5.0


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"details": [], "sigma": 1.0}, "empty"),
        ({"details": [1.0, np.nan], "sigma": 1.0}, "finite"),
        ({"details": [1.0, np.inf], "sigma": 1.0}, "finite"),
        ({"details": [1.0], "sigma": 0.0}, "sigma"),
        ({"details": [1.0], "sigma": -1.0}, "sigma"),
        ({"details": [1.0], "sigma": np.nan}, "sigma"),
        ({"details": [1.0], "sigma": 1.0, "alpha": 1.0}, "alpha"),
        ({"details": [1.0, 2.0], "sigma": 1.0, "n": 1}, "n must be"),
    ],
)
def test_bm_threshold_rejects_bad_input(kwargs, message):
    with pytest.raises(ValueError, match=message):
        bm_threshold(**kwargs)


@SETTINGS
@given(st.lists(finite, min_size=1, max_size=40))
def test_noise_sigma_is_mad(values):
    assert noise_sigma(values) == pytest.approx(np.median(np.abs(values)) / 0.6745, rel=1e-15)


def test_noise_sigma_rejects_empty():
    with pytest.raises(ValueError, match="empty"):
        noise_sigma([])


# --------------------------------------------------------------------------------------
# Costs and best basis


def test_node_costs_match_formulas():
    s = np.array([0.0, 0.5, -2.0, 3.0, 1e-200, -0.25])
    nz = s[s != 0]
    # s² ln s² = 2·s²·ln|s|, which is 0 (not 0·∞) for the underflowing 1e-200.
    shannon = -sum(2 * v * v * math.log(abs(v)) for v in nz)
    assert node_cost(s, "shannon") == pytest.approx(shannon, rel=1e-14)
    assert node_cost(s, "log_energy") == pytest.approx(np.sum(2 * np.log(np.abs(nz))))
    assert node_cost(s, "threshold", 0.5) == 2  # strictly greater: 0.5 is not counted
    p = 0.5
    sure = s.size - 2 * np.sum(np.abs(s) <= p) + np.sum(np.minimum(s**2, p**2))
    assert node_cost(s, "sure", p) == pytest.approx(sure)
    assert node_cost(s, "norm", 1.5) == pytest.approx(np.sum(np.abs(s) ** 1.5))
    assert node_cost(np.zeros(5), "shannon") == 0.0


@pytest.mark.parametrize(
    ("cost", "param", "message"),
    [
        ("entropy", None, "valid choices"),
        ("threshold", None, "needs a parameter"),
        ("norm", 0.5, "p >= 1"),
        ("sure", -1.0, "p >= 0"),
    ],
)
def test_node_cost_rejects_bad_cost(cost, param, message):
    with pytest.raises(ValueError, match=message):
        node_cost([1.0, 2.0], cost, param)


def _check_best_basis(x, level, cost, param):
    nodes = wp_nodes(x, level)
    got = best_basis(nodes, level, cost, param)
    fast = wp_denoise(x, level=level, best_basis=cost, cost_param=param, threshold="none").leaves
    assert fast == got, "vectorised best basis differs from the dict-based one"

    costs = {path: node_cost(coeffs, cost, param) for path, coeffs in nodes.items()}
    trees = list(all_trees("", level))
    totals = [sum(costs[p] for p in tree) for tree in trees]
    best = min(totals)
    got_total = sum(costs[p] for p in got)
    tol = 1e-12 * (1 + sum(abs(v) for v in costs.values()))
    assert got_total <= best + tol
    optimal = [tree for tree, total in zip(trees, totals, strict=True) if total <= best + tol]
    if len(optimal) == 1:
        assert got == optimal[0]
    if cost == "threshold":
        # Integer costs tie exactly: ties merge, so the result is the coarsest optimal
        # tree, which every other optimal tree refines.
        for tree in optimal:
            assert all(any(leaf.startswith(g) for g in got) for leaf in tree)
    return got


@SETTINGS
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(88, 140),
    level=st.integers(1, 3),
    case=st.sampled_from(COST_CASES),
    integer_signal=st.booleans(),
)
def test_best_basis_equals_exhaustive_search(seed, n, level, case, integer_signal):
    rng = np.random.default_rng(seed)
    if integer_signal:  # many equal coefficients and exact ties in counting costs
        x = rng.integers(-2, 3, n).astype(float) * (rng.random(n) < 0.5)
    else:
        x = np.cumsum(rng.normal(size=n)) * rng.uniform(0.01, 1) + rng.normal(size=n)
    cost, param = case
    _check_best_basis(x, level, cost, param)


def test_best_basis_ties_merge_to_the_root():
    x = np.random.default_rng(1).normal(size=100)
    # Every coefficient is below p: every node costs 0, all trees tie, the root wins.
    assert _check_best_basis(x, 3, "threshold", 1e9) == [""]
    result = wp_denoise(x, best_basis="threshold", cost_param=1e9)
    assert result.leaves == [""]
    assert "nothing to threshold" in result.note
    np.testing.assert_array_equal(result.signal, x)


def test_best_basis_none_is_full_level():
    nodes = wp_nodes(np.arange(100.0), 2)
    assert best_basis(nodes, 2, None) == ["aa", "ad", "da", "dd"]
    x = noisy_signal(2000)[1]
    assert wp_denoise(x, best_basis=None).leaves == [
        "".join(p) for p in itertools.product("ad", repeat=6)
    ]


def test_best_basis_reports_missing_node():
    with pytest.raises(ValueError, match="no entry"):
        best_basis({"": np.ones(4)}, 1)


def test_best_basis_on_denoiser_sized_signal_matches_dict_version():
    x = noisy_signal(1900)[1]
    for cost, param in COST_CASES:
        nodes = wp_nodes(x, 6)
        assert wp_denoise(x, best_basis=cost, cost_param=param).leaves == best_basis(
            nodes, 6, cost, param
        )


# --------------------------------------------------------------------------------------
# Decomposition and reconstruction


@pytest.mark.parametrize("wavelet", ["sym6", "db2", "haar", "coif3"])
@pytest.mark.parametrize("n", [12, 13, 22, 57, 100, 1023, 1900])
def test_fast_decomposition_equals_wavelet_packet(wavelet, n):
    x = np.random.default_rng(n).normal(size=n)
    level = max(1, min(6, pywt.dwt_max_level(n, pywt.Wavelet(wavelet).dec_len)))
    ours = wp_decompose(x, wavelet, level)
    ref = wp_nodes(x, level, wavelet)
    assert ours.keys() == ref.keys()
    for path, coeffs in ref.items():
        np.testing.assert_allclose(ours[path], coeffs, rtol=0, atol=1e-12 * np.abs(x).max())


@pytest.mark.parametrize("n", [12, 13, 21, 22, 23, 57, 100, 255, 1023, 1024, 1900, 4097, 20001])
@pytest.mark.parametrize("cost", ["shannon", None, "log_energy"])
def test_no_threshold_reconstructs_input(n, cost):
    x = noisy_signal(n, seed=n)[1] + 10.0
    result = wp_denoise(x, best_basis=cost, threshold="none")
    assert result.signal.shape == (n,)
    assert result.threshold == 0.0
    assert np.max(np.abs(result.signal - x)) <= 1e-10 * np.max(np.abs(x))


# 20000 samples exceed wv._SMALL_TREE: the row-selecting path for long signals.
@pytest.mark.parametrize("n", [30, 300, 1024, 1900, 5000, 20000])
@pytest.mark.parametrize("mode", ["soft", "hard"])
@pytest.mark.parametrize("threshold", ["bm", "bm_level"])
@pytest.mark.parametrize("cost", ["shannon", None, "norm"])
def test_denoise_equals_wavelet_packet_reference(n, mode, threshold, cost):
    x = noisy_signal(n, seed=n)[1]
    param = 1.2 if cost == "norm" else None
    result = wp_denoise(x, mode=mode, threshold=threshold, best_basis=cost, cost_param=param)
    ref_signal, ref_thr, ref_leaves = reference_denoise(
        x, result.level, cost, param, mode, threshold
    )
    assert result.leaves == ref_leaves
    np.testing.assert_allclose(result.threshold, ref_thr, rtol=1e-12)
    np.testing.assert_allclose(result.signal, ref_signal, rtol=0, atol=1e-12 * np.abs(x).max())
    assert result.sigma == pytest.approx(noise_sigma(wp_nodes(x, 1)["d"]), rel=1e-12)


@pytest.mark.parametrize("level", [1, 2])
def test_bm_counts_the_approximation_in_n(level):
    # At low levels the approximation leaf holds a large share of the coefficients, so
    # leaving it out of n (or putting it into c) changes the threshold.
    for seed in range(20):
        x = noisy_signal(256, seed=seed)[1]
        result = wp_denoise(x, level=level, best_basis=None)
        _, ref_thr, _ = reference_denoise(x, level, cost=None)
        assert result.threshold == pytest.approx(ref_thr, rel=1e-12)


@pytest.mark.parametrize("cost", ["shannon", None])
@pytest.mark.parametrize("threshold", ["bm", "bm_level", "none"])
def test_long_signal_path_equals_short_signal_path(monkeypatch, cost, threshold):
    assert 20000 * 7 > wv._SMALL_TREE > 1900 * 8  # the sizes used in the tests above
    x = noisy_signal(1900, seed=5)[1]
    whole_levels = wp_denoise(x, best_basis=cost, threshold=threshold)
    monkeypatch.setattr(wv, "_SMALL_TREE", 0)
    selected_rows = wp_denoise(x, best_basis=cost, threshold=threshold)
    assert selected_rows.leaves == whole_levels.leaves
    np.testing.assert_array_equal(selected_rows.threshold, whole_levels.threshold)
    np.testing.assert_allclose(selected_rows.signal, whole_levels.signal, rtol=0, atol=1e-12)


def test_threshold_formulas():
    values = np.array([-3.0, -2.0, -1.0, 0.0, 1.0, 2.0, 3.0])
    np.testing.assert_array_equal(
        wv._apply_threshold(values, 2.0, "hard"), [-3.0, 0, 0, 0, 0, 0, 3.0]
    )
    np.testing.assert_array_equal(
        wv._apply_threshold(values, 2.0, "soft"), [-1.0, 0, 0, 0, 0, 0, 1.0]
    )


@SETTINGS
@given(st.lists(finite, min_size=1, max_size=30), st.floats(0, 50))
def test_soft_threshold_is_the_formula_bit_for_bit(values, thr):
    v = np.array(values)
    expected = np.sign(v) * np.maximum(np.abs(v) - thr, 0.0)
    np.testing.assert_array_equal(wv._apply_threshold(v, thr, "soft"), expected)
    np.testing.assert_array_equal(
        wv._apply_threshold(v, thr, "hard"), np.where(np.abs(v) > thr, v, 0.0)
    )


def test_hard_threshold_zeroes_a_coefficient_equal_to_the_threshold():
    x = noisy_signal(1024)[1]
    nodes = wp_nodes(x, 6)
    leaves = best_basis(nodes, 6)
    thr = float(np.abs(nodes[leaves[-1]]).max())  # exactly the magnitude of a coefficient
    got = wp_denoise(x, mode="hard", threshold_value=thr).signal
    # Reference with MATLAB's strict rule, and with pywt.threshold's "keep |x| = thr" rule.
    rebuilt = {}
    for keep_equal in (False, True):
        wp = pywt.WaveletPacket(x, "sym6", mode="symmetric", maxlevel=6)
        for path in leaves:
            data = wp[path].data
            if path != leaves[0]:
                data = pywt.threshold(data, thr, "hard") if keep_equal else data * (abs(data) > thr)
            wp[path].data = data
        rebuilt[keep_equal] = wp.reconstruct(update=False)[: x.size]
    np.testing.assert_allclose(got, rebuilt[False], atol=1e-12)
    assert np.max(np.abs(got - rebuilt[True])) > 1e-3


def test_soft_frozen_threshold_matches_reference_formula():
    x = noisy_signal(700)[1]
    result = wp_denoise(x, threshold_value=1.25)
    wp = pywt.WaveletPacket(x, "sym6", mode="symmetric", maxlevel=result.level)
    for path in result.leaves[1:]:
        d = wp[path].data
        wp[path].data = np.sign(d) * np.maximum(np.abs(d) - 1.25, 0.0)
    wp[result.leaves[0]]  # the approximation leaf is untouched
    np.testing.assert_allclose(result.signal, wp.reconstruct(update=False)[: x.size], atol=1e-12)
    assert result.threshold == 1.25


# --------------------------------------------------------------------------------------
# Levels, thresholds per level, denoising quality


def test_level_reduction_note():
    x = noisy_signal(300)[1]
    result = wp_denoise(x)
    assert result.level == 4 == pywt.dwt_max_level(300, 12)
    assert result.note == "level reduced from 6 to 4: 300 samples"
    assert all(len(p) <= 4 for p in result.leaves)
    full = wp_denoise(noisy_signal(1900)[1])
    assert full.level == 6 and full.note is None
    # Between one filter length and dwt_max_level's bound: level 1, still exact.
    short = wp_denoise(x[:15], threshold="none")
    assert short.level == 1 and "to 1: 15 samples" in short.note
    np.testing.assert_allclose(short.signal, x[:15], atol=1e-10 * np.abs(x).max())


@pytest.mark.parametrize("n", [100, 1024, 1900, 4096])
@pytest.mark.parametrize("alpha", [1.5, 3.0])
def test_bm_level_thresholds_match_direct_formula(n, alpha):
    x = noisy_signal(n, seed=n)[1]
    level = min(6, pywt.dwt_max_level(n, 12))
    got = bm_level_thresholds(x, level=level, alpha=alpha)
    np.testing.assert_array_equal(got, reference_bm_level(x, level, alpha))
    assert got.shape == (level,)
    np.testing.assert_array_equal(
        bm_level_thresholds(x, level=level, alpha=alpha, m=40),
        reference_bm_level(x, level, alpha, m=40),
    )
    result = wp_denoise(x, threshold="bm_level", alpha=alpha)
    np.testing.assert_array_equal(result.threshold, got)


def test_bm_level_rounds_halves_up():
    # J = 2, α = 3, M = 4: n_2 = round(4 / 2³) = round(0.5) = 1 as in MATLAB (numpy's
    # round would give 0); n_1 = round(4 / 3³) = 0.
    x = noisy_signal(200)[1]
    coeffs = pywt.wavedec(x, "sym6", mode="symmetric", level=2)
    d2 = np.sort(np.abs(coeffs[1]))[::-1]
    d1 = np.sort(np.abs(coeffs[2]))[::-1]
    got = bm_level_thresholds(x, level=2, alpha=3.0, m=4)
    np.testing.assert_array_equal(got, [d1[0], d2[1]])


@pytest.mark.parametrize("threshold", ["bm", "bm_level"])
def test_denoising_reduces_noise(threshold):
    sigma = 1.5
    truth, x = noisy_signal(4096, sigma=sigma, seed=7)
    result = wp_denoise(x, threshold=threshold)
    rmse = np.sqrt(np.mean((result.signal - truth) ** 2))
    assert rmse < 0.35 * sigma
    assert result.sigma == pytest.approx(sigma, rel=0.1)


@pytest.mark.parametrize(
    ("threshold", "mode"), [("bm", "soft"), ("bm", "hard"), ("bm_level", "soft")]
)
def test_frozen_threshold_reproduces_estimated_output(threshold, mode):
    x = noisy_signal(1900, seed=3)[1]
    estimated = wp_denoise(x, threshold=threshold, mode=mode)
    frozen = wp_denoise(x, threshold=threshold, mode=mode, threshold_value=estimated.threshold)
    np.testing.assert_array_equal(frozen.signal, estimated.signal)
    np.testing.assert_array_equal(frozen.threshold, estimated.threshold)
    assert frozen.leaves == estimated.leaves


def test_frozen_threshold_works_on_a_constant_window():
    x = np.full(512, 4.2)
    for threshold, value in (("bm", 1.0), ("bm_level", np.ones(6))):
        result = wp_denoise(x, threshold=threshold, threshold_value=value)
        # pywt's sym6 leaks ~3e-12 of DC into the details, which the threshold removes.
        np.testing.assert_allclose(result.signal, x, rtol=1e-10)
        assert result.sigma == pytest.approx(0.0, abs=1e-10)
    np.testing.assert_allclose(wp_denoise(x, threshold="none").signal, x, rtol=1e-12)


def test_frozen_bm_level_uses_the_finest_levels_of_a_longer_vector():
    x = noisy_signal(300)[1]  # level 4 here
    thresholds = np.array([3.0, 2.5, 2.0, 1.5, 1.0, 0.5])
    result = wp_denoise(x, threshold="bm_level", threshold_value=thresholds)
    np.testing.assert_array_equal(result.threshold, thresholds[:4])
    with pytest.raises(ValueError, match="one value per level"):
        wp_denoise(x, threshold="bm_level", threshold_value=thresholds[:3])


def test_result_is_frozen_and_typed():
    result = wp_denoise(noisy_signal(500)[1])
    assert isinstance(result.threshold, float)
    assert isinstance(result.sigma, float)
    assert result.signal.dtype == np.float64
    with pytest.raises(dataclasses.FrozenInstanceError):
        result.level = 3  # type: ignore[misc]


# --------------------------------------------------------------------------------------
# Degenerate input


@pytest.mark.parametrize(
    ("x", "kwargs", "message"),
    [
        (np.r_[np.ones(50), np.nan], {}, "finite"),
        (np.r_[np.ones(50), np.inf], {}, "finite"),
        (np.r_[np.ones(50), -np.inf], {}, "finite"),
        (np.ones(11), {}, "need at least 12"),
        (np.ones(3), {"wavelet": "db2"}, "need at least 4"),
        (np.ones((40, 2)), {}, "1-D"),
        (np.float64(3.0), {}, "1-D"),
        (np.full(500, 2.0), {}, r"noise level is zero \(constant signal\?\)"),
        (np.full(500, 2.0), {"threshold": "bm_level"}, "noise level is zero"),
        (np.ones(100), {"wavelet": "sym66"}, "valid choices: .*sym6"),
        (np.ones(100), {"mode": "garrote"}, "valid choices: soft, hard"),
        (np.ones(100), {"best_basis": "entropy"}, "valid choices: shannon"),
        (np.ones(100), {"threshold": "sure"}, "valid choices: bm, bm_level, none"),
        (np.ones(100), {"best_basis": "threshold"}, "needs a parameter"),
        (np.ones(100), {"alpha": 1.0, "threshold": "bm"}, "alpha"),
        (np.ones(100), {"level": 0}, "level"),
        (np.ones(100), {"threshold": "none", "threshold_value": 1.0}, "not used"),
        (np.ones(100), {"threshold_value": -1.0}, ">= 0"),
        (np.ones(100), {"threshold_value": [1.0, 2.0]}, "single number"),
    ],
)
def test_degenerate_input_raises(x, kwargs, message):
    with pytest.raises(ValueError, match=message):
        wp_denoise(x, **kwargs)


def test_constant_signal_error_only_when_estimating():
    x = np.full(1000, -7.0)
    with pytest.raises(ValueError, match="noise level is zero"):
        wp_denoise(x)
    assert np.all(np.isfinite(wp_denoise(x, threshold_value=0.0).signal))


def test_public_constants():
    assert COSTS == ("shannon", "log_energy", "threshold", "sure", "norm")
