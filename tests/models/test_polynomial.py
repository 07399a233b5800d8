"""The polynomial in temperature (models.shapes.polynomial): PX4's and ArduPilot's forms,
and the degrees the runs support."""

from __future__ import annotations

import numpy as np
import pytest

from models.shapes import PolynomialShape, PolynomialSums, from_state, supported_degree


def _runs(seed: int, n_runs: int = 4):
    rng = np.random.default_rng(seed)
    temps, drifts = [], []
    for _ in range(n_runs):
        t = np.sort(rng.uniform(-10.0, 45.0, 400))
        temps.append(t)
        drifts.append(0.8 + 0.05 * t - 0.002 * t**2 + 3e-5 * t**3 + rng.normal(0, 0.1, t.size))
    return temps, drifts


@pytest.mark.parametrize("degree", [0, 1, 2, 3])
def test_fit_is_numpy_polyfit_about_the_mid_range(degree):
    temps, drifts = _runs(0)
    sums = PolynomialSums(temps, drifts)
    for groups in ([0, 1, 2, 3], [1, 3], [2]):
        poly = sums.fit(groups, degree)
        t = np.concatenate([temps[g] for g in groups])
        y = np.concatenate([drifts[g] for g in groups])
        assert poly.degree == degree
        assert poly.t_min == t.min() and poly.t_max == t.max()
        assert poly.t_ref == pytest.approx(0.5 * (t.min() + t.max()))
        expected = np.polyfit(t - poly.t_ref, y, degree)[::-1]  # X0 … X3 of PX4
        np.testing.assert_allclose(poly.coef, expected, rtol=1e-8, atol=1e-10)


def test_degree_zero_is_the_mean():
    temps, drifts = _runs(2)
    poly = PolynomialSums(temps, drifts).fit([0, 2], 0)
    assert poly.coef[0] == pytest.approx(np.mean(np.concatenate([drifts[0], drifts[2]])))


def test_prediction_clips_to_the_training_range():
    poly = PolynomialShape((1.0, 0.1, 0.01, 0.001), t_ref=20.0, t_min=10.0, t_max=30.0)
    inside = np.array([12.0, 20.0, 29.0])
    d = inside - 20.0
    np.testing.assert_allclose(poly.polynomial(inside), 1.0 + 0.1 * d + 0.01 * d**2 + 0.001 * d**3)
    assert poly.polynomial([-40.0])[0] == poly.polynomial([10.0])[0]
    assert poly.polynomial([90.0])[0] == poly.polynomial([30.0])[0]
    np.testing.assert_array_equal(poly.predict(np.zeros(3), inside), poly.polynomial(inside))
    state, arrays = poly.to_state()
    assert from_state(state, arrays) == poly


def test_too_little_temperature_gives_no_polynomial():
    sums = PolynomialSums([np.full(50, 25.0)], [np.zeros(50)])
    assert sums.fit([0], 3) is None and sums.fit([0], 1) is None


def test_fit_with_offsets_is_least_squares_with_one_offset_per_run():
    # ArduPilot's form: per-run offsets and one polynomial without constant, fitted jointly
    temps, drifts = _runs(1)
    drifts = [d + off for d, off in zip(drifts, (-3.0, 0.5, 2.0, 7.0), strict=True)]
    sums = PolynomialSums(temps, drifts)
    groups = [0, 2, 3]
    for degree in (1, 2, 3):
        shape, offsets = sums.fit_with_offsets(groups, degree)
        assert shape.coef[0] == 0.0 and set(offsets) == set(groups)
        t = np.concatenate([temps[g] for g in groups])
        y = np.concatenate([drifts[g] for g in groups])
        d = t - shape.t_ref
        dummies = np.concatenate(
            [np.outer(np.ones(temps[g].size), np.eye(len(groups))[i]) for i, g in enumerate(groups)]
        )
        design = np.column_stack([dummies, *(d**p for p in range(1, degree + 1))])
        solution = np.linalg.lstsq(design, y, rcond=None)[0]
        np.testing.assert_allclose(shape.coef[1:], solution[3:], rtol=1e-8, atol=1e-10)
        np.testing.assert_allclose([offsets[g] for g in groups], solution[:3], rtol=1e-8, atol=1e-9)


def test_the_degree_the_runs_support():
    rng = np.random.default_rng(3)
    sweep = [np.linspace(5.0, 25.0, 500) + rng.normal(0, 0.05, 500) for _ in range(3)]
    assert supported_degree(sweep) == 3 and supported_degree(sweep, anchored=True) == 3
    soaks = [np.full(300, temp) + rng.normal(0, 0.05, 300) for temp in (10.0, 22.0, 35.0)]
    assert supported_degree(soaks) == 2  # three temperatures: a quadratic at most
    assert supported_degree(soaks[:2]) == 1
    # within each soak nothing varies: the anchored form (offsets take each run's level)
    # has nothing to learn from
    assert supported_degree(soaks, anchored=True) == -1
    assert supported_degree([np.full(10, 20.0)]) == -1
