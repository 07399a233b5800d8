"""DriftModel: fit, compensate, anchoring, temperature, several axes, artifacts."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import pytest

from models.drift import DriftModel, Run
from models.simulate import simulate_runs
from models.units import from_mg, to_mg


@pytest.fixture(scope="module")
def paper_runs():
    return simulate_runs(n_runs=9, seed=3, return_truth=True)


@pytest.fixture(scope="module")
def fitted(paper_runs):
    runs, _ = paper_runs
    return DriftModel(method="paper").fit(runs[:8])


def test_fit_selects_sigma_and_freezes_thresholds(fitted):
    assert fitted.axes_ == ["x"]
    assert fitted.features_ == ["t"]
    assert fitted.level_ == 6
    assert fitted.sigma_["x"] > 0
    assert fitted.threshold_["x"] > 0
    assert fitted.noise_sigma_["x"] > 0
    assert len(fitted.cv_curve_["x"]["sigma"]) == len(fitted.cv_curve_["x"]["rms_mg"]) > 5
    assert fitted.training_runs_ == [f"sim-3-{i}" for i in range(8)]


def test_compensation_removes_most_of_the_true_drift(paper_runs, fitted):
    runs, truths = paper_runs
    run, truth = runs[8], truths[8]
    out = fitted.compensate(run.t_s, run.axes)["x"] - run.reference_mg["x"]
    true = truth.drift_mg["x"]
    rms_drift = np.sqrt(np.mean(true**2))
    rms_model_error = np.sqrt(np.mean((fitted.predict_drift("x", run.t_s) - true) ** 2))
    assert rms_model_error < 0.35 * rms_drift
    # The output keeps the white noise but loses the drift: its mean is near zero.
    assert abs(np.mean(out)) < 0.3 * abs(np.mean(run.drift("x")))


def test_batch_denoise_lowers_the_std(paper_runs, fitted):
    run = paper_runs[0][8]
    plain = fitted.compensate(run.t_s, run.axes)["x"]
    denoised = fitted.compensate(run.t_s, run.axes, denoise="batch")["x"]
    assert np.std(denoised) < 0.6 * np.std(plain)


def test_predict_drift_is_shape_plus_offset(fitted):
    t = np.linspace(0, 1000, 50)
    shape = fitted.drift_shape("x", t)
    assert np.array_equal(fitted.predict_drift("x", t), shape + fitted.anchor_offset_mg_["x"])
    exact = fitted.shapes_["x"].grnn.predict(t[:, None])
    assert np.array_equal(fitted.drift_shape("x", t, exact=True), exact)
    assert np.max(np.abs(shape - exact)) < 1e-6


def test_artifact_round_trip_is_exact(paper_runs, fitted):
    run = paper_runs[0][8]
    blob = fitted.to_bytes()
    loaded = DriftModel.from_bytes(blob)
    a = fitted.compensate(run.t_s, run.axes, denoise="batch")
    b = loaded.compensate(run.t_s, run.axes, denoise="batch")
    assert np.array_equal(a["x"], b["x"])
    assert loaded.summary() == fitted.summary()
    with np.load(io.BytesIO(blob), allow_pickle=False) as npz:  # never unpickles
        assert "header" in npz.files


def test_corrupt_or_foreign_artifacts_are_refused(fitted):
    blob = bytearray(fitted.to_bytes())
    with pytest.raises(ValueError, match="not a drift-model artifact"):
        DriftModel.from_bytes(b"not an npz")
    blob[len(blob) // 2] ^= 0xFF
    with pytest.raises(ValueError):
        DriftModel.from_bytes(bytes(blob))


def test_anchoring_follows_a_non_repeating_turn_on_offset():
    runs = simulate_runs(n_runs=7, seed=11, sigma_b0_mg=4.0)
    train, val = runs[:6], runs[6]
    plain = DriftModel(method="paper", sigma=80.0).fit(train)
    anchored = DriftModel(method="paper", sigma=80.0, anchor_s=60.0).fit(train)
    err_plain = plain.compensate(val.t_s, val.axes)["x"] - val.reference_mg["x"]
    err_anchor = anchored.compensate(val.t_s, val.axes, anchor_s=60.0)["x"] - val.reference_mg["x"]
    late = (val.t_s - val.t_s[0]) >= 60.0
    assert abs(np.mean(err_anchor[late])) < abs(np.mean(err_plain[late]))


def test_anchor_window_uses_the_training_mean_offset():
    runs = simulate_runs(n_runs=4, seed=5, sigma_b0_mg=2.0)
    model = DriftModel(method="paper", sigma=50.0, anchor_s=30.0).fit(runs[:3])
    run = runs[3]
    out = model.compensate(run.t_s, run.axes, anchor_s=30.0)["x"]
    shape = model.drift_shape("x", run.t_s)
    x = run.axes["x"]
    win = (run.t_s - run.t_s[0]) < 30.0
    assert np.array_equal(out[win], x[win] - shape[win] - model.anchor_offset_mg_["x"])
    # the device's own offset is its mean drift over the window, as each training run's was
    # (the shape of time is learnt relative to it)
    own = np.mean(x[win] - model.reference_mg_["x"])
    assert np.allclose(out[~win], x[~win] - shape[~win] - own, rtol=0, atol=1e-12)


def test_temperature_feature_needs_temperature():
    runs = simulate_runs(n_runs=3, seed=2, n_samples=256)
    model = DriftModel(method="paper", sigma=5.0, features=["t", "temperature"]).fit(runs)
    assert model.has_temperature_
    run = runs[0]
    with pytest.raises(ValueError, match="temperature"):
        model.compensate(run.t_s, run.axes)
    out = model.compensate(run.t_s, run.axes, temperature_c=run.temperature_c)
    assert np.all(np.isfinite(out["x"]))
    no_temp = simulate_runs(n_runs=2, seed=2, n_samples=256, with_temperature=False)
    with pytest.raises(ValueError, match="temperature"):
        DriftModel(method="paper", sigma=5.0, features=["temperature"]).fit(no_temp)


def test_three_axes_in_one_model():
    runs = simulate_runs(n_runs=3, seed=4, n_samples=512, axes=("x", "y", "z"))
    model = DriftModel(method="paper", sigma=40.0).fit(runs)
    assert model.axes_ == ["x", "y", "z"]
    out = model.compensate(runs[0].t_s, runs[0].axes)
    assert set(out) == {"x", "y", "z"}
    only_z = DriftModel(method="paper", sigma=40.0, axes=["z"]).fit(runs)
    assert only_z.axes_ == ["z"]


def _run(t, x, **kw):
    return Run(t_s=np.asarray(t, float), axes={"x": np.asarray(x, float)}, **kw)


@pytest.mark.parametrize(
    ("runs", "match"),
    [
        ([], "at least one training run"),
        ([_run(np.arange(100), np.r_[np.nan, np.zeros(99)])], "NaN"),
        ([_run(np.arange(100), np.r_[np.inf, np.zeros(99)])], "NaN or infinite"),
        ([_run(np.arange(100), np.zeros(99))], "values for 100 timestamps"),
        (
            [_run(np.r_[0, 2, 1, np.arange(3, 100)], np.random.default_rng(0).normal(size=100))],
            "strictly increasing",
        ),
        ([_run(np.arange(8), np.random.default_rng(0).normal(size=8))], "samples"),
        ([_run(np.arange(200), np.full(200, 3.0))], "constant"),
    ],
)
def test_degenerate_training_input_is_a_clear_value_error(runs, match):
    with pytest.raises(ValueError, match=match):
        DriftModel().fit(runs)


@pytest.mark.parametrize(
    ("params", "match"),
    [
        ({"features": []}, "features"),
        ({"features": ["t", "humidity"]}, "features"),
        ({"sigma": -1.0}, "sigma"),
        ({"sigma": "best"}, "sigma"),
        ({"anchor_s": 0.0}, "anchor_s"),
        ({"axes": ["w"]}, "axes"),
        ({"axes": ["y"]}, "missing"),
    ],
)
def test_bad_parameters_are_refused_at_fit(params, match):
    runs = simulate_runs(n_runs=2, seed=1, n_samples=128)
    with pytest.raises(ValueError, match=match):
        DriftModel(**params).fit(runs)


def test_compensate_validates_its_input(fitted):
    t = np.arange(10.0)
    with pytest.raises(ValueError, match="strictly increasing"):
        fitted.compensate(t[::-1], {"x": np.zeros(10)})
    with pytest.raises(ValueError, match="values for 10"):
        fitted.compensate(t, {"x": np.zeros(9)})
    with pytest.raises(ValueError, match="no axis"):
        fitted.compensate(t, {"y": np.zeros(10)})
    with pytest.raises(ValueError, match="NaN"):
        fitted.compensate(t, {"x": np.r_[np.nan, np.zeros(9)]})


def test_unfitted_model_says_so():
    with pytest.raises(ValueError, match="not fitted"):
        DriftModel().compensate([0.0], {"x": [0.0]})


@pytest.mark.parametrize("unit", ["g", "mg", "m/s2", "lsb"])
def test_units_round_trip(unit):
    values = np.array([-1.5, 0.0, 0.25, 3.0])
    lsb = 4096.0 if unit == "lsb" else None
    assert np.allclose(from_mg(to_mg(values, unit, lsb), unit, lsb), values, rtol=1e-15)


def test_unit_factors():
    assert to_mg([1.0], "g")[0] == 1000.0
    assert np.isclose(to_mg([9.80665], "m/s2")[0], 1000.0)
    assert to_mg([1800.0], "lsb", 1800.0)[0] == 1000.0
    with pytest.raises(ValueError, match="lsb_per_g"):
        to_mg([1.0], "lsb")
    with pytest.raises(ValueError, match="unknown unit"):
        to_mg([1.0], "furlong")


def test_single_run_is_validated_on_interleaved_folds():
    # docs/method.md §7, "One run": short blocks dealt round-robin to five folds.
    run = simulate_runs(n_runs=1, seed=9, n_samples=1024)[0]
    model = DriftModel(method="paper").fit([run])
    assert model.selection_["x"]["scheme"] == "interleaved-5"
    assert np.isfinite(model.sigma_["x"]) and model.sigma_["x"] > 0
    auto = DriftModel(anchor_s=30.0).fit([run])
    assert auto.selection_["x"]["scheme"] == "interleaved-5"
    assert not auto.anchored_["x"]  # one power-on says nothing of the offset's repeatability
    # nor of whether its course in time repeats: no shape of time stands on its ladder
    assert auto.choice_["x"] in ("identity", "constant")
    assert any("single run" in note for note in auto.notes_)


def test_anchored_cubic_takes_the_offset_the_shape_leaves_in_the_window():
    # ArduPilot's form: a cubic without constant, one offset per run; a new power-on's own
    # offset is the mean of what the cubic leaves in its first W s.
    runs = simulate_runs(
        n_runs=4, seed=6, n_samples=2000, sigma_b0_mg=3.0, temp_rise_c=12.0, tau_t_s=400.0
    )
    model = DriftModel(method="cubic", anchor_s=60.0).fit(runs[:3])
    assert model.choice_["x"] == "anchored_cubic_temperature" and model.anchored_["x"]
    cubic = model.shapes_["x"]
    assert cubic.kind == "polynomial" and cubic.degree == 3 and cubic.coef[0] == 0.0
    run = runs[3]
    out = model.compensate(run.t_s, run.axes, run.temperature_c, anchor_s=60.0)["x"]
    shape = cubic.polynomial(run.temperature_c)
    win = (run.t_s - run.t_s[0]) < 60.0
    x = run.axes["x"]
    own = np.mean(x[win] - model.reference_mg_["x"] - shape[win])
    np.testing.assert_allclose(out[~win], x[~win] - shape[~win] - own, rtol=0, atol=1e-12)
    np.testing.assert_allclose(out[win], x[win] - shape[win] - model.anchor_offset_mg_["x"])
    # the PX4 form instead predicts the drift itself, offset included
    px4 = DriftModel(method="cubic").fit(runs[:3])
    assert px4.choice_["x"] == "cubic_temperature" and not px4.anchored_["x"]
    with pytest.raises(ValueError, match="GRNN on temperature"):
        DriftModel(method="paper", features=["temperature"], anchor_s=60.0).fit(runs[:3])


FIXTURES = Path(__file__).resolve().parents[1] / "fixtures" / "artifacts-v2"


@pytest.mark.parametrize("name", ["paper", "anchored", "offset", "cubic", "anchored_cubic"])
def test_versions_of_the_earlier_artifact_schema_compensate_as_they_did(name):
    """Versions are immutable: an artifact written by the second schema (before shapes were
    classes, kept in tests/fixtures/artifacts-v2 with what it answered then) loads and
    compensates the same samples exactly as it did."""
    expected = json.loads((FIXTURES / "expected.json").read_text())[name]
    model = DriftModel.from_bytes((FIXTURES / f"{name}.npz").read_bytes())
    assert model.choice_["x"] == expected["choice"]
    temp = expected["temperature_c"] if model.has_temperature_ else None
    out = model.compensate(
        expected["t_s"], {"x": expected["x"]}, temperature_c=temp, anchor_s=expected["anchor_s"]
    )["x"]
    np.testing.assert_allclose(out, expected["compensated"], rtol=0, atol=1e-9)
    again = DriftModel.from_bytes(model.to_bytes())  # and round-trips in this schema
    np.testing.assert_array_equal(
        again.compensate(
            expected["t_s"], {"x": expected["x"]}, temperature_c=temp, anchor_s=expected["anchor_s"]
        )["x"],
        out,
    )
