"""The automatic choice against the baselines, case by case (docs/method.md §7, §9).

Per case and axis: every candidate's leave-one-run-out median and worst-fold RMS, the
"auto" row (the choice made inside each fold on its training runs alone), the baseline
(offset-only anchoring with an anchor window, raw without) and the oracle (the single
candidate best in hindsight, one for all folds). The cases:

- real MPU6050 recordings (100 Hz): the one shipped in examples/mpu6050 (one power-on of
  64 s, folds are blocks of it), and, when DRIFT_RECORDINGS_DIR names the larger set
  (bench/data.py), its set 1 and set 2 (three and four power-ons of one to eleven minutes),
  with and without an anchor window;
- simulated devices (models.simulate) whose turn-on offset does not repeat
  (σ_b0 = 3 mg against 0.15 mg for the paper's), whose bias wanders (random walk
  0.1 mg/√s), whose warm-up repeats beside turn-on offsets that do not and a random walk
  that makes whole power-ons differ (several times in RMS from one to the next), and whose
  drift is thermal with a lagging element and a hysteresis loop over a 5–24 °C day, trained
  on four power-ons and on a single one;
- simulated look-alikes of what real devices showed: a warm-up that repeats across six
  power-ons of 2.8 h under a wandering random walk and a different turn-on offset each
  time; one day-long run whose temperature sweeps slowly over 20 °C under a cubic law in
  T, scored on the next day (what serving does with it); four soaks, each at one fixed
  temperature. On these the served choice is held against the best single candidate
  (on the next day's run for the day-long one, whose table is that run's).

    python -m bench.bench_selection [--quick] [--markdown FILE]
"""

from __future__ import annotations

import sys
from pathlib import Path

from bench.data import MPU6050_SAMPLE, larger_set
from models.drift import DriftModel
from models.evaluation import fit_and_evaluate, row
from models.simulate import DeviceSpec, simulate_runs

AXES = ("x", "y", "z")


def mpu_runs(files):
    from service.cli.evaluate import read_csv_run

    return [read_csv_run(p)[0] for p in files]


def simulated(case: str, quick: bool):
    """(runs, anchor_s, how it was built) of a simulated case."""
    n_runs = 6
    if case == "offset":
        spec = DeviceSpec(sigma_b0_mg=3.0, rw_mg_per_sqrt_s=0.005)
        n, rate, how = 3000, 1.0, "warm-up repeats (A = 6 mg, τ = 250 s), offset σ_b0 = 3 mg"
    elif case == "random-walk":
        spec = DeviceSpec(rw_mg_per_sqrt_s=0.1)
        n, rate, how = 3000, 1.0, "paper-like warm-up plus a random-walk bias of 0.1 mg/√s"
    elif case == "warm-up, wander":
        spec = DeviceSpec(
            warmup_mg=4.0,
            tau_w_s=1500.0,
            sigma_b0_mg=2.0,
            rw_mg_per_sqrt_s=0.03,
            white_mg=0.3,
            spike_rate=0.0,
            temp_coeff_mg_per_c=0.0,
        )
        n, rate = 10000, 1.0
        how = (
            "a warm-up that repeats (A = 4 mg, τ = 25 min) beside turn-on offsets that do not "
            "(σ_b0 = 2 mg) and a random walk of 0.03 mg/√s: power-ons of 2.8 h whose RMS "
            "about their window offset differs several-fold from one to the next (1.2 to "
            "7.2 mg)"
        )
    else:
        spec = DeviceSpec(
            warmup_mg=0.5,
            sigma_b0_mg=1.0,
            rw_mg_per_sqrt_s=0.002,
            temp_rise_c=0.0,
            temp_cycle_c=9.5,
            temp_cycle_s=86400.0,
            temp0_c=14.5,
            temp_coeff_mg_per_c=0.3,
            temp_quad_mg_per_c2=0.01,
            temp_lag_s=900.0,
            temp_hysteresis_mg=1.0,
            white_mg=1.0,
            spike_rate=0.0,
        )
        n_runs = 4
        n, rate = 8640, 0.1
        how = (
            "a day per power-on at 0.1 Hz, 5–24 °C (phase per run), 0.3 mg/°C + 0.01 mg/°C², "
            "element lag 15 min, hysteresis ±1 mg, offset σ_b0 = 1 mg, random walk 0.002 mg/√s"
        )
    if quick:
        n = n // 4
    runs = simulate_runs(n_runs, seed=21, spec=spec, n_samples=n, sample_rate_hz=rate)
    return runs, how


def look_alikes(quick: bool) -> list[tuple[str, str, list, dict, dict]]:
    """(name, how, runs, params, check) of the look-alikes of real devices' structure;
    check: {"oracle": the most auto may be over the best candidate, "validation": the
    run scored instead of the folds}."""
    out = []
    n = 2500 if quick else 10000
    spec = DeviceSpec(warmup_mg=1.5, tau_w_s=300.0, sigma_b0_mg=2.0, rw_mg_per_sqrt_s=0.01,
                      white_mg=0.3, spike_rate=0.0, temp_coeff_mg_per_c=-0.5, temp_rise_c=3.0,
                      tau_t_s=3000.0)  # fmt: skip
    runs = simulate_runs(6, seed=21, spec=spec, n_samples=n, sample_rate_hz=1.0)
    how = (
        "six power-ons of 2.8 h at 1 Hz: a warm-up that repeats (A = 1.5 mg, τ = 5 min, then "
        "−0.5 mg/°C of a 3 °C self-heating over 50 min) under a random walk of 0.01 mg/√s "
        "and a turn-on offset of σ_b0 = 2 mg"
    )
    out.append(("look-alike: warm-up repeats, six power-ons", how, runs, {"anchor_s": 60.0},
                {"oracle": 1.05}))  # fmt: skip
    spec = DeviceSpec(warmup_mg=0.5, sigma_b0_mg=1.0, rw_mg_per_sqrt_s=0.002, temp_rise_c=0.0,
                      temp_cycle_c=10.0, temp_cycle_s=86400.0, temp0_c=14.5,
                      temp_coeff_mg_per_c=0.1, temp_cubic_mg_per_c3=0.0015, temp_lag_s=900.0,
                      white_mg=1.0, spike_rate=0.0)  # fmt: skip
    days = simulate_runs(2, seed=21, spec=spec, n_samples=2160 if quick else 8640,
                         sample_rate_hz=0.1)  # fmt: skip
    how = (
        "one day at 0.1 Hz, 4.5–24.5 °C in a daily sweep, 0.1 mg/°C + 0.0015 mg/°C³ about "
        "14.5 °C, element lag 15 min, random walk 0.002 mg/√s; trained on the first day, "
        "scored on the next (another phase of the sweep)"
    )
    out.append(("look-alike: one day, cubic in T", how, days, {},
                {"oracle": 1.05, "validation": True}))  # fmt: skip
    spec = DeviceSpec(temp_coeff_mg_per_c=0.2, temp0_c=22.0, temp_rise_c=0.0, tau_t_s=300.0,
                      temp0_jitter_c=0.0, warmup_mg=0.5, sigma_b0_mg=0.3,
                      rw_mg_per_sqrt_s=0.002, white_mg=1.0, spike_rate=0.0)  # fmt: skip
    soaks = simulate_runs(4, seed=7, spec=spec, n_samples=600, ambient_c=[10.0, 22.0, 35.0, 28.0])
    how = "four power-ons of 10 min, each soaked at one temperature (10, 22, 35, 28 °C), 0.2 mg/°C"
    out.append(("look-alike: soaks at four temperatures", how, soaks, {}, {"oracle": 1.2}))
    return out


def cases(quick: bool):
    """(name, how, runs, params, check) of every case (check: see `look_alikes`)."""
    out = []
    runs = mpu_runs([MPU6050_SAMPLE])
    how = "MPU6050, the shipped recording (one power-on of 64 s, 100 Hz; blocks of it)"
    out.append(("MPU6050 shipped", how, runs, {}))
    for pattern, label in (("set1-*.csv", "set 1, 3 power-ons"), ("set2-*.csv", "set 2, 4")):
        files, why = larger_set(pattern)
        if why:
            print(f"bench_selection: no MPU6050 {pattern[:4]} case: {why}", file=sys.stderr)
            continue
        runs = mpu_runs(files)
        how = f"MPU6050 {label} (real recordings, 100 Hz)"
        out.append((f"MPU6050 {pattern[:4]}", how, runs, {}))
        out.append((f"MPU6050 {pattern[:4]}, anchored 5 s", how, runs, {"anchor_s": 5.0}))
    for case in ("offset", "random-walk", "warm-up, wander"):
        runs, how = simulated(case, quick)
        out.append((f"simulated: {case}", how, runs, {"anchor_s": 60.0}))
    runs, how = simulated("thermal", quick)
    out.append(("simulated: thermal", how, runs, {"anchor_s": 600.0}))
    out.append(("simulated: thermal, one power-on", how + "; trained on one", runs[:1], {}))
    return [(*case, {}) for case in out] + look_alikes(quick)


def axis_summary(entry: dict, validation: bool = False) -> dict:
    """Per candidate the LORO median and worst RMS (`validation`: the validation run's
    RMS, twice); auto, baseline and oracle."""
    loro = entry["loro"]
    eligible = entry["eligible"]

    def figures(name: str) -> tuple[float, float] | None:
        r = row(entry["validation"] if validation else loro, _row_name(name))
        if r is None:
            return None
        return (r["rms"], r["rms"]) if validation else (r["rms"], r["rms_worst"])

    table = {name: figures(name) for name in entry["candidates"]}
    auto = figures("auto")
    baseline = eligible[0]
    oracle = min((n for n in eligible if table.get(n)), key=lambda n: table[n][0])
    return {
        "table": table,
        "auto": auto,
        "calibration": entry.get("calibration") or {},
        "scheme": entry["scheme"],
        "served": entry["served"]["choice"],
        "fold_choices": [c["choice"] for c in loro["choices"]],
        "baseline": baseline,
        "oracle": oracle,
        "eligible": eligible,
        "scored_on": "the next run" if validation else "folds",
    }


def _row_name(name: str) -> str:
    return "wp_denoised" if name == "identity" else name


def evaluate_case(runs, params: dict, check: dict) -> dict[str, dict]:
    """Every axis's summary; with check["validation"], the last run is scored, not trained."""
    axes = [a for a in AXES if all(a in r.axes for r in runs)]
    model = DriftModel(**params, axes=axes)
    validation = runs[-1] if check.get("validation") else None
    metrics = fit_and_evaluate(model, runs, validation_run=validation)
    out = {}
    for axis, entry in metrics["axes"].items():
        out[axis] = axis_summary(entry, validation is not None)
        out[axis]["oracle_target"] = check.get("oracle")
    return out


def markdown(results: list[tuple[str, str, dict]]) -> str:
    lines = []
    for name, how, axes in results:
        lines += [f"### {name}", "", how + ".", ""]
        for axis, s in axes.items():
            lines.append(
                f"Axis {axis}: serves **{s['served']}**; inside the folds auto chose "
                + ", ".join(s["fold_choices"])
                + f". Baseline {s['baseline']}, oracle {s['oracle']}."
            )
            lines += [
                "",
                "| candidate | median RMS (mg) | worst fold RMS (mg) | |",
                "|---|---|---|---|",
            ]
            for cand, fig in s["table"].items():
                if fig is None:
                    continue
                marks = [
                    m
                    for m, on in (
                        ("served", cand == s["served"]),
                        ("baseline", cand == s["baseline"]),
                        ("oracle", cand == s["oracle"]),
                        ("not eligible", cand not in s["eligible"]),
                    )
                    if on
                ]
                lines.append(f"| {cand} | {fig[0]:.4f} | {fig[1]:.4f} | {', '.join(marks)} |")
            auto = "auto (served)" if s["scored_on"] == "the next run" else "auto (nested)"
            lines.append(f"| **{auto}** | **{s['auto'][0]:.4f}** | **{s['auto'][1]:.4f}** | |")
            if s["scored_on"] == "the next run":
                lines += ["", "Each row's RMS is on the next day's run, trained on the first."]
            cal = s["calibration"]
            if cal.get("n_means"):
                lines += [
                    "",
                    f"What is left: ±2σ of each fold's error model (built on its training runs "
                    f"alone) holds {100 * cal['coverage_2sigma']:.1f} % of the "
                    f"{cal['n_means']} held-out 60 s means; sharpness "
                    f"{cal['sharpness']:.2f} (median σ {cal['median_sigma_mg']:.3f} mg over "
                    f"their RMS {cal['rms_of_means_mg']:.3f} mg).",
                ]
            lines.append("")
    return "\n".join(lines)


_LAST: list = []


def pages() -> dict[str, str]:
    """docs/evaluation-cases.md from the last rows()."""
    text = (
        "# The automatic choice, case by case\n\n"
        + (__doc__.split("\n\n", 1)[1].rsplit("\n\n", 1)[0])
        + "\n\n"
        + markdown(_LAST)
    )
    return {"evaluation-cases.md": text + "\n"}


def rows(quick: bool = False, results: list | None = None) -> list[dict]:
    results = results if results is not None else run_cases(quick)
    _LAST[:] = results
    out = []
    for name, _how, axes in results:
        for axis, s in axes.items():
            base = s["table"][s["baseline"]]
            oracle = s["table"][s["oracle"]]
            auto = s["auto"]
            out.append(
                {
                    "benchmark": f"auto vs baseline, {name}, axis {axis}",
                    "measured": auto[0] / base[0],
                    "unit": "× baseline median",
                    "reference": f"auto median {auto[0]:.3f} / worst {auto[1]:.3f} mg; "
                    f"{s['baseline']} {base[0]:.3f} / {base[1]:.3f}; oracle {s['oracle']} "
                    f"{oracle[0]:.3f} (auto × {auto[0] / oracle[0]:.3f}); serves {s['served']}",
                    "target": "≤ 1 (median)",
                    "ok": bool(auto[0] <= base[0] * (1 + 1e-9)),
                }
            )
            if s["oracle_target"] is not None:
                out.append(oracle_row(name, axis, s))
            cal = s["calibration"]
            if cal.get("n_means", 0) >= MIN_MEANS:
                out.append(uncertainty_row(name, axis, cal, s["scheme"]))
    return out


def oracle_row(name: str, axis: str, s: dict) -> dict:
    """Auto against the best single candidate in hindsight, on a look-alike."""
    auto, oracle, target = s["auto"][0], s["table"][s["oracle"]][0], s["oracle_target"]
    return {
        "benchmark": f"auto vs the best candidate, {name}, axis {axis}",
        "measured": auto / oracle,
        "unit": "× the best candidate's median"
        + (" (next run)" if s["scored_on"] != "folds" else ""),
        "reference": f"auto {auto:.3f} mg, serves {s['served']}; "
        f"best {s['oracle']} {oracle:.3f} mg",
        "target": f"≤ {target:g}",
        "ok": bool(auto <= target * oracle),
    }


#: A case's calibration is a row when it holds at least this many held-out 60 s means.
MIN_MEANS = 20


def uncertainty_row(name: str, axis: str, cal: dict, scheme: str) -> dict:
    """Coverage of ±2σ and sharpness of a case: within 0.90–0.99 and at most 1.5 over
    several power-ons; a single one's blocks cannot show how power-ons differ, so there
    only the lower bound is asked."""
    coverage, sharpness = cal["coverage_2sigma"], cal["sharpness"]
    several = scheme == "leave-one-run-out"
    ok = coverage >= 0.90 and sharpness <= 1.5 and (coverage <= 0.99 or not several)
    return {
        "benchmark": f"uncertainty, {name}, axis {axis}",
        "measured": coverage,
        "unit": "coverage of ±2σ",
        "reference": f"sharpness {sharpness:.2f} (median σ {cal['median_sigma_mg']:.3f} mg / "
        f"RMS {cal['rms_of_means_mg']:.3f} mg) over {cal['n_means']} held-out 60 s means",
        "target": ("0.90–0.99" if several else "≥ 0.90 (one power-on)") + ", sharpness ≤ 1.5",
        "ok": bool(ok),
    }


def run_cases(quick: bool) -> list[tuple[str, str, dict]]:
    results = []
    for name, how, runs, params, check in cases(quick):
        print(f"[selection] {name}", file=sys.stderr, flush=True)
        results.append((name, how, evaluate_case(runs, params, check)))
    return results


if __name__ == "__main__":
    from bench.run import format_rows

    quick = "--quick" in sys.argv
    results = run_cases(quick)
    print(format_rows(rows(quick, results)))
    if "--markdown" in sys.argv:
        Path(sys.argv[sys.argv.index("--markdown") + 1]).write_text(markdown(results) + "\n")
