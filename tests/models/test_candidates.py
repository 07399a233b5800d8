"""The ladders of nested candidates (models.candidates, models.selection): every richer rung
contains the simpler one as a limit; no fold sees its held-out run; no axis is served
worse than raw; soaks get the degree they support."""

from __future__ import annotations

import gc
import weakref

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from models.candidates import ANCHORED_LADDER, CANDIDATES, LADDER
from models.drift import DriftModel, Run
from models.evaluation import fit_and_evaluate, row
from models.folds import residual
from models.selection import AxisEngine, SelectionConfig
from models.simulate import DeviceSpec, simulate_runs

#: σ (s) far beyond any run here: the GRNN is flat.
FLAT = 1e12
LIMIT_MG = 1e-9


def test_every_candidate_stands_on_a_ladder():
    assert set(LADDER) | set(ANCHORED_LADDER) == set(CANDIDATES)
    assert LADDER[0] == "identity" and ANCHORED_LADDER[0] == "offset_only_anchor"
    assert all(CANDIDATES[n].anchored for n in ANCHORED_LADDER[:7])
    assert not any(CANDIDATES[n].anchored for n in LADDER)


def _engine(runs, **config) -> AxisEngine:
    return AxisEngine(runs, "x", SelectionConfig(**config), nested=True)


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 10_000),
    n_runs=st.integers(3, 5),
    spread=st.floats(0.0, 4.0),
    anchor_s=st.sampled_from([5.0, 30.0]),
)
def test_each_richer_rung_contains_the_simpler_as_a_limit(seed, n_runs, spread, anchor_s):
    """At σ → ∞ the paper's GRNN is the constant offset, the anchored GRNN the anchored
    constant and the anchored GRNN less its window mean offset-only anchoring; the anchored
    constant at 0 is offset-only anchoring; a polynomial whose top coefficient is 0 is the
    degree below, and the anchored polynomial at 0 is offset-only (its offset rule then
    gives offset-only's offsets): each to 1e-9 mg."""
    spec = DeviceSpec(sigma_b0_mg=spread, temp_rise_c=12.0, tau_t_s=150.0)
    runs = simulate_runs(n_runs, seed=seed, spec=spec, n_samples=256)
    flat = _engine(runs, sigma=FLAT, anchor_s=anchor_s, min_temperature_span_c=1.0)
    plain = _engine(runs, sigma=FLAT, min_temperature_span_c=1.0)
    for unit in range(n_runs):
        for level in (None, (unit + 1) % n_runs):
            if level == unit:
                continue
            paper = plain.values("paper", unit, level)
            constant = plain.values("constant", unit, level)
            np.testing.assert_allclose(paper, constant, rtol=0, atol=LIMIT_MG)
            anchored = flat.series("anchored", unit, level)
            anchored_constant = flat.series("anchored_constant", unit, level)
            np.testing.assert_allclose(anchored, anchored_constant, rtol=0, atol=LIMIT_MG)
            # §7's form, the shape less its own window mean: flat, it is offset-only
            shape = flat.series("anchored_shape", unit, level)
            offset_only = flat.series("offset_only_anchor", unit, level)
            np.testing.assert_allclose(shape, offset_only, rtol=0, atol=LIMIT_MG)
    u = flat.units[0]
    zeros = np.zeros(u.t.shape)
    others = list(range(1, n_runs))
    offset_only = flat.series("offset_only_anchor", 0, None)
    at_zero = residual(u, zeros, True, flat.mean_offset("offset_only_anchor", others, None))
    np.testing.assert_allclose(offset_only, at_zero, rtol=0, atol=LIMIT_MG)
    # the polynomial's rule (what the shape leaves) with no shape is offset-only's rule
    after_shape = residual(
        u, zeros, True, flat.mean_offset("offset_only_anchor", others, None), True
    )
    np.testing.assert_array_equal(after_shape, at_zero)
    # the constant is the polynomial of degree 0, and each degree at a zero top coefficient
    # is the one below
    search = plain._searches["linear_temperature"]
    poly0 = search._sums.fit(others, 0)
    assert abs(poly0.coef[0] - plain.values("constant", 0, None)[0]) < LIMIT_MG
    for degree in (1, 2, 3):
        lower = search._sums.fit([0, 1, 2], degree - 1)
        padded = type(lower)((*lower.coef, 0.0), lower.t_ref, lower.t_min, lower.t_max)
        temps = np.linspace(lower.t_min - 5, lower.t_max + 5, 50)
        np.testing.assert_allclose(
            padded.polynomial(temps), lower.polynomial(temps), rtol=0, atol=LIMIT_MG
        )


def _figures(engine: AxisEngine, level) -> dict:
    """Every training-side figure of a level: each rung's fold errors and σ, the choice
    and its evidence, the fitted shapes at the training units' samples and their offsets."""
    out = {"choice": engine.choose(level).name, "ladder": engine.ladder(level)}
    train = engine.train_units(level)
    for name in engine.ladder(level):
        errors = engine.errors(name, level)
        out[f"{name}.errors"] = None if errors is None else list(errors)
        out[f"{name}.sigma"] = engine.sigma(name, level)
        values = [engine._searches[name].values(r, train, slice(None), level) for r in train]
        out[f"{name}.fit"] = np.concatenate(values).tolist()
        if CANDIDATES[name].anchored:
            out[f"{name}.offset"] = engine.mean_offset(name, train, level)
    return out


def _assert_same(first: dict, second: dict) -> None:
    assert first.keys() == second.keys()
    for key, a in first.items():
        b = second[key]
        if isinstance(a, str | type(None)) or (isinstance(a, list) and a and isinstance(a[0], str)):
            assert a == b, key
        else:
            # equal up to the FFT's rounding of the all-runs sums a fold's are taken from;
            # a search on (t, temperature) bins every unit on one lattice, whose extent in
            # temperature the held-out run's readings set: its binning moves by 1e-8
            rtol = 1e-6 if key.startswith("temperature.") else 1e-9
            a, b = np.asarray(a, float), np.asarray(b, float)
            np.testing.assert_allclose(a, b, rtol=rtol, atol=1e-9, err_msg=key)


@pytest.mark.parametrize("anchor_s", [None, 60.0])
def test_no_training_side_figure_of_a_fold_moves_with_its_held_out_run(anchor_s):
    """Changing the held-out run after its window moves nothing its fold's training side
    computes: σ grids and searches, which rungs qualify, errors, fits, offsets, the choice."""
    spec = DeviceSpec(sigma_b0_mg=2.0, temp_rise_c=14.0, tau_t_s=300.0)
    runs = simulate_runs(5, seed=31, spec=spec, n_samples=600)
    k = 2
    held = runs[k]
    after = (held.t_s - held.t_s[0]) >= 60.0
    rng = np.random.default_rng(0)
    x = held.axes["x"].copy()
    x[after] += 10.0 + rng.normal(0.0, 4.0, int(after.sum()))  # another power-on, after all
    temp = held.temperature_c.copy()
    temp[after] += 9.0  # hotter too: the temperature span of all runs moves
    changed = list(runs)
    changed[k] = Run(held.t_s, {"x": x}, held.reference_mg, temp, held.run_id)
    config = {"anchor_s": anchor_s, "min_temperature_span_c": 10.0}
    first, second = _engine(runs, **config), _engine(changed, **config)
    _assert_same(_figures(first, k), _figures(second, k))
    # ... while the choice made on every run does see it
    assert _figures(first, None) != _figures(second, None)


def test_the_held_out_window_is_compensated_with_the_training_runs_offset():
    """Inside its window a held-out run gets the training runs' mean offset, as a stream
    does (its own is not known yet): shifting its window moves its window's residual by the
    shift exactly."""
    runs = simulate_runs(5, seed=8, spec=DeviceSpec(sigma_b0_mg=3.0), n_samples=600)
    k = 1
    held = runs[k]
    window = (held.t_s - held.t_s[0]) < 60.0
    shifted = list(runs)
    x = held.axes["x"].copy()
    x[window] += 7.0
    shifted[k] = Run(held.t_s, {"x": x}, held.reference_mg, held.temperature_c, held.run_id)
    a, b = _engine(runs, anchor_s=60.0), _engine(shifted, anchor_s=60.0)
    for name in ("offset_only_anchor", "anchored_constant", "anchored"):
        ra, rb = a.series(name, k, k), b.series(name, k, k)
        # the window's denoised drift moved by about 7 mg (denoising mixes a little across
        # its edge), its offset not at all
        moved = (rb - b.units[k].dn) - (ra - a.units[k].dn)
        np.testing.assert_allclose(moved[window], 0.0, atol=1e-9)


def test_anchor_s_must_be_shorter_than_every_run():
    runs = simulate_runs(3, seed=1, n_samples=100)
    with pytest.raises(ValueError, match="shorter than every run"):
        DriftModel(anchor_s=99.0).fit(runs)
    with pytest.raises(ValueError, match="shorter than every run"):
        DriftModel(anchor_s=50.0).fit(runs[:2], validation_run=simulate_runs(1, n_samples=40)[0])
    DriftModel(anchor_s=98.0, sigma=20.0).fit(runs)  # shorter than the 99 s of each run


def test_an_axis_worse_than_raw_serves_identity_and_the_others_keep_theirs():
    """x: a bias that only wanders under heavy white noise, with a one-sample anchor window
    (its own offset is one noisy sample): every anchored rung is worse than raw, so x serves
    identity and says why. y: a warm-up that repeats beside offsets that do not: anchoring
    pays. One version, both axes."""
    x = DeviceSpec(b0_mg=0.0, sigma_b0_mg=0.0, warmup_mg=0.0, rw_mg_per_sqrt_s=0.01,
                   white_mg=3.0, spike_rate=0.0)  # fmt: skip
    y = DeviceSpec(sigma_b0_mg=4.0, white_mg=0.5, spike_rate=0.0)
    runs = simulate_runs(6, seed=4, spec={"x": x, "y": y}, n_samples=512, axes=("x", "y"))
    model = DriftModel(anchor_s=1.0)
    metrics = fit_and_evaluate(model, runs)
    served_x = metrics["axes"]["x"]["served"]
    assert model.choice_["x"] == "identity" and served_x["choice"] == "identity"
    assert "not made worse" in served_x["reason"] and served_x.get("instead_of") != "identity"
    assert metrics["axes"]["x"]["gate"]["passed"]
    assert model.anchored_["y"] and model.choice_["y"] != "identity"
    loro = metrics["axes"]["y"]["loro"]
    assert row(loro, model.choice_["y"])["rms"] < row(loro, "wp_denoised")["rms"]


# ------------------------------------------------------------------------------ soaks

SOAKS = [10.0, 22.0, 35.0, 28.0]


def _soak_runs(rise_c: float, seed: int = 7):
    spec = DeviceSpec(temp_coeff_mg_per_c=0.2, temp0_c=22.0, temp_rise_c=rise_c,
                      tau_t_s=300.0, temp0_jitter_c=0.0, warmup_mg=0.5, sigma_b0_mg=0.3,
                      rw_mg_per_sqrt_s=0.002, white_mg=1.0, spike_rate=0.0)  # fmt: skip
    return simulate_runs(4, seed=seed, spec=spec, n_samples=600, ambient_c=SOAKS)


def test_soaks_at_four_temperatures_serve_a_polynomial_in_temperature():
    """Four runs, each soaked at one temperature (0.2 mg/°C): a cubic cannot be learnt from
    the three soaks of a fold, a line can; without an anchor the device gets a polynomial
    in temperature."""
    model = DriftModel()
    metrics = fit_and_evaluate(model, _soak_runs(rise_c=0.0))
    assert model.choice_["x"] in ("linear_temperature", "quadratic_temperature")
    assert model.shapes_["x"].kind == "polynomial" and model.shapes_["x"].coef[1] > 0.1
    entry = metrics["axes"]["x"]
    assert row(entry["loro"], model.choice_["x"])["rms"] < row(entry["loro"], "wp_denoised")["rms"]
    fold_ladders = {
        c["fold"]: [n for n in c.get("candidates", {}) if n.endswith("_temperature")]
        for c in entry["loro"]["choices"]
    }
    # three soak temperatures in a fold: at most a quadratic qualifies
    assert all("cubic_temperature" not in ladder for ladder in fold_ladders.values())


@pytest.mark.parametrize("anchor_s", [None, 60.0])
def test_a_named_cubic_on_soaks_trains_or_says_what_the_runs_support(anchor_s):
    """Four soaks support a cubic, but a fold's three do not: the evaluation goes on without
    that fold's row. Three soaks support a quadratic at most, and the fit says so."""
    runs = _soak_runs(rise_c=0.0)
    model = DriftModel(method="cubic", anchor_s=anchor_s)
    if anchor_s is None:
        metrics = fit_and_evaluate(model, runs)
        assert model.choice_["x"] == "cubic_temperature"
        loro = metrics["axes"]["x"]["loro"]
        assert all(np.isfinite(r["rms"]) for fold in loro["folds"] for r in fold["rows"])
    else:  # the anchored form learns from what varies within each run: nothing here
        with pytest.raises(ValueError, match="do not vary within each run"):
            fit_and_evaluate(model, runs)
    three = "support a polynomial of degree 2 at most" if anchor_s is None else "do not vary"
    with pytest.raises(ValueError, match=three):
        fit_and_evaluate(DriftModel(method="cubic", anchor_s=anchor_s), runs[:3])


@pytest.mark.parametrize("rise_c", [0.0, 3.0])
def test_soaks_train_with_an_anchor(rise_c):
    """The same soaks with an anchor window: it trains (no anchored polynomial can be learnt
    from runs whose temperature does not vary within them; with self-heating it can), and
    serves what its own folds show best, never worse than raw."""
    runs = _soak_runs(rise_c)
    model = DriftModel(anchor_s=60.0)
    metrics = fit_and_evaluate(model, runs)
    entry = metrics["axes"]["x"]
    anchored_poly = [n for n in entry["eligible"] if n.startswith("anchored_") and "temp" in n]
    assert bool(anchored_poly) == (rise_c > 0)
    served = model.choice_["x"]
    assert row(entry["loro"], served)["rms"] <= row(entry["loro"], "wp_denoised")["rms"]
    assert entry["gate"]["passed"]
    out = model.compensate(runs[0].t_s, runs[0].axes, runs[0].temperature_c, anchor_s=60.0)
    assert np.all(np.isfinite(out["x"]))


def test_with_an_anchor_a_temperature_that_varies_within_runs_serves_the_anchored_polynomial():
    """Chamber ramps of different rates from one power-on to the next: the drift follows
    temperature, not time, so neither the anchored constant nor the anchored GRNN on time
    can learn it; ArduPilot's form can."""
    spec = DeviceSpec(temp_coeff_mg_per_c=0.3, temp_rise_c=0.0, temp_cycle_c=8.0,
                      temp_cycle_s=2400.0, temp0_c=20.0, sigma_b0_mg=3.0, warmup_mg=0.0,
                      rw_mg_per_sqrt_s=0.002, white_mg=0.5, spike_rate=0.0)  # fmt: skip
    runs = simulate_runs(6, seed=13, spec=spec, n_samples=2400)
    model = DriftModel(anchor_s=60.0)
    metrics = fit_and_evaluate(model, runs)
    assert model.choice_["x"].startswith("anchored_") and model.choice_["x"].endswith(
        "_temperature"
    )
    loro = metrics["axes"]["x"]["loro"]
    assert row(loro, model.choice_["x"])["rms"] < 0.5 * row(loro, "anchored_constant")["rms"]


def test_an_engine_is_freed_when_released_not_at_the_next_cycle_collection():
    # An axis's engine weighs hundreds of MB on long runs: a reference cycle inside it would
    # keep every axis's engine of a fit alive at once (a 6 × 1 M-sample fit peaked at 2.5 GiB
    # instead of 1.3). With time and temperature, every GRNN lattice and search is built.
    runs = simulate_runs(3, seed=4, n_samples=400, axes=("x",))
    gc.collect()
    gc.disable()
    try:
        engine = _engine(runs, anchor_s=20.0)
        assert engine._lattices, "no GRNN lattice was built: the test checks nothing"
        refs = [weakref.ref(x) for x in (engine, *engine._lattices.values())]
        del engine
        assert [r() for r in refs] == [None] * len(refs)
    finally:
        gc.enable()
