"""Table 1 and friends (docs/method.md §9)."""

import argparse
import contextlib
import io
import json
import math
import re

import allantools
import numpy as np
import pytest

from bench.data import MPU6050_SAMPLE, larger_set
from models import evaluation as ev
from models.drift import DriftModel, Run
from models.selection import AxisEngine, choose
from models.simulate import DeviceSpec, simulate_runs
from models.wavelet import wp_denoise
from service.cli import evaluate as cli_evaluate

BASE_ROWS = (
    "raw",
    "wp_denoised",
    "grnn_only",
    "least_squares",
    "paper",
    "paper_no_output_denoise",
    "constant",
)


def _finite_rows(rows):
    for r in rows:
        for k in ("max_abs", "mean", "std", "rms"):
            assert isinstance(r[k], float) and math.isfinite(r[k]), (r["name"], k)


# --------------------------------------------------------------------------- metrics


def test_metrics_population_std_and_max_abs():
    x = np.array([1.0, -3.0, 2.0, 4.0])
    m = ev.metrics(x)
    assert m["max_abs"] == 4.0
    assert m["mean"] == 1.0
    assert m["std"] == pytest.approx(np.sqrt(np.mean((x - 1.0) ** 2)))
    assert m["std"] != pytest.approx(np.std(x, ddof=1))
    assert m["rms"] == pytest.approx(np.sqrt(np.mean(x**2)))


def test_reductions_formula_and_zero_raw():
    raw = {"max_abs": 10.0, "mean": -2.0, "std": 4.0, "rms": 6.0}
    comp = {"max_abs": 2.5, "mean": 0.5, "std": 5.0, "rms": 3.0}
    r = ev.reductions(comp, raw)
    assert r["max_reduction_pct"] == pytest.approx(75.0)
    assert r["mean_reduction_pct"] == pytest.approx(75.0)  # |mean| is compared
    assert r["std_reduction_pct"] == pytest.approx(-25.0)
    assert r["rms_reduction_pct"] == pytest.approx(50.0)
    zero = ev.reductions(comp, {"max_abs": 0.0, "mean": 0.0, "std": 0.0, "rms": 0.0})
    assert zero == {
        "max_reduction_pct": None,
        "mean_reduction_pct": None,
        "std_reduction_pct": None,
        "rms_reduction_pct": None,
    }


# --------------------------------------------------------------------------- Allan


def test_allan_matches_allantools_and_too_long_is_none():
    x = np.random.default_rng(1).standard_normal(500)
    a = ev.allan_deviation(x, 2.0, taus=(1.0, 10.0, 100.0, 200.0))
    for tau in (1.0, 10.0, 100.0):
        _, adev, _, _ = allantools.oadev(x, rate=2.0, data_type="freq", taus=[tau])
        assert a[f"{tau:g}"] == pytest.approx(float(adev[0]), rel=1e-12)
    assert a["200"] is None  # m = 400 > (N − 1) / 2
    assert ev.allan_deviation(x, 2.0, taus=(0.1,))["0.1"] is None  # m < 1
    # white noise: ADEV(τ) ≈ σ / sqrt(τ·rate)
    y = np.random.default_rng(2).standard_normal(20000)
    assert ev.allan_deviation(y, 1.0)["10"] == pytest.approx(1 / np.sqrt(10), rel=0.15)


# --------------------------------------------------------------------------- tables


@pytest.fixture(scope="module")
def paper_reports():
    out = {}
    for seed in (0, 1, 2):
        runs = simulate_runs(seed=seed, with_temperature=seed == 0)
        out[seed] = ev.evaluate_model_version(runs[:8], {}, ["x"], validation_run=runs[8])
    return out


def test_rows_order_names_and_anchor(paper_reports):
    entry = paper_reports[0]["axes"]["x"]
    tab = entry["validation"]
    names = [r["name"] for r in tab["rows"]]
    assert names == [*BASE_ROWS, "auto"]  # the runs span under 10 °C: no temperature rows
    assert any("under 10 °C" in n for n in entry["notes"])
    assert tab["anchor_s"] is None  # no anchor window: no anchored rows
    assert any("only with anchor_s" in n for n in entry["notes"])
    _finite_rows(tab["rows"])
    raw = ev.row(tab, "raw")
    for r in tab["rows"]:
        expect = ev.reductions(r, raw)
        for k, v in expect.items():
            assert r[k] == pytest.approx(v)
    assert ev.row(tab, "auto")["choice"] == entry["served"]["choice"]
    no_temp = paper_reports[1]["axes"]["x"]
    assert any("not every run carries temperature" in n for n in no_temp["notes"])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_paper_beats_raw_wp_grnn_and_least_squares(paper_reports, seed):
    tab = paper_reports[seed]["axes"]["x"]["validation"]
    paper = ev.row(tab, "paper")
    for other in ("raw", "wp_denoised", "grnn_only", "least_squares"):
        o = ev.row(tab, other)
        assert paper["std"] < o["std"], other
        assert paper["max_abs"] < o["max_abs"], other


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_auto_serves_the_paper_on_a_paper_like_device(paper_reports, seed):
    # the warm-up repeats from one power-on to the next: a shape is worth serving
    entry = paper_reports[seed]["axes"]["x"]
    assert entry["served"]["choice"] == "paper"
    assert all(c["choice"] == "paper" for c in entry["loro"]["choices"])
    assert entry["gate"]["passed"]


def test_paper_row_is_the_models_compensation():
    runs = simulate_runs(n_runs=4, seed=3, n_samples=512)
    params = {"method": "paper", "sigma": 40.0}
    tab = ev.evaluate_model_version(runs[:3], params, ["x"], validation_run=runs[3])
    tab = tab["axes"]["x"]["validation"]
    model = DriftModel(**params, axes=["x"]).fit(runs[:3])
    v = runs[3]
    shape = model.drift_shape("x", v.t_s, exact=True)
    denoised = wp_denoise(v.drift("x")).signal
    assert ev.row(tab, "paper")["std"] == pytest.approx(np.std(denoised - shape), rel=1e-9)
    assert ev.row(tab, "paper_no_output_denoise")["mean"] == pytest.approx(
        np.mean(v.drift("x") - shape), rel=1e-9
    )
    ls = np.polynomial.Polynomial.fit(
        np.concatenate([r.t_s for r in runs[:3]]),
        np.concatenate([r.drift("x") for r in runs[:3]]),
        3,
    )
    assert ev.row(tab, "least_squares")["std"] == pytest.approx(np.std(v.drift("x") - ls(v.t_s)))


def test_anchored_row_is_the_models_anchored_compensation():
    runs = simulate_runs(n_runs=4, seed=8, n_samples=512, sigma_b0_mg=3.0)
    params = {"method": "paper", "sigma": 40.0, "anchor_s": 30.0}
    tab = ev.evaluate_model_version(runs[:3], params, ["x"], validation_run=runs[3])
    tab = tab["axes"]["x"]["validation"]
    model = DriftModel(**params, axes=["x"]).fit(runs[:3])
    v = runs[3]
    comp = model.compensate(v.t_s, {"x": v.axes["x"]}, anchor_s=30.0, exact=True)["x"]
    # the row is output-denoised: the model's compensation of the denoised input
    noise = v.axes["x"] - (wp_denoise(v.drift("x")).signal + v.reference_mg["x"])
    expected = comp - noise - v.reference_mg["x"]
    assert ev.row(tab, "anchored")["rms"] == pytest.approx(
        float(np.sqrt(np.mean(expected**2))), rel=1e-9
    )


def test_offset_only_anchor_beats_paper_when_offset_does_not_repeat():
    # turn-on offset scatter (σ_b0 = 5 mg) dominates a small warm-up (1 mg): the run's own
    # offset is worth more than any drift learnt across power-ons, and with an anchor
    # window the automatic choice finds it.
    spec = DeviceSpec(sigma_b0_mg=5.0, warmup_mg=1.0)
    for seed in (0, 1):
        runs = simulate_runs(n_runs=6, seed=seed, spec=spec, n_samples=512, with_temperature=False)
        entry = ev.evaluate_model_version(runs, {"anchor_s": 30.0}, ["x"])["axes"]["x"]
        loro = entry["loro"]
        assert ev.row(loro, "offset_only_anchor")["rms"] < ev.row(loro, "paper")["rms"]
        assert entry["served"]["choice"] in (
            "offset_only_anchor",
            "anchored_constant",
            "anchored_shape",
            "anchored",
        )
        assert ev.row(loro, "auto")["rms"] <= 1.05 * ev.row(loro, "offset_only_anchor")["rms"]


# --------------------------------------------------------------------------- LORO


def test_leave_one_run_out_each_run_once_median_and_worst():
    runs = simulate_runs(n_runs=4, seed=5, n_samples=256, with_temperature=False)
    seen = []
    res = ev.evaluate_model_version(
        runs, {"level": 4}, ["x"], progress=lambda stage, f: seen.append((stage, f))
    )["axes"]["x"]["loro"]
    assert seen and all(0.0 <= f <= 1.0 for _, f in seen)
    assert res["validated"] == [r.run_id for r in runs]
    assert len(res["folds"]) == 4
    for fold, run in zip(res["folds"], runs, strict=True):
        assert fold["validation_run"] == run.run_id
        assert run.run_id not in fold["training_runs"]
        assert len(fold["training_runs"]) == 3
    for med in res["median"]:
        for k in ev.METRIC_KEYS + ev.REDUCTION_KEYS:
            vals = [ev.row(f, med["name"])[k] for f in res["folds"]]
            vals = [v for v in vals if v is not None]
            assert med[k] == pytest.approx(float(np.median(vals)))
        worst = max(ev.row(f, med["name"])["rms"] for f in res["folds"])
        assert med["rms_worst"] == pytest.approx(worst)
    assert [m["name"] for m in res["median"]] == [*BASE_ROWS, "auto"]
    text = ev.format_table(res)
    assert "median over 4 folds" in text and "paper" in text


def test_nested_choice_never_sees_its_held_out_run():
    # Replace run 2 by something else entirely: the choice made in fold 2 (trained on the
    # other runs) and its evidence stay exactly the same.
    runs = simulate_runs(n_runs=5, seed=12, n_samples=512, sigma_b0_mg=2.0)
    other = simulate_runs(n_runs=5, seed=99, n_samples=512, sigma_b0_mg=6.0, warmup_mg=-4.0)
    changed = [*runs[:2], Run(other[2].t_s, other[2].axes, run_id=runs[2].run_id), *runs[3:]]
    config = DriftModel(anchor_s=30.0).selection_config()
    first = AxisEngine(runs, "x", config, nested=True).choose(2)
    second = AxisEngine(changed, "x", config, nested=True).choose(2)
    assert first.name == second.name and first.sigma == second.sigma
    # equal up to the FFT's rounding of the all-runs sums the fold's are taken from
    assert _numbers(first.evidence) == pytest.approx(_numbers(second.evidence), rel=1e-12)
    assert _numbers(first.evidence, texts=True) == _numbers(second.evidence, texts=True)
    # ... while a choice that saw run 2 does change its evidence
    seen = AxisEngine(runs, "x", config).choose(None).evidence
    assert _numbers(seen) != pytest.approx(
        _numbers(AxisEngine(changed, "x", config).choose(None).evidence), rel=1e-6
    )


def _numbers(tree, texts: bool = False) -> list:
    """The numbers (or, with `texts`, everything else) of a nested evidence dict, in order."""
    if isinstance(tree, dict):
        return [v for k in sorted(tree) for v in _numbers(tree[k], texts)]
    if isinstance(tree, list | tuple):
        return [v for item in tree for v in _numbers(item, texts)]
    is_number = isinstance(tree, float | int) and not isinstance(tree, bool)
    return [tree] if is_number != texts else []


def test_one_standard_error_rule_between_candidates():
    order = ["offset_only_anchor", "identity", "anchored", "paper"]
    errors = {
        "offset_only_anchor": np.array([1.60, 2.10, 1.40, 1.90]),
        "identity": np.array([2.0, 2.5, 1.9, 2.4]),
        "anchored": np.array([0.90, 1.30, 0.70, 1.10]),  # best: mean 1.0, SE 0.129
        "paper": np.array([0.80, 1.90, 0.60, 1.50]),
    }
    name, evidence = choose(order, errors)
    assert evidence["best"] == "anchored" and name == "anchored"
    logs = np.log(errors["anchored"])  # the rule weighs each fold's error as a ratio
    assert evidence["standard_error_log"] == pytest.approx(np.std(logs, ddof=1) / 2)
    assert evidence["candidates"]["anchored"]["geometric_mean_error_mg"] == pytest.approx(
        np.exp(logs.mean())
    )
    # within one standard error of the best, and not worse in every fold, the simpler
    # candidate is served
    errors["offset_only_anchor"] = np.array([0.70, 1.75, 1.00, 1.00])  # mean 1.1125 < 1.129
    name, evidence = choose(order, errors)
    assert name == "offset_only_anchor" and evidence["best"] == "anchored"
    row = evidence["candidates"]["offset_only_anchor"]
    assert row["within_one_se"] and row["excess_over_best_log"] <= row["paired_standard_error_log"]
    assert "baseline" in evidence["reason"]
    # the same mean, but worse than the best in every fold by about as much: the folds'
    # own difficulty cannot hide that, and the richer candidate is served
    errors["offset_only_anchor"] = np.array([1.00, 1.45, 0.80, 1.20])
    name, evidence = choose(order, errors)
    assert name == "anchored"
    row = evidence["candidates"]["offset_only_anchor"]
    assert row["excess_over_best_log"] <= evidence["standard_error_log"]
    assert row["excess_over_best_log"] > row["paired_standard_error_log"]
    assert not row["within_one_se"]
    # two folds are too few to leave the baseline
    two = {n: e[:2] for n, e in errors.items()}
    two["offset_only_anchor"] = np.array([5.0, 6.0])
    name, evidence = choose(order, two)
    assert name == "offset_only_anchor" and "too few" in evidence["reason"]


def test_one_power_on_with_a_large_wander_does_not_swamp_the_others():
    """Four power-ons where the shape takes 40 % off and one whose wander is five times the
    others', where it does a little worse: by mean errors in mg the one fold hides the
    four and the baseline is within reach; as ratios per fold it is not."""
    order = ["offset_only_anchor", "anchored"]
    errors = {
        "offset_only_anchor": np.array([1.0, 1.0, 1.0, 1.0, 5.0]),
        "anchored": np.array([0.6, 0.6, 0.6, 0.6, 6.5]),
    }
    assert (
        np.mean(errors["anchored"])
        < np.mean(errors["offset_only_anchor"])
        < 1.02 * np.mean(errors["anchored"])
    )
    name, evidence = choose(order, errors)
    assert name == "anchored" and evidence["best"] == "anchored"
    assert not evidence["candidates"]["offset_only_anchor"]["within_one_se"]


def test_quality_gate():
    def entry(model_rms, raw_rms):
        rows = [{"name": "wp_denoised", "rms": raw_rms}, {"name": "paper", "rms": model_rms}]
        return {"loro": {"median": rows}}

    assert ev.quality_gate(entry(1.0, 2.0), "paper")["passed"]
    held = ev.quality_gate(entry(2.5, 2.0), "paper")
    assert not held["passed"] and "worse than raw" in held["reason"]
    assert ev.quality_gate(entry(2.5, 2.0), "identity")["passed"]  # identity is raw
    assert ev.quality_gate({"loro": None}, "paper")["passed"]


# --------------------------------------------------------------------------- service entry


def test_evaluate_model_version_is_json_and_single_run_uses_interleaved_folds():
    runs = simulate_runs(n_runs=4, seed=6, n_samples=256, axes=("x", "y"))
    res = ev.evaluate_model_version(runs[:3], {"level": 4}, ["x", "y"], validation_run=runs[3])
    json.dumps(res, allow_nan=False)
    for axis in ("x", "y"):
        assert len(res["axes"][axis]["loro"]["folds"]) == 3
        assert res["axes"][axis]["validation"]["validation_run"] == runs[3].run_id
    one = ev.evaluate_model_version(runs[:1], {"level": 4}, ["x"], validation_run=runs[3])
    json.dumps(one, allow_nan=False)
    loro = one["axes"]["x"]["loro"]
    assert loro["scheme"] == "interleaved-5" and len(loro["folds"]) == 5
    # 20 blocks of the run, a quarter of each left out at either end of its scored core
    span = float(runs[0].t_s[-1] - runs[0].t_s[0])
    assert one["axes"]["x"]["buffer_s"] == pytest.approx(span / 20 / 4)
    assert res["axes"]["x"]["buffer_s"] is None  # runs are the folds: no buffer
    assert one["axes"]["x"]["validation"] is not None


def test_zero_raw_mean_gives_none_not_nan():
    t = np.arange(256.0)
    base = np.tile([1.0, -1.0], 128)
    runs = [Run(t, {"x": base * (1 + 0.1 * i)}, run_id=f"r{i}") for i in range(3)]
    res = ev.evaluate_model_version(
        runs[:2], {"level": 3}, ["x"], validation_run=Run(t, {"x": base}, run_id="v")
    )
    tab = res["axes"]["x"]["validation"]
    assert ev.row(tab, "paper")["mean_reduction_pct"] is None
    json.dumps(res, allow_nan=False)


# --------------------------------------------------------------------------- CLI


def _cli(argv):
    parser = argparse.ArgumentParser(prog="drift")
    cli_evaluate.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(argv)
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = args.func(args)
    return rc, out.getvalue(), err.getvalue()


def test_cli_simulate_json():
    rc, out, err = _cli(["evaluate", "--simulate", "--seed", "1", "--json"])
    assert rc == 0, err
    res = json.loads(out)
    tab = res["axes"]["x"]["validation"]
    assert tab["validation_run"] == "sim-1-8" and len(tab["training_runs"]) == 8
    assert [r["name"] for r in tab["rows"]] == [*BASE_ROWS, "auto"]
    _finite_rows(tab["rows"])
    assert res["axes"]["x"]["served"]["choice"] == "paper"


def test_cli_csv_the_shipped_real_recording():
    """One real power-on (shipped): evaluated on contiguous blocks of it, every row finite;
    its Z axis (up) has a nominal input of +1 g."""
    fast = ["--sigma", "5"]  # one σ: no search on 100 Hz data
    rc, out, err = _cli(["evaluate", "--csv", str(MPU6050_SAMPLE), "--axes", "z", *fast])
    assert rc == 0, err
    assert "reference used for set1-unmoved-x-pointing-forward" in out
    assert "z=+1000" in out  # Z up: the nominal input is +1 g
    assert "axis z: serves " in out and "Interleaved folds of the one run" in out
    for name in ("raw", "wp_denoised", "grnn_only", "least_squares", "paper", "auto"):
        lines = [ln for ln in out.splitlines() if re.match(rf"{name} +-?\d", ln)]
        assert len(lines) == 1, name
        assert all(math.isfinite(float(v)) for v in lines[0].split()[1:4])
    rc, out, err = _cli(["evaluate", "--csv", str(MPU6050_SAMPLE), "--axes", "y", "--json", *fast])
    assert rc == 0, err
    res = json.loads(out)
    assert res["source"]["csv"][0]["units"] == {"x": "g", "y": "g", "z": "g"}
    assert res["axes"]["y"]["scheme"] == "interleaved-5"
    _finite_rows(res["axes"]["y"]["loro"]["median"])


def test_cli_csv_the_larger_set_of_real_recordings():
    """Three real power-ons of the larger set (optional: DRIFT_RECORDINGS_DIR)."""
    files, why = larger_set("set1-*.csv")
    if why:
        pytest.skip(why)
    fast = ["--sigma", "5"]
    rc, out, err = _cli(["evaluate", "--csv", *map(str, files[:3]), "--axes", "y", *fast])
    assert rc == 0, err
    assert "axis y: serves " in out and "trained on 2 runs" in out


def test_cli_errors_are_reported():
    rc, _, err = _cli(["evaluate", "--simulate", "--validate-on", "12"])
    assert rc == 2 and "validate-on" in err


def test_read_csv_run_plain_axis_columns(tmp_path):
    f = tmp_path / "run-a.csv"
    t = np.arange(200) * 0.5
    rows = "\n".join(f"{ti},{1.5 + 0.1 * (i % 3)},{-998.0}" for i, ti in enumerate(t))
    f.write_text("t_s,x,y\n" + rows + "\n")
    run, info = cli_evaluate.read_csv_run(f, unit="mg")
    assert run.run_id == "run-a" and run.temperature_c is None
    assert info["reference_mg"] == {"x": 0.0, "y": -1000.0}
    np.testing.assert_allclose(run.drift("y"), 2.0)
    # without --unit, columns without a suffix are mg, as in the API's CSV body
    assert cli_evaluate.read_csv_run(f)[1]["units"] == {"x": "mg", "y": "mg"}
    g_run, _ = cli_evaluate.read_csv_run(f, unit="g")
    np.testing.assert_allclose(g_run.axes["y"], -998_000.0)
