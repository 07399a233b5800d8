"""The PX4-style cubic in temperature (models.thermal)."""

from __future__ import annotations

import numpy as np
import pytest

from models.thermal import CubicInTemperature, CubicSums


def _runs(seed: int, n_runs: int = 4):
    rng = np.random.default_rng(seed)
    temps, drifts = [], []
    for _ in range(n_runs):
        t = np.sort(rng.uniform(-10.0, 45.0, 400))
        temps.append(t)
        drifts.append(0.8 + 0.05 * t - 0.002 * t**2 + 3e-5 * t**3 + rng.normal(0, 0.1, t.size))
    return temps, drifts


def test_fit_is_numpy_polyfit_about_the_mid_range():
    temps, drifts = _runs(0)
    sums = CubicSums(temps, drifts)
    for groups in ([0, 1, 2, 3], [1, 3], [2]):
        cubic = sums.fit(groups)
        t = np.concatenate([temps[g] for g in groups])
        y = np.concatenate([drifts[g] for g in groups])
        assert cubic.t_min == t.min() and cubic.t_max == t.max()
        assert cubic.t_ref == pytest.approx(0.5 * (t.min() + t.max()))
        expected = np.polyfit(t - cubic.t_ref, y, 3)[::-1]  # X0 … X3 of PX4
        np.testing.assert_allclose(cubic.coef, expected, rtol=1e-8, atol=1e-10)


def test_prediction_clips_to_the_training_range():
    cubic = CubicInTemperature((1.0, 0.1, 0.01, 0.001), t_ref=20.0, t_min=10.0, t_max=30.0)
    inside = np.array([12.0, 20.0, 29.0])
    d = inside - 20.0
    np.testing.assert_allclose(cubic.predict(inside), 1.0 + 0.1 * d + 0.01 * d**2 + 0.001 * d**3)
    assert cubic.predict([-40.0])[0] == cubic.predict([10.0])[0]
    assert cubic.predict([90.0])[0] == cubic.predict([30.0])[0]
    assert CubicInTemperature.from_dict(cubic.to_dict()) == cubic


def test_too_little_temperature_gives_no_cubic():
    sums = CubicSums([np.full(50, 25.0)], [np.zeros(50)])
    assert sums.fit([0]) is None


def test_fit_with_offsets_is_least_squares_with_one_offset_per_run():
    # ArduPilot's form: per-run offsets and one cubic without constant, fitted jointly
    temps, drifts = _runs(1)
    drifts = [d + off for d, off in zip(drifts, (-3.0, 0.5, 2.0, 7.0), strict=True)]
    sums = CubicSums(temps, drifts)
    groups = [0, 2, 3]
    shape, offsets = sums.fit_with_offsets(groups)
    assert shape.coef[0] == 0.0 and set(offsets) == set(groups)
    t = np.concatenate([temps[g] for g in groups])
    y = np.concatenate([drifts[g] for g in groups])
    d = t - shape.t_ref
    dummies = np.concatenate(
        [np.outer(np.ones(temps[g].size), np.eye(len(groups))[i]) for i, g in enumerate(groups)]
    )
    design = np.column_stack([dummies, d, d**2, d**3])
    solution = np.linalg.lstsq(design, y, rcond=None)[0]
    np.testing.assert_allclose(shape.coef[1:], solution[3:], rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose([offsets[g] for g in groups], solution[:3], rtol=1e-8, atol=1e-9)
