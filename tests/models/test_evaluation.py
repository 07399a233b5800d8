"""Table 1 and friends (ALGORITHM.md §9)."""

import argparse
import contextlib
import io
import json
import math
from pathlib import Path

import allantools
import numpy as np
import pytest

from models import evaluation as ev
from models.drift import DriftModel, Run
from models.simulate import DeviceSpec, simulate_runs
from service import cli_evaluate

DATA = Path("/work/shared/data/mpu6050-static")
BASE_ROWS = (
    "raw",
    "wp_denoised",
    "grnn_only",
    "least_squares",
    "paper",
    "paper_no_output_denoise",
    "offset_only_anchor",
    "anchored",
)


def _finite_rows(rows):
    for r in rows:
        for k in ("max_abs", "mean", "std"):
            assert isinstance(r[k], float) and math.isfinite(r[k]), (r["name"], k)


# --------------------------------------------------------------------------- metrics


def test_metrics_population_std_and_max_abs():
    x = np.array([1.0, -3.0, 2.0, 4.0])
    m = ev.metrics(x)
    assert m["max_abs"] == 4.0
    assert m["mean"] == 1.0
    assert m["std"] == pytest.approx(np.sqrt(np.mean((x - 1.0) ** 2)))
    assert m["std"] != pytest.approx(np.std(x, ddof=1))


def test_reductions_formula_and_zero_raw():
    raw = {"max_abs": 10.0, "mean": -2.0, "std": 4.0}
    comp = {"max_abs": 2.5, "mean": 0.5, "std": 5.0}
    r = ev.reductions(comp, raw)
    assert r["max_reduction_pct"] == pytest.approx(75.0)
    assert r["mean_reduction_pct"] == pytest.approx(75.0)  # |mean| is compared
    assert r["std_reduction_pct"] == pytest.approx(-25.0)
    zero = ev.reductions(comp, {"max_abs": 0.0, "mean": 0.0, "std": 0.0})
    assert zero == {
        "max_reduction_pct": None,
        "mean_reduction_pct": None,
        "std_reduction_pct": None,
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


# --------------------------------------------------------------------------- one validation


@pytest.fixture(scope="module")
def paper_tables():
    out = {}
    for seed in (0, 1, 2):
        runs = simulate_runs(seed=seed, with_temperature=seed == 0)
        out[seed] = ev.evaluate_validation(runs[:8], runs[8], {}, "x")
    return out


def test_rows_order_names_and_anchor(paper_tables):
    tab = paper_tables[0]
    names = [r["name"] for r in tab["rows"]]
    assert names == [*BASE_ROWS, "temperature", "temperature_only"]
    assert tab["anchor_s"] == 30.0  # min(30 s, 10 % of 1023 s)
    _finite_rows(tab["rows"])
    raw = ev.row(tab, "raw")
    for r in tab["rows"]:
        expect = ev.reductions(r, raw)
        for k, v in expect.items():
            assert r[k] == pytest.approx(v)
    # no temperature: rows omitted with a reason
    tab1 = paper_tables[1]
    assert [r["name"] for r in tab1["rows"]] == list(BASE_ROWS)
    assert any("temperature" in n and "omitted" in n for n in tab1["notes"])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_paper_beats_raw_wp_grnn_and_least_squares(paper_tables, seed):
    tab = paper_tables[seed]
    paper = ev.row(tab, "paper")
    for other in ("raw", "wp_denoised", "grnn_only", "least_squares"):
        o = ev.row(tab, other)
        assert paper["std"] < o["std"], other
        assert paper["max_abs"] < o["max_abs"], other


def test_paper_row_is_the_models_batch_compensation():
    runs = simulate_runs(n_runs=4, seed=3, n_samples=512)
    tab = ev.evaluate_validation(runs[:3], runs[3], {"sigma": 40.0}, "x")
    model = DriftModel(sigma=40.0, axes=["x"]).fit(runs[:3])
    v = runs[3]
    comp = model.compensate(v.t_s, {"x": v.axes["x"]}, denoise="batch")["x"]
    # equal up to the streaming FastPredictor's tabulation error (~1e-8 mg)
    assert ev.row(tab, "paper")["std"] == pytest.approx(np.std(comp), rel=1e-6)
    raw_comp = v.drift("x") - model.predict_drift("x", v.t_s)
    assert ev.row(tab, "paper_no_output_denoise")["mean"] == pytest.approx(
        np.mean(raw_comp), rel=1e-6
    )
    ls = np.polynomial.Polynomial.fit(
        np.concatenate([r.t_s for r in runs[:3]]),
        np.concatenate([r.drift("x") for r in runs[:3]]),
        3,
    )
    assert ev.row(tab, "least_squares")["std"] == pytest.approx(np.std(v.drift("x") - ls(v.t_s)))


def test_offset_only_anchor_beats_paper_when_offset_does_not_repeat():
    # turn-on offset scatter (σ_b0 = 5 mg) dominates a small warm-up (1 mg): the run's own
    # offset is worth more than any drift learnt across power-ons. Judged over every fold,
    # since a single validation run may happen to have an offset near the training mean.
    spec = DeviceSpec(sigma_b0_mg=5.0, warmup_mg=1.0)
    for seed in (0, 1):
        runs = simulate_runs(n_runs=6, seed=seed, spec=spec, n_samples=512, with_temperature=False)
        res = ev.leave_one_run_out(runs, {}, "x")

        def med_abs_mean(name, res=res):
            return np.median([abs(ev.row(f, name)["mean"]) for f in res["folds"]])

        assert med_abs_mean("offset_only_anchor") < med_abs_mean("paper")
        assert med_abs_mean("anchored") < med_abs_mean("paper")


# --------------------------------------------------------------------------- LORO


def test_leave_one_run_out_each_run_once_and_median():
    runs = simulate_runs(n_runs=4, seed=5, n_samples=256, with_temperature=False)
    seen = []
    res = ev.leave_one_run_out(runs, {"level": 4}, "x", progress=seen.append)
    assert res["validated"] == [r.run_id for r in runs]
    assert len(res["folds"]) == 4 and len(seen) == 4
    for fold, run in zip(res["folds"], runs, strict=True):
        assert fold["validation_run"] == run.run_id
        assert run.run_id not in fold["training_runs"]
        assert len(fold["training_runs"]) == 3
    for med in res["median"]:
        for k in ev.METRIC_KEYS + ev.REDUCTION_KEYS:
            vals = [ev.row(f, med["name"])[k] for f in res["folds"]]
            vals = [v for v in vals if v is not None]
            assert med[k] == pytest.approx(float(np.median(vals)))
    assert [m["name"] for m in res["median"]] == list(BASE_ROWS)
    text = ev.format_table(res)
    assert "median over 4 folds" in text and "paper" in text
    with pytest.raises(ValueError):
        ev.leave_one_run_out(runs[:1], {}, "x")


# --------------------------------------------------------------------------- service entry


def test_evaluate_model_version_is_json_and_notes_single_run():
    runs = simulate_runs(n_runs=4, seed=6, n_samples=256, axes=("x", "y"))
    res = ev.evaluate_model_version(runs[:3], {"level": 4}, ["x", "y"], validation_run=runs[3])
    json.dumps(res, allow_nan=False)
    for axis in ("x", "y"):
        assert len(res["axes"][axis]["loro"]["folds"]) == 3
        assert res["axes"][axis]["validation"]["validation_run"] == runs[3].run_id
    assert any("searched once" in n for n in res["notes"])
    names = [r["name"] for r in res["axes"]["x"]["validation"]["rows"]]
    assert names[-2:] == ["temperature", "temperature_only"]
    quick = ev.evaluate_model_version(
        runs[:3], {"level": 4}, ["x"], validation_run=runs[3], temperature_rows=False
    )
    names = [r["name"] for r in quick["axes"]["x"]["validation"]["rows"]]
    assert names == list(BASE_ROWS)
    one = ev.evaluate_model_version(runs[:1], {"level": 4}, ["x"], validation_run=runs[3])
    json.dumps(one, allow_nan=False)
    assert one["axes"]["x"]["loro"] is None
    assert any("at least 2 runs" in n for n in one["notes"])
    assert one["axes"]["x"]["validation"] is not None


def test_zero_raw_mean_gives_none_not_nan():
    t = np.arange(256.0)
    base = np.tile([1.0, -1.0], 128)
    runs = [Run(t, {"x": base * (1 + 0.1 * i)}, run_id=f"r{i}") for i in range(3)]
    tab = ev.evaluate_validation(runs[:2], Run(t, {"x": base}, run_id="v"), {"level": 3}, "x")
    assert ev.row(tab, "paper")["mean_reduction_pct"] is None
    json.dumps(ev._jsonable(tab), allow_nan=False)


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
    assert [r["name"] for r in tab["rows"]][: len(BASE_ROWS)] == list(BASE_ROWS)
    _finite_rows(tab["rows"])


@pytest.mark.skipif(not DATA.exists(), reason="MPU6050 recordings not available")
def test_cli_csv_real_files():
    files = sorted(str(p) for p in DATA.glob("set1-*.csv"))[:2]
    fast = ["--sigma", "5", "--temperature-sigma", "0.5"]  # skip σ searches on 100 Hz data
    rc, out, err = _cli(["evaluate", "--csv", *files, "--axes", "z", *fast])
    assert rc == 0, err
    assert "reference used for set1-unmoved-x-pointing-forward" in out
    assert "z=+1000" in out  # Z up: the nominal input is +1 g
    for name in BASE_ROWS + ("temperature", "temperature_only"):
        lines = [ln for ln in out.splitlines() if ln.startswith(name + " ")]
        assert len(lines) == 1, name
        for ln in lines:
            nums = [float(v) for v in ln.split()[1:4]]
            assert all(math.isfinite(v) for v in nums)
    rc, out, err = _cli(["evaluate", "--csv", *files, "--axes", "y", "--json", *fast])
    assert rc == 0, err
    res = json.loads(out)
    assert res["source"]["csv"][0]["units"] == {"x": "g", "y": "g", "z": "g"}
    _finite_rows(res["axes"]["y"]["validation"]["rows"])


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
    with pytest.raises(ValueError, match="--unit"):
        cli_evaluate.read_csv_run(f)
