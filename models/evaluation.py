"""The paper's Table 1 for every model version, honestly (docs/method.md §9).

Public API
----------
- `metrics(x) -> {"max_abs", "mean", "std", "rms"}` of a drift series (mg; std ddof = 0).
- `reductions(m, m_raw)`: 100·(1 − |v|/|v_raw|) for max, mean, std and rms; None when the
  raw value is 0 (never inf / NaN).
- `allan_deviation(x, rate_hz, taus=(1, 10, 100))`: overlapping Allan deviation
  (allantools.oadev, data_type="freq"); a τ the series is too short for is None.
- `evaluate_engine(engine) -> dict`: one axis's tables from a nested
  `models.selection.AxisEngine`: leave-one-run-out (or blocked) folds, their medians and
  worst folds, the validation run's table, the choice served and the choice of every fold.
- `fit_and_evaluate(model, runs, validation_run=None) -> dict` (JSON-safe): fits a
  `DriftModel` and evaluates it from the same engines, one axis at a time;
  `evaluate_model_version(runs, params, axes, validation_run=None)` for given params.
- `quality_gate(axis_entry, served)`: whether the served candidate is worse than raw on its
  own leave-one-run-out median. Under the automatic choice an axis whose choice its own
  evaluation shows worse than raw serves identity instead (`serve`); only a named method
  can fail the gate.
- `format_table(table)`: plain-text Table 1 (a LORO result prints its medians).

Rows of a table (`name` is the stable key; `ROW_ORDER`)
-------------------------------------------------------
v is the validation unit's drift (measured − reference, mg), trained on the other units.
- raw: v. wp_denoised: v denoised by BM wavelet packets (with its own threshold); every
  candidate row below is "output denoised" the same way, so they differ only by the model.
- grnn_only: v minus a GRNN on the raw training drift (no denoising anywhere), σ of "paper".
- least_squares: v minus a degree-3 polynomial of drift against t on the training samples.
- paper_no_output_denoise: v minus the paper's GRNN.
- the paper's method, every candidate on the axis's ladder and a named one
  (`models.candidates`; identity is wp_denoised): denoised v compensated as serving would
  compensate it (`models.folds.residual`).
- auto: the candidate the automatic choice picks on this fold's training units alone.
Allan deviation is given for raw, wp_denoised and auto.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence

import allantools
import numpy as np

from models.candidates import CANDIDATES
from models.jsonable import jsonable
from models.selection import AxisEngine, Choice
from models.uncertainty import AVERAGING_S, calibration, summarise_calibration

__all__ = [
    "ROW_ORDER",
    "allan_deviation",
    "evaluate_engine",
    "evaluate_model_version",
    "fit_and_evaluate",
    "format_table",
    "metrics",
    "quality_gate",
    "reductions",
    "row",
]

SCHEMA = "driftcomp.evaluation/3"
ALLAN_TAUS = (1.0, 10.0, 100.0)
METRIC_KEYS = ("max_abs", "mean", "std", "rms")
REDUCTION_KEYS = tuple(f"{k.replace('max_abs', 'max')}_reduction_pct" for k in METRIC_KEYS)
_ALLAN_ROWS = ("raw", "wp_denoised", "auto")

_EXTRA_ROWS = {
    "raw": "validation drift as recorded",
    "wp_denoised": "BM wavelet-packet denoising of the validation drift only (= identity)",
    "grnn_only": "GRNN on raw training drift (no denoising), raw validation minus it",
    "least_squares": "degree-3 polynomial of drift vs t on the training runs",
    "paper_no_output_denoise": "the paper's model; raw validation minus it",
    "auto": "the candidate chosen on this fold's training runs alone (nested)",
}
ROW_ORDER = (
    "raw",
    "wp_denoised",
    "grnn_only",
    "least_squares",
    "paper",
    "paper_no_output_denoise",
    *(n for n in CANDIDATES if n not in ("identity", "paper")),
    "auto",
)


# --------------------------------------------------------------------------- metrics


def _f(v) -> float | None:
    """A plain float, or None for None / non-finite."""
    if v is None:
        return None
    v = float(v)
    return v if math.isfinite(v) else None


def metrics(x) -> dict:
    """max |x|, mean, population std (ddof = 0) and RMS of a series in mg."""
    x = np.asarray(x, dtype=np.float64)
    if x.size == 0:
        raise ValueError("empty series")
    return {
        "max_abs": float(np.max(np.abs(x))),
        "mean": float(np.mean(x)),
        "std": float(np.std(x, ddof=0)),
        "rms": float(np.sqrt(np.mean(x * x))),
    }


def _reduction(v: float, v_raw: float) -> float | None:
    if v_raw is None or v is None or v_raw == 0 or not math.isfinite(v_raw):
        return None
    return _f(100.0 * (1.0 - abs(v) / abs(v_raw)))


def reductions(m: Mapping, m_raw: Mapping) -> dict:
    """Reductions in % against raw: 100·(1 − |v|/|v_raw|) (None if v_raw = 0)."""
    return {r: _reduction(m[k], m_raw[k]) for k, r in zip(METRIC_KEYS, REDUCTION_KEYS, strict=True)}


def allan_deviation(x, rate_hz: float, taus: Sequence[float] = ALLAN_TAUS) -> dict:
    """Overlapping Allan deviation (mg) at each τ (s), keyed by str(τ) as in "1", "10".

    Computed by `allantools.oadev(x, rate=rate_hz, data_type="freq", taus=[τ])`. A τ with
    m = round(τ·rate) < 1 or 2m > N − 1 (not even two overlapping differences of cluster
    averages in the run) is None; it is never extrapolated.
    """
    x = np.asarray(x, dtype=np.float64)
    n = len(x)
    out = {}
    for tau in taus:
        key = f"{tau:g}"
        m = round(float(tau) * float(rate_hz))
        if m < 1 or 2 * m > n - 1:
            out[key] = None
            continue
        _t, adev, _err, _ns = allantools.oadev(x, rate=rate_hz, data_type="freq", taus=[tau])
        out[key] = _f(adev[0]) if len(adev) else None
    return out


def row(table: Mapping, name: str) -> dict | None:
    """The row called `name` of a table (or of a LORO result's medians), or None."""
    rows = table["rows"] if "rows" in table else table["median"]
    for r in rows:
        if r["name"] == name:
            return r
    return None


# --------------------------------------------------------------------------- one fold


def _description(name: str) -> str:
    return _EXTRA_ROWS.get(name) or CANDIDATES[name].description


def _table(engine: AxisEngine, unit: int, level, auto: str) -> dict:
    """Table 1 of `unit`, its candidates trained on the training units of `level`."""
    u = engine.units[unit]
    rate = u.rate_hz
    train = [g for g in engine.train_units(level) if g != unit]
    series: dict[str, np.ndarray] = {"raw": u.raw, "wp_denoised": u.dn}
    extra: dict[str, dict] = {}
    series["grnn_only"] = engine.raw_series(unit, level)
    extra["grnn_only"] = {"sigma": engine.sigma("paper", level)}
    series["least_squares"] = engine.least_squares_series(unit, level)
    for name in engine.rows:
        if name == "identity":
            continue
        out = engine.series(name, unit, level)
        if out is None:  # it cannot be fitted on this fold's training runs
            continue
        series[name] = out
        extra[name] = {"sigma": engine.sigma(name, level)}
        if name == "paper":
            series["paper_no_output_denoise"] = u.raw - engine.values("paper", unit, level)
            extra["paper_no_output_denoise"] = extra["paper"]
    served = u.dn if auto == "identity" else engine.series(auto, unit, level)
    if served is not None:  # a named candidate this fold's training runs cannot fit: no row
        series["auto"] = served
        extra["auto"] = {"choice": auto, "sigma": engine.sigma(auto, level)}
    raw_m = metrics(u.score(u.raw))
    rows = []
    for name in ROW_ORDER:
        if name not in series:
            continue
        scored = u.score(series[name])  # a fold of one run: its blocks' cores
        m = metrics(scored)
        r = {"name": name, "description": _description(name), **m, **reductions(m, raw_m)}
        r["allan_adev_mg"] = allan_deviation(scored, rate) if name in _ALLAN_ROWS else {}
        r.update(extra.get(name, {}))
        rows.append(r)
    t = u.t
    return {
        "axis": engine.axis,
        "validation_run": u.name,
        "training_runs": [engine.units[g].name for g in train],
        "n_samples": int(len(u.score(t))),
        "duration_s": float(t[-1] - t[0]),
        "mean_rate_hz": rate,
        "anchor_s": engine.anchor_s,
        "scheme": engine.scheme,
        "rows": rows,
    }


def _median(values: list) -> float | None:
    vals = [v for v in values if v is not None]
    return _f(np.median(vals)) if vals else None


def median_rows(tables: Sequence[Mapping]) -> list[dict]:
    """Per row name (Table-1 order): the median over the folds of every metric and
    reduction, and the worst fold's RMS (`rms_worst`)."""
    names = [n for n in ROW_ORDER if any(r["name"] == n for tab in tables for r in tab["rows"])]
    out = []
    for name in names:
        present = [r for tab in tables for r in tab["rows"] if r["name"] == name]
        med = {"name": name, "description": present[0].get("description", "")}
        for k in METRIC_KEYS + REDUCTION_KEYS:
            med[k] = _median([r.get(k) for r in present])
        med["rms_worst"] = _f(max(r["rms"] for r in present))
        taus = present[0].get("allan_adev_mg", {})
        med["allan_adev_mg"] = {
            tau: _median([r.get("allan_adev_mg", {}).get(tau) for r in present]) for tau in taus
        }
        med["n_folds"] = len(present)
        out.append(med)
    return out


def evaluate_engine(engine: AxisEngine) -> dict:
    """One axis's evaluation from a nested engine (see the module docstring)."""
    served = engine.choose(None)
    entry: dict = {
        "scheme": engine.scheme,
        "buffer_s": engine.buffer_s,  # a single run's folds: what each block's ends leave out
        "anchor_s": engine.anchor_s,
        "candidates": list(engine.rows),
        "eligible": list(engine.eligible),
        "served": {"choice": served.name, "sigma": served.sigma, **served.evidence},
        "notes": list(engine.notes),
        "loro": None,
        "validation": None,
    }
    if len(engine.levels) > 1:
        folds, choices, scored = [], [], []
        for k in range(engine.n):
            engine.report("evaluating", 0.8 + 0.2 * k / engine.n)
            choice = engine.choose(k)
            choices.append({"fold": engine.units[k].name, "choice": choice.name, **choice.evidence})
            folds.append(_table(engine, k, k, choice.name))
            scored.append(_calibrate(engine, k, choice.name))
        entry["loro"] = {
            "scheme": engine.scheme,
            "validated": [f["validation_run"] for f in folds],
            "folds": folds,
            "median": median_rows(folds),
            "choices": choices,
        }
        usable = [s for s in scored if s is not None]
        entry["calibration"] = {
            **summarise_calibration(usable),
            "averaging_s": AVERAGING_S,
            "folds": [
                None if s is None else {"fold": engine.units[k].name, **summarise_calibration([s])}
                for k, s in enumerate(scored)
            ],
        }
    if engine.validation is not None:
        entry["validation"] = _table(engine, engine.validation, None, served.name)
    return entry


def _calibrate(engine: AxisEngine, k: int, name: str) -> dict | None:
    """Outer fold `k`'s error model (of its choice, from its training runs' own held-out
    residuals) scored on run `k`'s output: its 60 s means and their σ; None when the fold
    has too few training units for an error model."""
    model = engine.error_model(name, k)
    error = engine.series(name, k, k, raw=True) if model is not None else None
    if model is None or error is None:
        return None
    u = engine.units[k]
    temp = None if u.temp is None else u.score(u.temp)
    return calibration(model, engine.residual(k, error), temp)


def serve(engine: AxisEngine, entry: dict) -> Choice | None:
    """Under the automatic choice, identity in place of a choice that its own evaluation
    shows worse than raw: the gate's test (`quality_gate`), which would hold back a named
    method, makes the automatic choice serve identity on that axis instead; the entry then
    says why. None: serve the engine's choice."""
    served = entry["served"]["choice"]
    if engine.config.candidate is not None or served == "identity":
        return None
    gate = quality_gate(entry, served)
    if gate["passed"]:
        return None
    reason = f"identity, not {gate['reason']}; the axis is not made worse"
    evidence = {**entry["served"], "chosen": "identity", "reason": reason, "instead_of": served}
    evidence.pop("choice", None)
    evidence.pop("sigma", None)
    entry["served"] = {"choice": "identity", "sigma": None, **evidence}
    return Choice("identity", None, evidence)


def quality_gate(axis_entry: Mapping, served: str) -> dict:
    """Whether an axis's served model is worse than raw on its own leave-one-run-out.

    The served candidate's row (its σ chosen inside each fold) against raw scored like
    every other row, after the same output denoising (the wp_denoised row, which is also
    the identity candidate's): held back when its median RMS exceeds raw's.
    """
    loro = axis_entry.get("loro")
    if not loro:
        return {"passed": True, "reason": "no leave-one-run-out to judge by"}
    model = row(loro, "wp_denoised" if served == "identity" else served)
    raw = row(loro, "wp_denoised")
    if model is None or raw is None:
        return {"passed": True, "reason": f"no {served} row to judge by"}
    passed = model["rms"] <= raw["rms"]
    verdict = "not worse than" if passed else "worse than"
    return {
        "passed": bool(passed),
        "model_rms_median_mg": model["rms"],
        "raw_rms_median_mg": raw["rms"],
        "reason": (
            f"{served}: leave-one-run-out median RMS {model['rms']:.4g} mg, {verdict} raw "
            f"({raw['rms']:.4g} mg)"
        ),
    }


# --------------------------------------------------------------------------- service entry


def axis_entry(engine: AxisEngine) -> tuple[dict, Choice | None]:
    """One axis's evaluation with its quality gate, and the choice to serve instead of the
    engine's (`serve`), or None."""
    entry = evaluate_engine(engine)
    instead = serve(engine, entry)
    entry["gate"] = quality_gate(entry, entry["served"]["choice"])
    return entry, instead


def fit_and_evaluate(
    model,
    runs: Sequence,
    validation_run=None,
    progress: Callable[[str, float], None] | None = None,
) -> dict:
    """Fit `model` (a `models.drift.DriftModel`) on `runs` and return its evaluation
    (JSON-serialisable): each axis's engine serves both, one axis at a time."""
    axes: dict[str, dict] = {}
    runs = [r for r in runs if r is not validation_run]

    def evaluate(axis: str, engine: AxisEngine) -> Choice | None:
        axes[axis], instead = axis_entry(engine)
        return instead

    model.fit(runs, validation_run, evaluate, progress)
    return jsonable(
        {"schema": SCHEMA, "params": model.get_params(), "axes": axes}, finite_only=True
    )


def evaluate_model_version(
    runs: Sequence,
    params: Mapping | None,
    axes: Sequence[str],
    validation_run=None,
    *,
    progress: Callable[[str, float], None] | None = None,
) -> dict:
    """The evaluation of a training request's `params` (DriftModel keyword arguments)."""
    from models.drift import DriftModel

    kwargs = {k: v for k, v in dict(params or {}).items() if k != "axes"}
    return fit_and_evaluate(DriftModel(**kwargs, axes=list(axes)), runs, validation_run, progress)


# --------------------------------------------------------------------------- formatting


def _fmt(v, spec: str) -> str:
    width = int(spec.split(".")[0])
    return f"{'—':>{width}}" if v is None else format(v, spec)


def format_table(table: Mapping, title: str | None = None) -> str:
    """Plain-text Table 1: row, max /mg, mean, std, RMS, the reductions in %, and ADEV.

    A LORO result prints its medians (and the worst fold's RMS)."""
    is_loro = "median" in table and "rows" not in table
    rows = table["median"] if is_loro else table["rows"]
    lines = [title] if title else []
    if is_loro:
        lines.append(f"{table['scheme']}: median over {len(table['folds'])} folds")
        lines.append(
            "auto chose: " + ", ".join(f"{c['fold']}: {c['choice']}" for c in table["choices"])
        )
    else:
        trained = len(table["training_runs"])
        by_runs = table.get("scheme", "leave-one-run-out") == "leave-one-run-out"
        what = "runs" if by_runs else "folds"
        anchor = table.get("anchor_s")
        window = "no anchor window" if anchor is None else f"anchor window W = {anchor:g} s"
        lines.append(
            f"axis {table['axis']}: validation {table['validation_run']} "
            f"({table['n_samples']} samples, {table['duration_s']:.1f} s), trained on "
            f"{trained} {what}; {window}"
        )
    head = (
        f"{'row':<28}{'max /mg':>9}{'mean /mg':>10}{'std /mg':>9}{'RMS /mg':>9}"
        + (f"{'worst RMS':>10}" if is_loro else "")
        + f"{'std red.%':>10}{'RMS red.%':>10}{'ADEV1s':>9}{'ADEV10s':>9}{'ADEV100s':>9}"
    )
    lines.append(head)
    lines.append("-" * len(head))
    for r in rows:
        a = r.get("allan_adev_mg", {})
        lines.append(
            f"{r['name']:<28}{_fmt(r['max_abs'], '9.4f')}{_fmt(r['mean'], '10.4f')}"
            f"{_fmt(r['std'], '9.4f')}{_fmt(r['rms'], '9.4f')}"
            + (_fmt(r.get("rms_worst"), "10.4f") if is_loro else "")
            + f"{_fmt(r['std_reduction_pct'], '10.1f')}{_fmt(r['rms_reduction_pct'], '10.1f')}"
            f"{_fmt(a.get('1'), '9.4f')}{_fmt(a.get('10'), '9.4f')}{_fmt(a.get('100'), '9.4f')}"
        )
    return "\n".join(lines)
