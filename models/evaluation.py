"""The paper's Table 1, for every model version, honestly (ALGORITHM.md §9).

Public API
----------
- `metrics(x) -> {"max_abs", "mean", "std"}` of a drift series (mg; std with ddof = 0).
- `reductions(m, m_raw) -> {"max_reduction_pct", "mean_reduction_pct", "std_reduction_pct"}`:
  100·(1 − |v|/|v_raw|); None when the raw value is 0 (never inf / NaN).
- `allan_deviation(x, rate_hz, taus=(1, 10, 100)) -> {"1": adev | None, ...}`: overlapping
  Allan deviation (allantools.oadev, data_type="freq"); a τ the run is too short for is None.
- `evaluate_validation(train_runs, validation_run, params, axis, anchor_s=None) -> table`:
  rows (in this order, `name` is the stable key) `raw`, `wp_denoised`, `grnn_only`,
  `least_squares`, `paper`, `paper_no_output_denoise`, `offset_only_anchor`, `anchored`,
  `temperature`, `temperature_only` (the last two only when every run has temperature).
  Each row: name, description, max_abs, mean, std, the three reductions vs `raw`, and
  `allan_adev_mg`. Rows that cannot be computed are left out with a reason in `notes`.
- `leave_one_run_out(runs, params, axis) -> {"folds": [table], "median": [row], ...}`.
- `evaluate_model_version(runs, params, axes, validation_run=None) -> dict` (JSON-safe):
  per axis `loro` and `validation`.
- `format_table(table) -> str`: plain-text Table 1 (also accepts a LORO result: medians).

Definitions
-----------
drift = measured − reference (mg), v = the validation run's drift. `params` are DriftModel
keyword arguments (wavelet, level, alpha, mode, best_basis, threshold, sigma, features).

- wp_denoised: wp_denoise(v) with those parameters and its own BM threshold.
- grnn_only: DriftModel(denoise=False) on the raw training drift; v − ĝ(t); σ = the paper
  model's σ (option_sigma="main") or its own search ("auto").
- least_squares: cubic polynomial of drift vs t on all training samples; v − p(t).
- paper: DriftModel(params) (trained on the BM-WP-denoised training drift);
  compensate(..., denoise="batch"): the validation run denoised with the model's frozen
  threshold, minus ĝ(t).
- paper_no_output_denoise: same model, compensate(..., denoise="off"): v − ĝ(t).
- offset_only_anchor: no shape. Samples in the first W s: the training runs' mean offset
  over their first W s is subtracted; later samples: this run's own mean raw drift over its
  first W s. Output denoised like the paper row, so it differs from `anchored` only by the
  shape model.
- anchored: DriftModel(anchor_s=W, σ as grnn_only), compensate(anchor_s=W, denoise="batch").
- temperature / temperature_only: features ("t", "temperature") / ("temperature",), their
  own σ search, denoise="batch". Only when every run carries temperature.
W defaults to min(30 s, 10 % of the validation run's duration) and is stated in the table.
The validation drift is handed to each model on the model's training reference, so runs
recorded with other references (orientations) are compared drift to drift.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence

import allantools
import numpy as np

from models.drift import DriftModel, Run
from models.wavelet import wp_denoise

__all__ = [
    "ROW_ORDER",
    "DenoiseCache",
    "allan_deviation",
    "default_anchor_s",
    "evaluate_model_version",
    "evaluate_validation",
    "format_table",
    "leave_one_run_out",
    "metrics",
    "reductions",
    "row",
]

SCHEMA = "driftcomp.evaluation/1"
ROW_ORDER = (
    "raw",
    "wp_denoised",
    "grnn_only",
    "least_squares",
    "paper",
    "paper_no_output_denoise",
    "offset_only_anchor",
    "anchored",
    "temperature",
    "temperature_only",
)
ALLAN_TAUS = (1.0, 10.0, 100.0)
DENOISE_KEYS = ("wavelet", "level", "alpha", "mode", "best_basis", "threshold")
METRIC_KEYS = ("max_abs", "mean", "std")
REDUCTION_KEYS = ("max_reduction_pct", "mean_reduction_pct", "std_reduction_pct")
LS_DEGREE = 3

_DESCRIPTIONS = {
    "raw": "validation drift as recorded",
    "wp_denoised": "BM wavelet-packet denoising of the validation drift only",
    "grnn_only": "GRNN on raw training drift (no denoising), raw validation minus it",
    "least_squares": f"degree-{LS_DEGREE} polynomial of drift vs t on the training runs",
    "paper": "the paper: GRNN on denoised drift; validation denoised (frozen threshold) minus it",
    "paper_no_output_denoise": "same model; raw validation minus it",
    "offset_only_anchor": "no shape: own offset over the first W s (training mean inside "
    "the window); output denoised",
    "anchored": "GRNN on drift relative to each run's first-W-s offset; output denoised",
    "temperature": "GRNN on (t, temperature); output denoised",
    "temperature_only": "GRNN on temperature alone; output denoised",
}


# --------------------------------------------------------------------------- metrics


def _f(v) -> float | None:
    """A plain float, or None for None / non-finite."""
    if v is None:
        return None
    v = float(v)
    return v if math.isfinite(v) else None


def metrics(x) -> dict:
    """max |x|, mean and population std (ddof = 0) of a series in mg."""
    x = np.asarray(x, dtype=np.float64)
    if x.size == 0:
        raise ValueError("empty series")
    return {
        "max_abs": float(np.max(np.abs(x))),
        "mean": float(np.mean(x)),
        "std": float(np.std(x, ddof=0)),
    }


def _reduction(v: float, v_raw: float) -> float | None:
    if v_raw is None or v is None or v_raw == 0 or not math.isfinite(v_raw):
        return None
    return _f(100.0 * (1.0 - abs(v) / abs(v_raw)))


def reductions(m: Mapping, m_raw: Mapping) -> dict:
    """Reductions in % against raw: 100·(1 − |v|/|v_raw|) for max, mean, std (None if v_raw = 0)."""
    return {
        "max_reduction_pct": _reduction(m["max_abs"], m_raw["max_abs"]),
        "mean_reduction_pct": _reduction(m["mean"], m_raw["mean"]),
        "std_reduction_pct": _reduction(m["std"], m_raw["std"]),
    }


def mean_rate_hz(t_s) -> float:
    """Mean sample rate (N − 1) / (t_last − t_first)."""
    t = np.asarray(t_s, dtype=np.float64)
    if len(t) < 2 or t[-1] <= t[0]:
        raise ValueError("need at least two increasing timestamps")
    return float((len(t) - 1) / (t[-1] - t[0]))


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
        t_used, adev, _err, _ns = allantools.oadev(x, rate=rate_hz, data_type="freq", taus=[tau])
        out[key] = _f(adev[0]) if len(adev) else None
    return out


def _make_row(name: str, series, raw_metrics: Mapping | None, rate_hz: float, **extra) -> dict:
    m = metrics(series)
    r = dict(name=name, description=_DESCRIPTIONS.get(name, ""), **m)
    r.update(reductions(m, raw_metrics if raw_metrics is not None else m))
    r["allan_adev_mg"] = allan_deviation(series, rate_hz)
    r.update(extra)
    return r


def row(table: Mapping, name: str) -> dict | None:
    """The row called `name` of a table (or of a LORO result's medians), or None."""
    rows = table["rows"] if "rows" in table else table["median"]
    for r in rows:
        if r["name"] == name:
            return r
    return None


def default_anchor_s(run: Run) -> float:
    """W = min(30 s, 10 % of the run's duration)."""
    t = np.asarray(run.t_s, dtype=np.float64)
    return float(min(30.0, 0.1 * (t[-1] - t[0])))


# --------------------------------------------------------------------------- helpers


class DenoiseCache:
    """Denoised drift per (run, axis), computed once."""

    def __init__(self, denoise_params: Mapping):
        self.params = dict(denoise_params)
        self._dn: dict = {}

    def denoised(self, run: Run, axis: str) -> np.ndarray:
        key = (id(run), axis)
        if key not in self._dn:
            self._dn[key] = (run, np.asarray(wp_denoise(run.drift(axis), **self.params).signal))
        return self._dn[key][1]


def _split_params(params: Mapping | None) -> tuple[dict, dict]:
    params = dict(params or {})
    for k in ("axes", "denoise", "anchor_s"):
        params.pop(k, None)
    dn = {k: params[k] for k in DENOISE_KEYS if k in params}
    return dn, params


def _window_mask(t: np.ndarray, w: float) -> np.ndarray:
    mask = (t - t[0]) < w
    mask[0] = True  # at least one sample
    return mask


def _has_temperature(runs: Sequence[Run]) -> bool:
    return all(r.temperature_c is not None for r in runs)


def _run_name(run: Run, i: int | None = None) -> str:
    if run.run_id is not None:
        return str(run.run_id)
    return f"run-{i}" if i is not None else "run"


# Below this many kernel evaluations (queries × patterns) the exact GRNN is cheaper than
# building the streaming FastPredictor (a table over the whole time range, ~0.3 s).
_EXACT_PREDICT_MAX = 4_000_000


def _fit(train: Sequence[Run], axis: str, model_params: Mapping, **kw) -> DriftModel:
    p = dict(model_params)
    p.update(kw)
    p["axes"] = [axis]
    return DriftModel(**p).fit(train)


def _exact_is_cheap(model: DriftModel, axis: str, n_queries: int) -> bool:
    """For one batch of a small model the exact GRNN sum is cheaper than building the
    streaming fast predictor (they agree to ~1e-8 mg)."""
    grnn = model.grnn_[axis]
    return len(getattr(grnn, "centres_", ())) * n_queries <= _EXACT_PREDICT_MAX


# --------------------------------------------------------------------------- one validation


def evaluate_validation(
    train_runs: Sequence[Run],
    validation_run: Run,
    params: Mapping | None,
    axis: str,
    anchor_s: float | None = None,
    *,
    option_sigma: str = "main",
    temperature_sigma: float | str | Mapping = "auto",
    temperature_rows: bool = True,
    paper_model: DriftModel | None = None,
    cache: DenoiseCache | None = None,
) -> dict:
    """Table 1 for one validation run (see the module docstring for every row).

    anchor_s: W for the anchoring rows (None: params["anchor_s"] if given, else
    min(30 s, 10 % of the validation run's duration)). option_sigma: "main" reuses the paper
    model's σ for grnn_only and anchored, "auto" searches σ for each. paper_model: an already
    fitted paper model on exactly `train_runs` (skips that fit). temperature_sigma: σ of the
    temperature rows: "auto" (their own search), a float (σ in the scaled units of every
    feature: 1 s, 1 °C), or a mapping row name -> either.
    """
    if not train_runs:
        raise ValueError("need at least one training run")
    params = dict(params or {})
    w_given = anchor_s if anchor_s is not None else params.get("anchor_s")
    dn_params, model_params = _split_params(params)
    cache = cache if cache is not None else DenoiseCache(dn_params)
    notes: list[str] = []

    t = np.asarray(validation_run.t_s, dtype=np.float64)
    rate = mean_rate_hz(t)
    dt = np.diff(t)
    if dt.max() > 1.5 * dt.min():
        notes.append(
            f"irregular sample times (spacing {dt.min():.3g}..{dt.max():.3g} s): Allan deviation "
            f"uses the mean rate {rate:.4g} Hz"
        )
    v = validation_run.drift(axis)
    ref = float(validation_run.reference_mg.get(axis, 0.0))
    temp_v = validation_run.temperature_c
    dn_v = cache.denoised(validation_run, axis)
    w = float(w_given) if w_given is not None else default_anchor_s(validation_run)
    w_src = "given" if w_given is not None else "min(30 s, 10 % of the validation duration)"

    rows: list[dict] = []
    raw_m = metrics(v)
    rows.append(_make_row("raw", v, None, rate))

    def add(name: str, series, **extra):
        rows.append(_make_row(name, series, raw_m, rate, **extra))

    add("wp_denoised", dn_v)

    # the paper's model first: its σ is reused by the option rows
    sigma_main = None
    paper = paper_model
    try:
        if paper is None:
            paper = _fit(train_runs, axis, model_params)
        sigma_main = _f(paper.sigma_[axis])
    except Exception as e:  # noqa: BLE001 - reported, never faked
        notes.append(f"paper, paper_no_output_denoise: model could not be fitted ({e!r})")
        paper = None

    def apply(model: DriftModel, denoise: str = "off", **kw) -> np.ndarray:
        """The validation drift compensated by `model` (mg). The drift is put on the model's
        training reference first, so that an anchored offset is measured against the same
        input even when the runs' references differ (e.g. other orientations)."""
        ref_m = float(model.reference_mg_[axis])
        exact = _exact_is_cheap(model, axis, len(t))
        out = model.compensate(
            t, {axis: v + ref_m}, temperature_c=temp_v, denoise=denoise, exact=exact, **kw
        )
        return np.asarray(out[axis], dtype=np.float64) - ref_m

    opt_sigma = sigma_main if option_sigma == "main" and sigma_main is not None else None
    sig_kw = {"sigma": opt_sigma} if opt_sigma is not None else {}

    # grnn_only: raw training drift, no denoising anywhere
    try:
        m = _fit(train_runs, axis, model_params, denoise=False, **sig_kw)
        add("grnn_only", apply(m), sigma=_f(m.sigma_[axis]))
    except Exception as e:  # noqa: BLE001
        notes.append(f"grnn_only: omitted ({e!r})")

    # least squares, degree 3, on every training sample
    t_all = np.concatenate([np.asarray(r.t_s, dtype=np.float64) for r in train_runs])
    d_all = np.concatenate([r.drift(axis) for r in train_runs])
    if len(np.unique(t_all)) > LS_DEGREE:
        poly = np.polynomial.Polynomial.fit(t_all, d_all, LS_DEGREE)
        add("least_squares", v - poly(t), coefficients=[_f(c) for c in poly.convert().coef])
    else:
        notes.append(f"least_squares: fewer than {LS_DEGREE + 1} distinct training times")

    # output denoising of the option rows: the paper model's frozen threshold, as "batch"
    if paper is not None:
        add("paper", apply(paper, "batch"), sigma=sigma_main)
        add("paper_no_output_denoise", apply(paper), sigma=sigma_main)
        ref_p = float(paper.reference_mg_[axis])
        den_out = np.asarray(paper.denoise_window(axis, v + ref_p), dtype=np.float64) - ref_p
    else:
        den_out = dn_v
        notes.append("offset_only_anchor: output denoised with its own threshold (no paper model)")

    # offset-only anchor: the baseline any shape model must beat
    mask_v = _window_mask(t, w)
    train_offsets = [
        float(np.mean(r.drift(axis)[_window_mask(np.asarray(r.t_s, float), w)])) for r in train_runs
    ]
    train_offset = float(np.mean(train_offsets))
    own_offset = float(np.mean(v[mask_v]))
    offset = np.where(mask_v, train_offset, own_offset)
    add(
        "offset_only_anchor",
        den_out - offset,
        anchor_s=w,
        train_offset_mg=train_offset,
        own_offset_mg=own_offset,
    )

    try:
        m = _fit(train_runs, axis, model_params, anchor_s=w, **sig_kw)
        add("anchored", apply(m, "batch", anchor_s=w), anchor_s=w, sigma=_f(m.sigma_[axis]))
    except Exception as e:  # noqa: BLE001
        notes.append(f"anchored: omitted ({e!r})")

    all_runs = [*train_runs, validation_run]
    if not temperature_rows:
        notes.append("temperature, temperature_only: not requested")
    elif _has_temperature(all_runs):
        tp = {k: v_ for k, v_ in model_params.items() if k != "sigma"}
        for name, feats in (
            ("temperature", ("t", "temperature")),
            ("temperature_only", ("temperature",)),
        ):
            try:
                t_sig = (
                    temperature_sigma.get(name, "auto")
                    if isinstance(temperature_sigma, Mapping)
                    else temperature_sigma
                )
                m = _fit(train_runs, axis, tp, features=feats, sigma=t_sig)
                add(name, apply(m, "batch"), sigma=_f(m.sigma_[axis]))
            except Exception as e:  # noqa: BLE001
                notes.append(f"{name}: omitted ({e!r})")
    else:
        missing = [_run_name(r, i) for i, r in enumerate(all_runs) if r.temperature_c is None]
        notes.append(
            "temperature, temperature_only: omitted, runs without temperature: "
            + ", ".join(missing)
        )

    order = {n: i for i, n in enumerate(ROW_ORDER)}
    rows.sort(key=lambda r: order.get(r["name"], len(order)))
    return {
        "schema": SCHEMA,
        "axis": axis,
        "validation_run": _run_name(validation_run),
        "training_runs": [_run_name(r, i) for i, r in enumerate(train_runs)],
        "n_samples": int(len(t)),
        "duration_s": float(t[-1] - t[0]),
        "mean_rate_hz": rate,
        "reference_mg": ref,
        "anchor_s": w,
        "anchor_s_source": w_src,
        "option_sigma": option_sigma,
        "rows": rows,
        "notes": notes,
    }


# --------------------------------------------------------------------------- LORO


def _median(values: list) -> float | None:
    vals = [v for v in values if v is not None]
    return _f(np.median(vals)) if vals else None


def median_rows(tables: Sequence[Mapping]) -> list[dict]:
    """Per row name (Table-1 order): the median over the folds of every metric and reduction."""
    names: list[str] = []
    for tab in tables:
        for r in tab["rows"]:
            if r["name"] not in names:
                names.append(r["name"])
    order = {n: i for i, n in enumerate(ROW_ORDER)}
    names.sort(key=lambda n: order.get(n, len(order)))
    out = []
    for name in names:
        present = [r for tab in tables for r in tab["rows"] if r["name"] == name]
        med = {"name": name, "description": present[0].get("description", "")}
        for k in METRIC_KEYS + REDUCTION_KEYS:
            med[k] = _median([r.get(k) for r in present])
        taus = present[0].get("allan_adev_mg", {})
        med["allan_adev_mg"] = {
            tau: _median([r.get("allan_adev_mg", {}).get(tau) for r in present]) for tau in taus
        }
        med["n_folds"] = len(present)
        out.append(med)
    return out


def leave_one_run_out(
    runs: Sequence[Run],
    params: Mapping | None,
    axis: str,
    anchor_s: float | None = None,
    *,
    option_sigma: str = "main",
    temperature_sigma: float | str | Mapping = "auto",
    temperature_rows: bool = True,
    progress: Callable[[str], None] | None = None,
    cache: DenoiseCache | None = None,
) -> dict:
    """Each run validated once, trained on the others: the per-fold tables and the median of
    every row's metrics and reductions across the folds (`median`, Table-1 order)."""
    if len(runs) < 2:
        raise ValueError("leave-one-run-out needs at least 2 runs")
    dn_params, _ = _split_params(params)
    cache = cache if cache is not None else DenoiseCache(dn_params)
    folds = []
    for i, run in enumerate(runs):
        if progress is not None:
            progress(f"[{axis}] fold {i + 1}/{len(runs)}: validating on {_run_name(run, i)}")
        train = [r for j, r in enumerate(runs) if j != i]
        folds.append(
            evaluate_validation(
                train,
                run,
                params,
                axis,
                anchor_s,
                option_sigma=option_sigma,
                temperature_sigma=temperature_sigma,
                temperature_rows=temperature_rows,
                cache=cache,
            )
        )
    return {
        "schema": SCHEMA,
        "axis": axis,
        "validated": [f["validation_run"] for f in folds],
        "folds": folds,
        "median": median_rows(folds),
    }


# --------------------------------------------------------------------------- service entry


def _jsonable(obj):
    if isinstance(obj, Mapping):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return [_jsonable(v) for v in obj.tolist()]
    if isinstance(obj, bool | np.bool_):
        return bool(obj)
    if isinstance(obj, int | np.integer):
        return int(obj)
    if isinstance(obj, float | np.floating):
        return _f(obj)
    return obj


def evaluate_model_version(
    runs: Sequence[Run],
    params: Mapping | None,
    axes: Sequence[str],
    validation_run: Run | None = None,
    *,
    anchor_s: float | None = None,
    option_sigma: str = "main",
    temperature_sigma: float | str | Mapping = "once",
    temperature_rows: bool = True,
    progress: Callable[[str], None] | None = None,
) -> dict:
    """The evaluation stored with a model version (JSON-serialisable: floats / None / lists).

    {"schema", "params", "notes", "axes": {axis: {"loro": LORO result | None,
    "validation": table | None}}}. `runs` are the training runs; with a `validation_run`
    (not among them) the table trains on all `runs` and validates on it.

    Speed: the paper model's σ is searched in every fold (cheap in 1-D); grnn_only and
    anchored reuse it (option_sigma="main"); the 2-D temperature search is the expensive
    one, so temperature_sigma="once" (default) searches it once on all `runs` and reuses it
    in every fold (stated in `notes`; "auto" searches per fold). temperature_rows=False
    leaves those rows out (with a note) when the caller's time budget matters.
    """
    dn_params, model_params = _split_params(params)
    cache = DenoiseCache(dn_params)
    notes: list[str] = []
    runs = list(runs)
    if validation_run is not None and any(r is validation_run for r in runs):
        runs = [r for r in runs if r is not validation_run]
        notes.append("the validation run was among the training runs; it was left out of them")
    out_axes = {}
    for axis in axes:
        entry: dict = {"loro": None, "validation": None}
        t_sigma = temperature_sigma
        if temperature_sigma == "once" and temperature_rows:
            t_sigma = "auto"
            if len(runs) >= 2 and _has_temperature(runs):
                t_sigma = {}
                tp = {k: v_ for k, v_ in model_params.items() if k != "sigma"}
                for name, feats in (
                    ("temperature", ("t", "temperature")),
                    ("temperature_only", ("temperature",)),
                ):
                    try:
                        m = _fit(runs, axis, tp, features=feats)
                        t_sigma[name] = float(m.sigma_[axis])
                    except Exception:  # noqa: BLE001 - the rows report it themselves
                        t_sigma[name] = "auto"
                notes.append(
                    f"[{axis}] temperature rows: σ searched once on all training runs "
                    f"({', '.join(f'{k} {v:.4g}' for k, v in t_sigma.items() if v != 'auto')}) "
                    "and reused in every fold"
                )
        if len(runs) >= 2:
            entry["loro"] = leave_one_run_out(
                runs,
                params,
                axis,
                anchor_s,
                option_sigma=option_sigma,
                temperature_sigma=t_sigma,
                temperature_rows=temperature_rows,
                progress=progress,
                cache=cache,
            )
        else:
            notes.append(f"[{axis}] leave-one-run-out needs at least 2 runs, got {len(runs)}")
        if validation_run is not None:
            if runs:
                entry["validation"] = evaluate_validation(
                    runs,
                    validation_run,
                    params,
                    axis,
                    anchor_s,
                    option_sigma=option_sigma,
                    temperature_sigma=t_sigma,
                    temperature_rows=temperature_rows,
                    cache=cache,
                )
            else:
                notes.append(f"[{axis}] no training runs for the validation table")
        out_axes[axis] = entry
    return _jsonable(
        {"schema": SCHEMA, "params": dict(params or {}), "notes": notes, "axes": out_axes}
    )


# --------------------------------------------------------------------------- formatting


def _fmt(v, spec: str) -> str:
    width = int(spec.split(".")[0])
    return f"{'—':>{width}}" if v is None else format(v, spec)


def format_table(table: Mapping, title: str | None = None) -> str:
    """Plain-text Table 1: row, max /mg, mean, std, and the three reductions in %.

    A LORO result prints its medians (with the number of folds)."""
    is_loro = "median" in table and "rows" not in table
    rows = table["median"] if is_loro else table["rows"]
    lines = []
    if title:
        lines.append(title)
    if is_loro:
        lines.append(
            f"axis {table['axis']}: leave-one-run-out, median over {len(table['folds'])} folds"
        )
        ws = sorted({f["anchor_s"] for f in table["folds"]})
        lines.append(f"anchor window W = {', '.join(f'{w:g}' for w in ws)} s")
    else:
        lines.append(
            f"axis {table['axis']}: validation run {table['validation_run']} "
            f"({table['n_samples']} samples, {table['duration_s']:.1f} s), trained on "
            f"{len(table['training_runs'])} runs; reference {table['reference_mg']:g} mg"
        )
        lines.append(f"anchor window W = {table['anchor_s']:g} s ({table['anchor_s_source']})")
    head = (
        f"{'row':<25}{'max /mg':>10}{'mean /mg':>11}{'std /mg':>10}"
        f"{'max red.%':>11}{'mean red.%':>12}{'std red.%':>11}"
        f"{'ADEV1s':>9}{'ADEV10s':>9}{'ADEV100s':>9}"
    )
    lines.append(head)
    lines.append("-" * len(head))
    for r in rows:
        a = r.get("allan_adev_mg", {})
        lines.append(
            f"{r['name']:<25}{_fmt(r['max_abs'], '10.4f')}{_fmt(r['mean'], '11.4f')}"
            f"{_fmt(r['std'], '10.4f')}{_fmt(r['max_reduction_pct'], '11.1f')}"
            f"{_fmt(r['mean_reduction_pct'], '12.1f')}{_fmt(r['std_reduction_pct'], '11.1f')}"
            f"{_fmt(a.get('1'), '9.4f')}{_fmt(a.get('10'), '9.4f')}{_fmt(a.get('100'), '9.4f')}"
        )
    notes = [] if is_loro else list(table.get("notes", []))
    if is_loro:
        for f in table["folds"]:
            notes.extend(f"{f['validation_run']}: {n}" for n in f.get("notes", []))
    for n in notes:
        lines.append(f"note: {n}")
    return "\n".join(lines)
