"""`drift evaluate`: the paper's Table 1 for a simulated device or real recordings.

    drift evaluate --simulate [--seed N] [--sim sigma_b0_mg=3 ...]
    drift evaluate --csv FILE [FILE ...] [--axes x,y] [--unit g] [--validate-on N|name]
    common: [--method auto|paper|cubic|offset|identity] [--loro] [--anchor-s W]
            [--sigma S|auto] [--level L] [--wavelet W] [--json]

Per axis it prints which model the automatic choice serves and why (every candidate's
leave-one-run-out errors), then Table 1 of the validation run and, with --loro, the
medians over the leave-one-run-out folds. --simulate: a paper-like device
(models.simulate defaults): 9 runs, train on the first 8, validate on the 9th.
--csv: one run per file (a single file is evaluated on interleaved folds of it, and its
table is the folds' medians), columns `t_s,<axes>[,temp_c]`; axis columns
named `x,y,z` (unit from --unit) or e.g. `ax_g,ay_g,az_g` (unit from the suffix: _g, _mg,
_ms2, _lsb). The reference per axis is not in the files: the nominal input is used, i.e.
the run's mean rounded to the nearest whole g (0 or ±1 g on a level rig); it is printed.
Sample times come from `t_s` (may be irregular). Progress goes to stderr; the table (or
JSON with --json) to stdout. The numbers are printed as measured, nothing is claimed.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from models.jsonable import jsonable
from models.params import METHODS
from models.units import to_mg
from service.cli.recordings import nominal_input_mg, read_recording

if TYPE_CHECKING:
    from models.drift import Run

# The engine (scikit-learn, SciPy, allantools: seconds to import) is imported by the
# functions that use it, so that building the `drift` parser stays fast for every command.


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the `evaluate` subcommand to the `drift` parser (handler in `func`)."""
    p = subparsers.add_parser(
        "evaluate",
        help="Table 1 (raw, WP only, GRNN only, least squares, the paper, our options)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--simulate", action="store_true", help="a simulated paper-like device")
    src.add_argument("--csv", nargs="+", metavar="FILE", help="recordings, one run per file")
    p.add_argument("--seed", type=int, default=0, help="simulated device seed (default 0)")
    p.add_argument(
        "--sim",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="override a DeviceSpec field of the simulated device, e.g. sigma_b0_mg=3",
    )
    p.add_argument("--axes", help="comma-separated axes (default: x simulated, all in CSV)")
    p.add_argument(
        "--unit", help="unit of axis columns without a suffix (g, mg, m/s2, lsb; default mg)"
    )
    p.add_argument("--lsb-per-g", type=float, help="LSB per g for --unit lsb")
    p.add_argument(
        "--validate-on",
        help="validation run: 1-based position or file name/stem (default: the last)",
    )
    p.add_argument("--loro", action="store_true", help="also leave-one-run-out over all runs")
    p.add_argument("--anchor-s", type=float, help="anchor window W in s (default min(30, 10%%))")
    p.add_argument("--sigma", default="auto", help="GRNN σ in s, or auto (default)")
    p.add_argument(
        "--method",
        default="auto",
        metavar="{" + ",".join(METHODS) + "}",  # checked by the parameter table, as a request
        help="the model to serve (default auto: chosen per axis)",
    )
    p.add_argument("--level", type=int, default=6, help="wavelet-packet level (default 6)")
    p.add_argument("--wavelet", default="sym6", help="wavelet (default sym6)")
    p.add_argument("--alpha", type=float, default=2.0, help="Birgé–Massart α (default 2)")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(func=run)


# --------------------------------------------------------------------------- inputs


def read_csv_run(path: str | Path, unit: str | None = None, lsb_per_g: float | None = None):
    """One run from a CSV file. Returns (Run, info) with the nominal reference per axis."""
    from models.drift import Run

    rec = read_recording(path, unit, default_unit="mg")
    axes = {axis: to_mg(v, rec.units[axis], lsb_per_g) for axis, v in rec.axes.items()}
    ref = {axis: nominal_input_mg(mg) for axis, mg in axes.items()}
    t = rec.t_s
    run = Run(
        t_s=t, axes=axes, reference_mg=ref, temperature_c=rec.temperature_c, run_id=rec.path.stem
    )
    info = {
        "file": str(rec.path),
        "run_id": rec.path.stem,
        "n_samples": int(len(t)),
        "duration_s": float(t[-1] - t[0]),
        "units": dict(rec.units),
        "reference_mg": ref,
        "reference_rule": "nominal input: the run's mean rounded to the nearest whole g",
        "dropped_non_increasing_samples": rec.dropped,
        "has_temperature": rec.temperature_c is not None,
    }
    return run, info


def _parse_sim(items: list[str]) -> dict:
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep:
            raise ValueError(f"--sim expects FIELD=VALUE, got {item!r}")
        out[key.strip()] = float(value)
    return out


def _pick(runs: list[Run], which: str | None) -> int:
    if which is None:
        return len(runs) - 1
    try:
        n = int(which)
    except ValueError:
        for i, r in enumerate(runs):
            if which in (r.run_id, f"{r.run_id}.csv") or Path(which).stem == r.run_id:
                return i
        raise ValueError(f"--validate-on {which!r}: no such run") from None
    if n < 0:
        n = len(runs) + n + 1
    if not 1 <= n <= len(runs):
        raise ValueError(f"--validate-on {which}: expected 1..{len(runs)}")
    return n - 1


def _number_or_word(text: str) -> float | str:
    """A flag that takes a number or a word ("auto"): as the number when it is one, else
    the word, for the parameter table to judge (and name in its message)."""
    try:
        return float(text)
    except ValueError:
        return text


# --------------------------------------------------------------------------- command


def run(args: argparse.Namespace) -> int:
    """Handler of `drift evaluate`; returns the exit status."""
    from models import evaluation
    from models import params as training_params
    from models.drift import AXES

    def progress(msg: str) -> None:
        print(msg, file=sys.stderr, flush=True)

    try:
        sigma = _number_or_word(args.sigma)
        params = {"method": args.method, "wavelet": args.wavelet, "level": args.level}
        params.update(alpha=args.alpha, sigma=sigma, anchor_s=args.anchor_s)
        training_params.check(params)  # before any run is read: the message every door gives
        source: dict = {}
        if args.simulate:
            from models.simulate import simulate_runs

            axes = tuple(args.axes.split(",")) if args.axes else ("x",)
            overrides = _parse_sim(args.sim)
            runs = simulate_runs(n_runs=9, seed=args.seed, axes=axes, **overrides)
            source = {"simulate": {"seed": args.seed, "n_runs": 9, "overrides": overrides}}
            progress(f"simulated device seed {args.seed}: 9 runs x 1024 samples at 1 Hz")
        else:
            runs, infos = [], []
            for f in args.csv:
                r, info = read_csv_run(f, args.unit, args.lsb_per_g)
                runs.append(r)
                infos.append(info)
                progress(
                    f"{info['run_id']}: {info['n_samples']} samples, {info['duration_s']:.1f} s"
                )
            common = set(AXES)
            for r in runs:
                common &= set(r.axes)
            axes = (
                tuple(args.axes.split(",")) if args.axes else tuple(a for a in AXES if a in common)
            )
            source = {"csv": infos}
        missing = [a for a in axes if any(a not in r.axes for r in runs)]
        if missing:
            raise ValueError(f"axis {missing[0]!r} is missing from at least one run")
        if len(runs) == 1:  # one power-on: interleaved blocks of it are the folds
            if args.validate_on is not None:
                raise ValueError("--validate-on needs at least 2 runs")
            validation, train = None, runs
            progress(f"one run ({runs[0].run_id}): evaluated on interleaved folds of it")
        else:
            iv = _pick(runs, args.validate_on)
            validation = runs[iv]
            train = [r for i, r in enumerate(runs) if i != iv]
            progress(f"validation run {validation.run_id}, trained on {len(train)} runs")
        result = evaluation.evaluate_model_version(train, params, axes, validation)
    except (ValueError, OSError, TypeError) as exc:
        print(f"drift evaluate: error: {exc}", file=sys.stderr)
        return 2
    result["source"] = jsonable(source, finite_only=True)

    if args.json:
        print(json.dumps(result, allow_nan=False, indent=1))
        return 0
    if "csv" in source:
        refs = {
            info["run_id"]: ", ".join(f"{a}={v:+g}" for a, v in info["reference_mg"].items())
            for info in source["csv"]
        }
        if len(set(refs.values())) == 1 and len(refs) > 1:
            refs = {"every run": next(iter(refs.values()))}
        for run_id, text in refs.items():
            print(f"reference used for {run_id} (mean rounded to whole g, mg): {text}")
        print()
    for axis, entry in result["axes"].items():
        print(format_choice(axis, entry))
        print()
        if entry["validation"] is not None:
            print(evaluation.format_table(entry["validation"], title="Table 1"))
            print()
        if (args.loro or entry["validation"] is None) and entry["loro"]:
            by_runs = entry["scheme"] == "leave-one-run-out"
            title = "Leave-one-run-out" if by_runs else "Interleaved folds of the one run"
            print(evaluation.format_table(entry["loro"], title=title))
            print()
    return 0


def format_choice(axis: str, entry: dict) -> str:
    """Which model an axis serves and why: every candidate's cross-validated errors."""
    served = entry["served"]
    lines = [f"axis {axis}: serves {served['choice']} — {served['reason']}"]
    if entry["gate"]:
        lines.append(
            f"quality gate: {'passed' if entry['gate']['passed'] else 'HELD BACK'}: "
            f"{entry['gate']['reason']}"
        )
    rows = served.get("candidates") or {}
    if rows:
        se = 100 * math.expm1(served["standard_error_log"])
        lines.append(f"one standard error of the best: {se:.1f} % of its fold error")
        lines.append(f"{'candidate':<28}{'geo. mean /mg':>14}{'excess %':>10}  within  σ")
        for name, r in rows.items():
            mark = "*" if name == served["choice"] else " "
            excess = 100 * math.expm1(r["excess_over_best_log"])
            lines.append(
                f"{mark}{name:<27}{r['geometric_mean_error_mg']:>14.4f}{excess:>10.1f}"
                f"  {'yes' if r['within_one_se'] else 'no ':>6}  "
                f"{format_sigma(r['sigma'])}"
            )
        for name, r in rows.items():
            if r.get("sigma_path"):
                lines.append(f"σ of {name}: {format_path(r['sigma_path'])}")
        form = rows.get(served["choice"], {}).get("anchored_form")
        if form:
            lines.append(f"anchored form: {form}")
    lines.extend(f"note: {n}" for n in entry.get("notes", []))
    lines.append(format_calibration(entry.get("calibration")))
    return "\n".join(lines)


def format_calibration(cal: dict | None) -> str:
    """How the axis's error model held on the held-out power-ons (its outer folds)."""
    if not cal or not cal.get("n_means"):
        return "uncertainty: no held-out 60 s mean to calibrate the error model on"
    return (
        f"uncertainty: ±2σ holds {100 * cal['coverage_2sigma']:.1f} % of {cal['n_means']} "
        f"held-out {cal['averaging_s']:g} s means; sharpness {cal['sharpness']:.2f} "
        f"(median σ {cal['median_sigma_mg']:.3g} mg over their RMS {cal['rms_of_means_mg']:.3g} mg)"
    )


def format_path(path: dict | None) -> str:
    """Where a GRNN rung's σ search stopped along its path from flat to sharp."""
    if not path or not path.get("sigma"):
        return "—"
    how = "the lowest mean error" if path["rule"] == "min" else "one standard error's rule"
    return f"{how} over {len(path['sigma'])} σ of its grid, from sharp to flat"


def format_sigma(sigma: float | list[float] | None) -> str:
    """A GRNN's σ to four significant digits (one per feature), or — for no GRNN."""
    if sigma is None:
        return "—"
    if isinstance(sigma, list):
        return "(" + ", ".join(f"{s:.4g}" for s in sigma) + ")"
    return f"{sigma:.4g}"
