"""Each axis's drift model, chosen from the device's own runs (ALGORITHM.md §7, §9).

Candidates
----------
`CANDIDATES` are the models an axis can be served with: no compensation (identity),
offset-only anchoring, the paper's GRNN on time, the anchored GRNN on time, the PX4-style
cubic in temperature, a GRNN on temperature and a GRNN on (time, temperature) with one σ per
feature, each of the last three also anchored. An *anchored* candidate learns the drift
relative to each run's mean over its first W seconds and takes a stream's own offset from
its first W seconds; the others predict the drift itself.

Which are considered (`eligible`):
- anchored ones only when the request gives an anchor window W (`anchor_s`): a client must
  declare its first W seconds static, and with W the baseline is offset-only anchoring;
  never with a single run, whose one power-on cannot show how the turn-on offset repeats;
- temperature ones only when every run carries temperature and the runs together span at
  least `min_temperature_span_c` (10 °C, as ArduPilot asks before it fits a cubic).

Selection
---------
The cross-validation units are the runs (leave-one-run-out), or, with a single run,
`n_blocks` contiguous blocks of it. A candidate's error on a unit is the RMS of that unit's
denoised drift minus the candidate's prediction trained on the other units (relative to the
unit's own offset for anchored candidates); a GRNN candidate's σ is chosen by its own
one-standard-error search (`models.grnn.choose_sigma`) on the same training units.

The rule (`choose`): the candidates are listed simplest first, the baseline leading (offset-
only anchoring with an anchor window, else identity); the first whose mean fold error is
within one standard error (over folds) of the best's is chosen, as σ is chosen within a
GRNN (`models.grnn.choose_sigma`). With fewer than three folds the baseline is served.

Nesting: `AxisEngine(nested=True)` repeats the whole choice inside every outer fold, on that
fold's training units only, so the reported "auto" figure never saw its held-out run. All
of it comes from one pass over each σ grid: `models.grnn.LatticeCV` scores any subset of
the units from the same per-unit convolutions, and `models.thermal.CubicSums` fits the
cubic of any subset from per-unit sums. Every run is denoised once.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from models.grnn import GRNN, LatticeCV, choose_sigma, cv_steps, sigma_grid
from models.thermal import CubicInTemperature, CubicSums
from models.wavelet import WPDenoiseResult, wp_denoise

__all__ = [
    "CANDIDATES",
    "AxisEngine",
    "Candidate",
    "Choice",
    "SelectionConfig",
    "choose",
    "method_candidate",
]

#: Input scales of the GRNN features: σ is reported in seconds and °C.
FEATURE_SCALES = {"t": 1.0, "temperature": 1.0}
#: Temperature candidates need at least this span over the runs (°C).
MIN_TEMPERATURE_SPAN_C = 10.0
#: The anchor window used for the anchored rows when the request gives none: min(30 s,
#: 10 % of the shortest run).
DEFAULT_ANCHOR_MAX_S = 30.0

Progress = Callable[[str, float], None]


@dataclass(frozen=True)
class Candidate:
    """One model an axis can be served with."""

    name: str
    shape: str  # "none" | "grnn" | "cubic"
    features: tuple[str, ...]
    anchored: bool
    description: str

    @property
    def uses_temperature(self) -> bool:
        return "temperature" in self.features

    @property
    def offset_after_shape(self) -> bool:
        """How an anchored candidate takes a run's own offset from its first W s: a shape
        of time is learnt relative to that offset (the window's mean drift); a shape of
        temperature is fitted with one offset per run, and the window's offset is what the
        shape leaves there (the window's temperature differs from one power-on to the
        next)."""
        return self.anchored and self.uses_temperature


CANDIDATES: dict[str, Candidate] = {
    c.name: c
    for c in (
        Candidate("identity", "none", (), False, "no compensation"),
        Candidate(
            "offset_only_anchor",
            "none",
            (),
            True,
            "no shape: the device's own offset over its first W s",
        ),
        Candidate("paper", "grnn", ("t",), False, "the paper: GRNN of drift against time"),
        Candidate(
            "anchored", "grnn", ("t",), True, "GRNN of drift against time, relative to the offset"
        ),
        Candidate(
            "cubic_temperature", "cubic", ("temperature",), False, "PX4-style cubic in temperature"
        ),
        Candidate(
            "anchored_cubic_temperature",
            "cubic",
            ("temperature",),
            True,
            "ArduPilot-style: cubic in temperature without constant, plus the own offset",
        ),
        Candidate("temperature_only", "grnn", ("temperature",), False, "GRNN on temperature"),
        Candidate(
            "temperature",
            "grnn",
            ("t", "temperature"),
            False,
            "GRNN on (t, temperature), one σ per feature",
        ),
    )
}

#: Simplicity order, anchored before absolute within a shape.
_SHAPES = (
    ("offset_only_anchor", "identity"),
    ("anchored", "paper"),
    ("anchored_cubic_temperature", "cubic_temperature"),
    ("temperature_only",),
    ("temperature",),
)


def method_candidate(method: str, features: Sequence[str], anchored: bool) -> str:
    """The candidate an explicit `method` names ("paper": a GRNN on `features`)."""
    if method == "identity":
        return "identity"
    if method == "offset":
        if not anchored:
            raise ValueError("method 'offset' needs an anchor window (anchor_s)")
        return "offset_only_anchor"
    if method == "cubic":
        return "anchored_cubic_temperature" if anchored else "cubic_temperature"
    if method != "paper":
        raise ValueError(f"unknown method {method!r}")
    feats = tuple(f for f in ("t", "temperature") if f in features)
    if feats == ("t",):
        return "anchored" if anchored else "paper"
    if anchored:
        raise ValueError(
            "anchoring applies to a GRNN on time alone and to the cubic; a GRNN on "
            "temperature predicts the drift itself"
        )
    return {("temperature",): "temperature_only", ("t", "temperature"): "temperature"}[feats]


@dataclass(frozen=True)
class SelectionConfig:
    """How an axis's candidates are trained and chosen (from a training request's params).

    denoiser: `wp_denoise` keyword arguments; denoise: False trains on the raw drift.
    sigma: "auto" or a fixed GRNN σ (scaled units). anchor_s: the anchor window W, or
    None. candidate: an explicitly named candidate, or None for the automatic choice.
    """

    denoiser: dict = field(default_factory=dict)
    denoise: bool = True
    sigma: float | str = "auto"
    anchor_s: float | None = None
    candidate: str | None = None
    min_temperature_span_c: float = MIN_TEMPERATURE_SPAN_C
    n_blocks: int = 5


@dataclass
class Choice:
    """The candidate chosen on some training units, with the evidence."""

    name: str
    sigma: float | list[float] | None
    evidence: dict


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


#: A choice beyond the baseline needs at least this many folds: a standard error from
#: two numbers is not one.
MIN_FOLDS = 3


def choose(order: Sequence[str], errors: dict[str, np.ndarray]) -> tuple[str, dict]:
    """The one-standard-error choice among candidates `order` (simplest first, the baseline
    leading) from their per-fold errors (each an array over the same folds): the first
    whose mean error is within one standard error (over folds) of the best one's mean;
    the baseline with fewer than `MIN_FOLDS` folds. Returns (name, evidence)."""
    names = [n for n in order if n in errors]
    means = {n: float(np.mean(errors[n])) for n in names}
    best = min(names, key=lambda n: means[n])
    folds = errors[best].size
    se = float(np.std(errors[best], ddof=1) / math.sqrt(folds)) if folds > 1 else 0.0
    reach = means[best] + se
    rows = {}
    for n in names:
        rows[n] = {
            "fold_errors_mg": [float(e) for e in errors[n]],
            "mean_error_mg": means[n],
            "excess_over_best_mg": means[n] - means[best],
            "within_one_se": means[n] <= reach,
        }
    chosen = next(n for n in names if rows[n]["within_one_se"])
    if folds < MIN_FOLDS:
        chosen = names[0]
        reason = f"{chosen}: the baseline; {folds} folds are too few to choose another"
    elif chosen == names[0]:
        reason = f"{chosen}: the baseline; no candidate beats it by more than one standard error"
    elif chosen == best:
        reason = f"{chosen}: the best, and no simpler candidate is within one standard error of it"
    else:
        reason = f"{chosen}: the simplest candidate within one standard error of the best ({best})"
    return chosen, {
        "chosen": chosen,
        "best": best,
        "baseline": names[0],
        "standard_error_mg": se,
        "reason": reason,
        "candidates": rows,
    }


# --------------------------------------------------------------------------- units


@dataclass
class _Unit:
    """One cross-validation unit: a run, or a block of the single run."""

    name: str
    t: np.ndarray
    temp: np.ndarray | None
    raw: np.ndarray  # drift, mg
    dn: np.ndarray  # denoised drift (the raw drift when not denoising)
    offset: float  # mean raw drift over the first W s (runs only; nan for blocks)
    window: np.ndarray  # the samples within the first W s


def _window(t: np.ndarray, w: float) -> np.ndarray:
    mask = (t - t[0]) < w
    mask[0] = True  # at least one sample
    return mask


class AxisEngine:
    """Every candidate of one axis, scored and chosen on the device's runs.

    runs: the training runs (models.drift.Run). validation: a held-out run scored but never
    trained on. nested: also choose inside every outer fold (for the evaluation).
    """

    def __init__(
        self,
        runs: Sequence,
        axis: str,
        config: SelectionConfig,
        validation=None,
        nested: bool = True,
        progress: Progress | None = None,
    ) -> None:
        self.axis, self.config = axis, config
        self.runs = list(runs)
        self.notes: list[str] = []
        self._progress = progress
        self.denoised: list[WPDenoiseResult | None] = []
        self._build_units(validation)
        self.n = len(self.units) - (1 if self.validation is not None else 0)
        self._base = [] if self.validation is None else [self.validation]
        self.levels: list[int | None] = [None] + (list(range(self.n)) if nested else [])
        self.rows, self.eligible = self._candidates()
        self._fit_cubics()
        self._search_grnns()

    # ------------------------------------------------------------ setup

    def _build_units(self, validation) -> None:
        cfg, axis = self.config, self.axis
        all_runs = self.runs + ([validation] if validation is not None else [])
        denoised = []
        for i, run in enumerate(all_runs):
            self.report("denoising", 0.1 * i / len(all_runs))
            raw = run.drift(axis)
            res = wp_denoise(raw, **cfg.denoiser) if cfg.denoise else None
            self.denoised.append(res)
            denoised.append(raw if res is None else np.asarray(res.signal))
        durations = [float(r.t_s[-1] - r.t_s[0]) for r in self.runs]
        self.anchor_s = cfg.anchor_s
        self.window_s = (
            float(cfg.anchor_s)
            if cfg.anchor_s is not None
            else float(min(DEFAULT_ANCHOR_MAX_S, 0.1 * min(durations)))
        )
        units: list[_Unit] = []
        if len(self.runs) >= 2:
            self.scheme = "leave-one-run-out"
            for i, run in enumerate(self.runs):
                units.append(self._unit(_run_name(run, i), run, denoised[i], slice(None)))
        else:
            k = int(cfg.n_blocks)
            run = self.runs[0]
            n = run.n_samples
            if n < 2 * k:
                raise ValueError(f"a single run needs at least {2 * k} samples for {k} blocks")
            self.scheme = f"blocked-{k}"
            edges = [(i * n) // k for i in range(k + 1)]
            for i in range(k):
                part = slice(edges[i], edges[i + 1])
                units.append(self._unit(f"block {i + 1}/{k}", run, denoised[0], part, block=True))
        self.validation = None
        if validation is not None:
            self.validation = len(units)
            units.append(self._unit(_run_name(validation), validation, denoised[-1], slice(None)))
        self.units = units

    def _unit(self, name, run, dn, part: slice, block: bool = False) -> _Unit:
        t = np.asarray(run.t_s, dtype=np.float64)[part]
        raw = run.drift(self.axis)[part]
        temp = None if run.temperature_c is None else np.asarray(run.temperature_c, float)[part]
        window = _window(t, self.window_s)
        offset = float("nan") if block else float(np.mean(raw[window]))
        return _Unit(name, t, temp, raw, np.asarray(dn)[part], offset, window)

    def _candidates(self) -> tuple[list[str], list[str]]:
        """(rows: every candidate evaluated, eligible: those the automatic choice weighs)."""
        cfg = self.config
        runs_are_units = self.scheme == "leave-one-run-out"
        has_temp = all(u.temp is not None for u in self.units)
        span = 0.0
        if has_temp:
            temps = np.concatenate([u.temp for u in self.units[: self.n]])
            span = float(temps.max() - temps.min())
        temp_ok = has_temp and span >= cfg.min_temperature_span_c
        if has_temp and not temp_ok:
            self.notes.append(
                f"temperature candidates: the runs span {span:.2f} °C, under "
                f"{cfg.min_temperature_span_c:g} °C"
            )
        elif not has_temp:
            self.notes.append("temperature candidates: not every run carries temperature")
        if not runs_are_units:
            self.notes.append(
                "anchored candidates: not with a single run (one power-on cannot show how "
                "the turn-on offset repeats)"
            )
        rows = [
            name
            for pair in _SHAPES
            for name in pair
            if (runs_are_units or not CANDIDATES[name].anchored)
            and (temp_ok or not CANDIDATES[name].uses_temperature or name == cfg.candidate)
        ]
        # simplest first, anchored before absolute within a shape: with an anchor window
        # offset-only anchoring leads, without one identity does
        anchor = cfg.anchor_s is not None and runs_are_units
        eligible = [
            name
            for name in rows
            if (anchor or not CANDIDATES[name].anchored)
            and (temp_ok or not CANDIDATES[name].uses_temperature)
        ]
        if cfg.candidate is not None and cfg.candidate not in rows:
            raise ValueError(f"candidate {cfg.candidate!r} cannot be fitted on these runs")
        return rows, eligible

    def report(self, stage: str, fraction: float) -> None:
        """Tell the progress callback how far this axis is (0 … 1): denoising to 0.1, the
        σ searches to 0.8, the evaluation's tables (`models.evaluation`) the rest."""
        if self._progress is not None:
            self._progress(stage, min(1.0, max(0.0, fraction)))

    # ----------------------------------------------------- training sets

    def train_units(self, level: int | None) -> list[int]:
        """Units trained on at `level` (None: every training unit; k: all but k)."""
        return [u for u in range(self.n) if u != level]

    def _excluded(self, level: int | None) -> list[int]:
        return self._base + ([] if level is None else [level])

    def _shifts(self, anchored: bool) -> np.ndarray | None:
        if not anchored:
            return None
        return np.array([0.0 if math.isnan(u.offset) else u.offset for u in self.units])

    def target(self, unit: int, anchored: bool) -> np.ndarray:
        u = self.units[unit]
        return u.dn - u.offset if anchored else u.dn

    # ------------------------------------------------------------- cubic

    def _fit_cubics(self) -> None:
        self._cubic_sums = None
        if any(CANDIDATES[name].shape == "cubic" for name in self.rows):
            self._cubic_sums = CubicSums([u.temp for u in self.units], [u.dn for u in self.units])

    def cubic(
        self, anchored: bool, units: Sequence[int]
    ) -> tuple[CubicInTemperature | None, dict[int, float]]:
        """The cubic of the units' denoised drift: PX4's (absolute), or ArduPilot's
        without constant and with one offset per unit (anchored); (None, {}) when they span
        too little temperature."""
        if not anchored:
            return self._cubic_sums.fit(units), {}
        fit = self._cubic_sums.fit_with_offsets(units)
        return (None, {}) if fit is None else fit

    def own_offset(self, name: str, unit: int, shape: np.ndarray) -> float:
        """A unit's own offset from its first W s for anchored candidate `name` (see
        `Candidate.offset_after_shape`), given the candidate's shape at its samples."""
        u = self.units[unit]
        if CANDIDATES[name].offset_after_shape:
            return float(np.mean(u.raw[u.window] - shape[u.window]))
        return u.offset

    # -------------------------------------------------------------- GRNN

    def design(self, unit: int, features: tuple[str, ...]) -> np.ndarray:
        u = self.units[unit]
        cols = [u.t if f == "t" else u.temp for f in features]
        return np.column_stack([c / FEATURE_SCALES[f] for c, f in zip(cols, features, strict=True)])

    def _search_grnns(self) -> None:
        """Per GRNN feature set: the lattice, the σ grid and the fold errors of every level
        (absolute and anchored targets), in one pass over the grid."""
        self._cv: dict[tuple, LatticeCV] = {}
        self._cv_raw: LatticeCV | None = None
        self._ls_sums: CubicSums | None = None
        self._grid: dict[tuple, np.ndarray] = {}
        self._curves: dict[tuple, dict] = {}
        self._sigma: dict[tuple, dict] = {}
        self._unit_sigma: dict[tuple, np.ndarray] = {}  # one training unit's own search
        sets: dict[tuple, set[bool]] = {}
        for name in self.rows:
            c = CANDIDATES[name]
            if c.shape == "grnn":
                sets.setdefault(c.features, set()).add(c.anchored)
        for s_i, (features, variants) in enumerate(sets.items()):
            xs = np.concatenate([self.design(i, features) for i in range(len(self.units))])
            y = np.concatenate([u.dn for u in self.units])
            groups = np.concatenate([np.full(len(u.t), i) for i, u in enumerate(self.units)])
            if isinstance(self.config.sigma, str):
                grid = sigma_grid(xs)
            else:
                grid = np.full((1, len(features)), float(self.config.sigma))
            cv = LatticeCV(xs, y, groups, len(self.units), cv_steps(xs, grid.min(axis=0)))
            self._cv[features], self._grid[features] = cv, grid
            curves = {
                (v, lv): np.full((grid.shape[0], len(self.units)), np.nan)
                for v in variants
                for lv in self.levels
            }
            for i, sigma in enumerate(grid):
                done = (s_i + i / grid.shape[0]) / len(sets)
                self.report(f"σ search ({', '.join(features)})", 0.1 + 0.7 * done)
                for v in variants:
                    shifts = self._shifts(v)
                    for lv in self.levels:
                        if len(self.train_units(lv)) >= 2:
                            curves[(v, lv)][i] = cv.fold_errors(sigma, self._excluded(lv), shifts)
            self._curves[features] = curves
            for v in variants:
                for lv in self.levels:
                    self._sigma[(features, v, lv)] = self._choose_sigma(features, v, lv)

    def _choose_sigma(self, features, anchored: bool, level) -> np.ndarray:
        grid = self._grid[features]
        if grid.shape[0] == 1:
            return grid[0]
        train = self.train_units(level)
        if len(train) >= 2:
            curve = self._curves[features][(anchored, level)]
            return grid[choose_sigma(grid, curve[:, train])]
        # one training unit: its own σ search by contiguous blocks (GRNN's rule), on the
        # absolute target for both variants: the anchored one differs by a constant,
        # which no fold error depends on
        unit = train[0]
        if (features, unit) not in self._unit_sigma:
            model = GRNN(n_blocks=self.config.n_blocks).fit(
                self.design(unit, features), self.target(unit, False)
            )
            sigma = np.atleast_1d(np.asarray(model.sigma_, dtype=np.float64))
            self._unit_sigma[(features, unit)] = sigma
        return self._unit_sigma[(features, unit)]

    def sigma(self, name: str, level: int | None) -> np.ndarray | None:
        """The σ (one per feature) chosen for GRNN candidate `name` at `level`."""
        c = CANDIDATES[name]
        return self._sigma[(c.features, c.anchored, level)] if c.shape == "grnn" else None

    def sigma_curve(self, name: str, level: int | None) -> dict:
        """The σ search of GRNN candidate `name` at `level`: σ values and mean fold RMS."""
        c = CANDIDATES[name]
        grid = self._grid[c.features]
        curve = self._curves[c.features][(c.anchored, level)][:, self.train_units(level)]
        sigmas = grid[:, 0].tolist() if grid.shape[1] == 1 else grid.tolist()
        with np.errstate(invalid="ignore"):
            rms = np.nanmean(curve, axis=1) if curve.size and np.isfinite(curve).any() else []
        return {"sigma": sigmas, "rms_mg": [float(v) for v in rms]}

    # ------------------------------------------------------------ scores

    def errors(self, name: str, level: int | None) -> np.ndarray:
        """Candidate `name`'s error on each training unit of `level`, trained on the other
        training units (in `train_units(level)` order)."""
        c, train = CANDIDATES[name], self.train_units(level)
        if c.shape == "grnn":
            grid = self._grid[c.features]
            i = int(np.flatnonzero(np.all(grid == self.sigma(name, level), axis=1))[0])
            return self._curves[c.features][(c.anchored, level)][i, train]
        out = []
        for u in train:
            if c.shape == "none":
                out.append(_rms(self.target(u, c.anchored)))
                continue
            cubic, _ = self.cubic(c.anchored, [g for g in train if g != u])
            shape = 0.0 if cubic is None else cubic.predict(self.units[u].temp)
            offset = self.own_offset(name, u, shape) if c.anchored else 0.0
            out.append(_rms(self.units[u].dn - shape - offset))
        return np.array(out)

    def choose(self, level: int | None) -> Choice:
        """The candidate served at `level` (the explicit one, or the automatic choice)."""
        cfg = self.config
        if cfg.candidate is not None:
            s = self.sigma(cfg.candidate, level)
            evidence = {"chosen": cfg.candidate, "reason": "named by the request"}
            return Choice(cfg.candidate, _sigma_out(s), {**evidence, "scheme": self.scheme})
        if len(self.train_units(level)) < 2:
            base = self.eligible[0]
            reason = "a single training unit: nothing to cross-validate; the baseline"
            return Choice(base, None, {"chosen": base, "reason": reason, "scheme": self.scheme})
        errors = {n: self.errors(n, level) for n in self.eligible}
        name, evidence = choose(self.eligible, errors)
        for n, row in evidence["candidates"].items():
            row["sigma"] = _sigma_out(self.sigma(n, level))
        evidence["folds"] = [self.units[u].name for u in self.train_units(level)]
        evidence["scheme"] = self.scheme
        return Choice(name, _sigma_out(self.sigma(name, level)), evidence)

    # ------------------------------------------------------- predictions

    def predict(self, name: str, unit: int, level: int | None) -> np.ndarray:
        """Candidate `name` trained on the training units of `level`, predicted at `unit`'s
        samples (relative to the offset for anchored candidates)."""
        c = CANDIDATES[name]
        n = len(self.units[unit].t)
        if c.shape == "none":
            return np.zeros(n)
        if c.shape == "cubic":
            cubic, _ = self.cubic(c.anchored, self.train_units(level))
            return np.zeros(n) if cubic is None else cubic.predict(self.units[unit].temp)
        excluded = [g for g in self._excluded(level) if g != unit]
        return self._cv[c.features].predict_group(
            self.sigma(name, level), unit, excluded, self._shifts(c.anchored)
        )

    def predict_least_squares(self, unit: int, level: int | None) -> np.ndarray:
        """A cubic of the raw drift against t, fitted on the training units of `level`
        and extrapolated as a polynomial (the evaluation's "least squares" row)."""
        if self._ls_sums is None:
            self._ls_sums = CubicSums([u.t for u in self.units], [u.raw for u in self.units])
        cubic = self._ls_sums.fit(self.train_units(level))
        t = self.units[unit].t
        return np.zeros(t.shape) if cubic is None else cubic.predict(t, clip=False)

    def predict_raw(self, unit: int, level: int | None) -> np.ndarray:
        """The paper's GRNN (its σ at `level`) trained on the raw drift instead of the
        denoised one, predicted at `unit` (the evaluation's "GRNN only" row)."""
        features = ("t",)
        if self._cv_raw is None:
            self._cv_raw = self._cv[features].retarget(np.concatenate([u.raw for u in self.units]))
        excluded = [g for g in self._excluded(level) if g != unit]
        return self._cv_raw.predict_group(self.sigma("paper", level), unit, excluded)

    def mean_offset(self, name: str, level: int | None) -> float:
        """The training units' mean turn-on offset for anchored candidate `name` (what it
        subtracts inside a stream's window, before the device's own is known): their
        window means, or for a shape of temperature their fitted offsets."""
        train = self.train_units(level)
        if CANDIDATES[name].offset_after_shape:
            _, offsets = self.cubic(True, train)
            if offsets:
                return float(np.mean(list(offsets.values())))
        return float(np.mean([self.units[u].offset for u in train]))


def _sigma_out(sigma) -> float | list[float] | None:
    if sigma is None:
        return None
    s = np.atleast_1d(np.asarray(sigma, dtype=np.float64))
    return float(s[0]) if s.shape[0] == 1 else [float(v) for v in s]


def _run_name(run, i: int | None = None) -> str:
    if run.run_id is not None:
        return str(run.run_id)
    return f"run-{i}" if i is not None else "run"
