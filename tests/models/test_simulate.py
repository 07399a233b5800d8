"""Simulated devices (docs/method.md §10)."""

import dataclasses

import numpy as np
import pytest

from models.drift import Run
from models.simulate import (
    DeviceSpec,
    quantise,
    simulate_run,
    simulate_runs,
    true_drift,
)


def test_deterministic_for_a_seed():
    a = simulate_runs(n_runs=3, seed=7, axes=("x", "y"))
    b = simulate_runs(n_runs=3, seed=7, axes=("x", "y"))
    for ra, rb in zip(a, b, strict=True):
        assert ra.run_id == rb.run_id
        np.testing.assert_array_equal(ra.t_s, rb.t_s)
        np.testing.assert_array_equal(ra.temperature_c, rb.temperature_c)
        for axis in ("x", "y"):
            np.testing.assert_array_equal(ra.axes[axis], rb.axes[axis])


def test_different_seeds_and_runs_differ():
    a = simulate_runs(n_runs=2, seed=1)
    b = simulate_runs(n_runs=2, seed=2)
    assert not np.array_equal(a[0].axes["x"], b[0].axes["x"])
    assert not np.array_equal(a[0].axes["x"], a[1].axes["x"])  # fresh noise per run
    assert DeviceSpec.from_seed(1) != DeviceSpec.from_seed(2)
    # each axis its own constants
    assert DeviceSpec.from_seed(1, 0) != DeviceSpec.from_seed(1, 1)


def test_shape_units_ids_and_quantisation():
    runs = simulate_runs(n_runs=4, seed=3, axes=("x", "z"), t0_s=5.0)
    assert len(runs) == 4
    for i, r in enumerate(runs):
        assert isinstance(r, Run)
        assert r.run_id == f"sim-3-{i}"
        assert r.t_s.shape == (1024,)
        np.testing.assert_allclose(r.t_s, 5.0 + np.arange(1024))
        assert set(r.axes) == {"x", "z"}
        assert r.temperature_c.shape == (1024,)
        for axis in ("x", "z"):
            lsb = r.axes[axis] / (1000.0 / 1800.0)
            np.testing.assert_allclose(lsb, np.round(lsb), atol=1e-9)
            assert r.drift(axis).std() > 0.5  # mg, not g


def test_reference_and_quantise():
    spec = DeviceSpec(reference_mg=1000.0, lsb_per_g=4096)
    (run,) = simulate_runs(n_runs=1, seed=0, spec=spec)
    assert run.reference_mg == {"x": 1000.0}
    assert abs(np.mean(run.axes["x"]) - 1000.0) < 10.0
    q = run.axes["x"] * 4096 / 1000
    np.testing.assert_allclose(q, np.round(q), atol=1e-9)
    np.testing.assert_allclose(quantise([0.3, 0.6], 1800), [0.5555555555555556, 0.5555555555555556])


def test_defaults_close_to_the_paper():
    # the paper: zero drift up to ~16 mg, raw max 15 mg, std ≈ 2.4 mg over 1024 samples
    for seed in range(3):
        runs = simulate_runs(seed=seed)
        assert len(runs) == 9
        d = np.concatenate([r.drift("x") for r in runs])
        assert 10.0 <= np.abs(d).max() <= 20.0
        assert 1.6 <= d.std() <= 3.5
    spec = DeviceSpec()
    assert (spec.lsb_per_g, spec.b0_mg, spec.warmup_mg, spec.tau_w_s) == (1800, -3, 6, 250)
    assert (spec.sigma_b0_mg, spec.white_mg, spec.rw_mg_per_sqrt_s) == (0.15, 1.5, 0.02)
    assert spec.spike_rate == 0.01 and (spec.spike_min_mg, spec.spike_max_mg) == (5, 12)


def test_spikes_and_white_noise_levels():
    spec = DeviceSpec(gm_sigma_mg=0.0, rw_mg_per_sqrt_s=0.0, temp_coeff_mg_per_c=0.0)
    runs, truth = simulate_runs(n_runs=4, seed=5, spec=spec, n_samples=4096, return_truth=True)
    resid = np.concatenate(
        [r.drift("x") - tr.drift_mg["x"] for r, tr in zip(runs, truth, strict=True)]
    )
    big = np.abs(resid) > 5.0  # spikes are 5..12 mg on top of 1.5 mg white noise
    assert 0.004 < big.mean() < 0.02
    assert 1.3 < np.std(resid[np.abs(resid) < 4.5]) < 1.7


def test_true_drift_matches_runs_without_noise():
    spec = DeviceSpec(
        white_mg=0.0, gm_sigma_mg=0.0, rw_mg_per_sqrt_s=0.0, spike_rate=0.0, lsb_per_g=1e9
    )
    runs, truth = simulate_runs(n_runs=2, seed=4, spec=spec, return_truth=True)
    for r, tr in zip(runs, truth, strict=True):
        np.testing.assert_allclose(r.drift("x"), tr.drift_mg["x"], atol=1e-5)
        expect = true_drift(
            spec,
            r.t_s,
            r.temperature_c,
            b0_mg=tr.b0_mg["x"],
            warmup_mg=tr.warmup_mg["x"],
            tau_w_s=tr.tau_w_s["x"],
        )
        np.testing.assert_allclose(tr.drift_mg["x"], expect)
    # mean device truth: b0 at t = 0, b0 + A far away (no temperature term)
    g = true_drift(spec, [0.0, 1e6])
    np.testing.assert_allclose(g, [-3.0, 3.0])


def test_offset_repeatability_and_shape_jitter():
    def offsets(**kw):
        _, truth = simulate_runs(n_runs=30, seed=9, spec=DeviceSpec(**kw), return_truth=True)
        return np.array([tr.b0_mg["x"] for tr in truth]), np.array(
            [tr.warmup_mg["x"] for tr in truth]
        )

    b0, amp = offsets()
    assert 0.05 < b0.std() < 0.3 and np.all(amp == 6.0)
    b0, amp = offsets(sigma_b0_mg=3.0, A_jitter=0.3)
    assert 1.5 < b0.std() < 5.0
    assert 0.8 < amp.std() < 3.0


def test_overrides_and_validation():
    spec = DeviceSpec.from_seed(11, sigma_b0_mg=2.0, white_mg=0.5)
    assert spec.sigma_b0_mg == 2.0 and spec.white_mg == 0.5
    assert DeviceSpec.from_seed(11) == DeviceSpec.from_seed(11)
    assert dataclasses.replace(DeviceSpec.from_seed(11), sigma_b0_mg=2.0, white_mg=0.5) == spec
    with pytest.raises(TypeError):
        DeviceSpec.from_seed(0, no_such_field=1)
    with pytest.raises(ValueError):
        simulate_runs(n_runs=0)
    runs = simulate_runs(n_runs=2, seed=0, sigma_b0_mg=4.0)
    assert len(runs) == 2


def test_irregular_times_and_no_temperature():
    t = np.cumsum(np.random.default_rng(0).uniform(0.005, 0.02, 500))
    run, truth = simulate_run({"y": DeviceSpec()}, t, seed=1, with_temperature=False)
    assert run.temperature_c is None
    np.testing.assert_array_equal(run.t_s, t)
    assert run.axes["y"].shape == (500,)
    with pytest.raises(ValueError):
        simulate_run({"y": DeviceSpec()}, t[::-1])


def test_thermal_cycle_with_lag_and_hysteresis():
    # A device whose drift follows a lagging element temperature, with a hysteresis loop:
    # the same measured temperature comes with different drift warming and cooling.
    spec = DeviceSpec(
        temp_cycle_c=9.0,
        temp_cycle_s=3600.0,
        temp_lag_s=120.0,
        temp_coeff_mg_per_c=0.3,
        temp_quad_mg_per_c2=0.01,
        temp_hysteresis_mg=1.5,
        temp_hysteresis_rate_c_per_s=2e-3,
        warmup_mg=0.0,
        sigma_b0_mg=0.0,
    )
    runs, truths = simulate_runs(n_runs=2, seed=4, spec=spec, n_samples=7200, return_truth=True)
    temp, drift = runs[0].temperature_c, truths[0].drift_mg["x"]
    assert np.ptp(temp) > 16.0  # the cycle is measured
    assert not np.array_equal(runs[0].temperature_c, runs[1].temperature_c)  # phase per run
    rate = np.gradient(temp, runs[0].t_s)
    middle = np.abs(temp - 26.0) < 1.0  # around T₀ + ΔT, on both slopes
    warming = drift[middle & (rate > 0.005)].mean()
    cooling = drift[middle & (rate < -0.005)].mean()
    assert abs(cooling - warming) > 1.0  # lag and hysteresis open the loop
    # without them, a function of temperature alone
    plain = dataclasses.replace(spec, temp_lag_s=0.0, temp_hysteresis_mg=0.0, temp_noise_c=0.0)
    (run,), (truth,) = simulate_runs(
        n_runs=1, seed=4, spec=plain, n_samples=7200, return_truth=True
    )
    d = run.temperature_c - plain.temp0_c
    np.testing.assert_allclose(truth.drift_mg["x"], plain.b0_mg + 0.3 * d + 0.01 * d * d)
