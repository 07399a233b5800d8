"""Each axis's drift model, chosen from the device's own runs (docs/method.md §7, §9).

Units and levels
----------------
The cross-validation units are the runs (leave-one-run-out), or, with a single run,
`n_blocks` contiguous blocks of it (`models.folds.Unit`). A *level* names a training set:
None is every training unit; k (with `nested=True`) is every training unit but k, an outer
fold of the evaluation. Whatever a level's choice depends on comes from its training units
alone: the σ grids (`models.shapes.grnn.GrnnLattice`), which candidates qualify, the fits.

Candidates
----------
The candidates stand on ladders (`models.candidates`); a level's ladder keeps the rungs its
training units qualify for:
- anchored candidates only when the request gives an anchor window W (`anchor_s`): a
  client must declare its first W seconds static, and then offset-only anchoring is the
  baseline; never with a single run, whose one power-on cannot show how the turn-on offset
  repeats;
- temperature candidates only when every unit carries temperature and the level's runs
  span at least `min_temperature_span_c` (10 °C, as ArduPilot asks); a polynomial only up
  to the degree they support (`models.shapes.polynomial.supported_degree`).

A candidate's error on a unit is the RMS of the unit's denoised drift compensated exactly
as serving would compensate it (`models.folds.residual`), its shape fitted on the level's
other training units; a GRNN's σ is chosen by its own one-standard-error search on the
same units.

The choice (`choose`)
---------------------
The one-standard-error rule walks the ladder: the first rung whose mean fold error is
within one standard error (over folds) of the best one's is chosen; with fewer than
`MIN_FOLDS` folds the ladder's foot is. Then the rule of never making a device worse: if
that choice's median fold error is above identity's (raw, denoised like every row), the
axis serves identity, and the evidence says why.

Nesting: `AxisEngine(nested=True)` makes the whole choice at every outer fold's level, so
the reported "auto" figure never saw its held-out run. One pass over each σ grid scores
every level (`models.grnn.LatticeCV` scores any subset of the units from the same per-unit
convolutions), and a polynomial of any subset is a small solve from per-unit sums. Every
run is denoised once.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from models.candidates import ANCHORED_LADDER, CANDIDATES, LADDER, Candidate, search_for
from models.folds import Unit, interleaved_folds, mean_offset, own_offset, residual
from models.params import MIN_TEMPERATURE_SPAN_C
from models.shapes import FittedShape
from models.shapes.base import ShapeSearch
from models.shapes.grnn import GrnnLattice
from models.shapes.polynomial import PolynomialSums, supported_degree
from models.uncertainty import AVERAGING_S, ErrorModel, Residual, fit_error_model
from models.wavelet import WPDenoiseResult, wp_denoise

__all__ = ["AxisEngine", "Choice", "SelectionConfig", "choose"]

Progress = Callable[[str, float], None]

#: A choice beyond the ladder's foot needs at least this many folds: a standard error from
#: two numbers is not one.
MIN_FOLDS = 3
#: The evaluation's least-squares row: a polynomial of this degree in time.
LS_DEGREE = 3
#: Fold errors are compared as logs, floored here (mg): an exact fit is not infinitely good.
TINY_MG = 1e-9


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


def _standard_error(x: np.ndarray) -> float:
    return float(np.std(x, ddof=1) / math.sqrt(x.size)) if x.size > 1 else 0.0


def choose(order: Sequence[str], errors: dict[str, np.ndarray]) -> tuple[str, dict]:
    """The one-standard-error choice among candidates `order` (simplest first, the foot
    leading) from their per-fold errors (each an array over the same folds), on the log
    of the errors: power-ons differ several-fold in RMS, so a candidate's gain in a fold
    is a ratio, and one power-on with a large wander must not swamp the others. The best
    has the lowest mean log error (geometric mean); the choice is the first candidate
    within one standard error of it by both measures: its excess within the standard
    error (over folds) of the best one's log error, and within the standard error of
    their paired, fold-by-fold difference (the folds share their difficulty: a candidate
    worse than the best in every fold is not within reach however much the folds differ
    from one another). The foot with fewer than `MIN_FOLDS` folds. Returns (name,
    evidence)."""
    names = [n for n in order if n in errors]
    logs = {n: np.log(np.maximum(errors[n], TINY_MG)) for n in names}
    means = {n: float(np.mean(logs[n])) for n in names}
    best = min(names, key=lambda n: means[n])
    folds = errors[best].size
    se = _standard_error(logs[best])
    rows = {}
    for n in names:
        excess = means[n] - means[best]
        paired_se = _standard_error(logs[n] - logs[best])
        rows[n] = {
            "fold_errors_mg": [float(e) for e in errors[n]],
            "mean_error_mg": float(np.mean(errors[n])),
            "geometric_mean_error_mg": math.exp(means[n]),
            "excess_over_best_log": excess,
            "paired_standard_error_log": paired_se,
            "within_one_se": excess <= se and excess <= paired_se,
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
        "standard_error_log": se,
        "reason": reason,
        "candidates": rows,
    }


def anchored_form(c: Candidate) -> str:
    """How an anchored candidate takes the device's own offset, and its flat limit."""
    if c.shape == "none":
        return "the window's mean drift alone"
    if not c.offset_after_shape:
        return "each run's drift less its window mean (flat limit: the anchored constant)"
    if c.uses_temperature:
        return "one offset per run, what the shape leaves in the window (flat limit: offset-only)"
    return "the shape less its own mean over the window (flat limit: offset-only)"


def named_problem(name: str, temperatures: Sequence[np.ndarray | None]) -> str | None:
    """Why the named candidate `name` cannot be fitted on training runs of these
    temperatures (one array per run, None for a run without), or None when nothing known
    before the fit rules it out: an anchored candidate needs two runs at least, a polynomial
    temperatures at `degree + 1` levels at least (`supported_degree`). The one rule of the
    engine's refusal and of a training request's check (service.training.fit)."""
    c = CANDIDATES[name]
    if c.anchored and len(temperatures) < 2:
        return (
            "an anchored candidate needs two training runs at least (one power-on cannot "
            "show how the turn-on offset repeats)"
        )
    if c.shape != "polynomial" or not temperatures or any(t is None for t in temperatures):
        return None
    degree = supported_degree([np.asarray(t, dtype=np.float64) for t in temperatures], c.anchored)
    if degree >= c.degree:
        return None
    need = f"degree {c.degree} needs them at {c.degree + 1} levels at least"
    if degree < 0:
        within = " within each run (the anchored form's offsets take the rest)"
        return f"their temperatures do not vary{within if c.anchored else ''} ({need})"
    return f"their temperatures support a polynomial of degree {degree} at most ({need})"


def _run_name(run, i: int | None = None) -> str:
    if run.run_id is not None:
        return str(run.run_id)
    return f"run-{i}" if i is not None else "run"


class AxisEngine:
    """Everything one axis's choice and evaluation need, computed once (see the module
    docstring).

    runs: the training runs (`models.drift.Run`); axis: "x", "y" or "z"; config: a
    `SelectionConfig`; validation: a run scored but never trained on; nested: also make the
    choice inside every leave-one-run-out fold; progress(stage, fraction).
    """

    def __init__(
        self,
        runs: Sequence,
        axis: str,
        config: SelectionConfig,
        validation=None,
        nested: bool = False,
        progress: Progress | None = None,
    ) -> None:
        self.runs = list(runs)
        self.axis = axis
        self.config = config
        self.notes: list[str] = []
        self._progress = progress
        self.denoised: list[WPDenoiseResult | None] = []
        self.anchor_s = config.anchor_s
        self.buffer_s: float | None = None  # a single run's folds' buffer (s)
        self._build_units(validation)
        self.n = len(self.units) - (1 if self.validation is not None else 0)
        training = list(range(self.n))
        self.levels: dict = {None: training}
        if nested:
            self.levels.update({k: [g for g in training if g != k] for k in training})
        self.anchoring = self.anchor_s is not None and self.by_runs
        self._explain()
        self._searches: dict[str, ShapeSearch] = {}
        self._lattices: dict[tuple[str, ...], GrnnLattice] = {}
        wanted = {"identity", "paper", *self._ladder()}
        if config.candidate is not None:
            wanted.add(config.candidate)
        for name in (n for n in CANDIDATES if n in wanted and self._applies(CANDIDATES[n])):
            self._searches[name] = search_for(
                CANDIDATES[name],
                self.units,
                self.levels,
                self._lattices,
                config.sigma,
                config.n_blocks,
                automatic=config.candidate is None,
            )
        if config.candidate is not None and config.candidate not in self._searches:
            why = named_problem(config.candidate, [run.temperature_c for run in self.runs])
            raise ValueError(
                f"candidate {config.candidate!r} cannot be fitted on these runs"
                + (f": {why}" if why else "")
            )
        count = len(self._lattices)
        for i, (features, lattice) in enumerate(self._lattices.items()):

            def step(fraction: float, i: int = i, features=features) -> None:
                stage = f"σ search ({', '.join(features)})"
                self.report(stage, 0.1 + 0.7 * (i + fraction) / count)

            lattice.run(step)
        named = config.candidate
        if named is not None and not self._searches[named].usable(None):
            raise ValueError(
                f"candidate {named!r} cannot be fitted on these runs: " + self._why(named)
            )
        self.eligible = self.ladder(None)
        self.rows = [n for n in CANDIDATES if n in self._searches and self._row(n)]
        self._ls_sums: PolynomialSums | None = None

    # ------------------------------------------------------------------ setup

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
        units: list[Unit] = []
        if len(self.runs) >= 2:
            self.scheme = "leave-one-run-out"
            for i, run in enumerate(self.runs):
                units.append(self._unit(_run_name(run, i), run, denoised[i], slice(None)))
        else:
            k = int(cfg.n_blocks)
            run = self.runs[0]
            if run.n_samples < 2 * k:
                raise ValueError(f"a single run needs at least {2 * k} samples for {k} folds")
            self.scheme = f"interleaved-{k}"
            t = np.asarray(run.t_s, dtype=np.float64)
            folds, scored, self.buffer_s = interleaved_folds(t, k, self.anchor_s or 0.0)
            for i, (rows, core) in enumerate(zip(folds, scored, strict=True)):
                unit = self._unit(f"fold {i + 1}/{k}", run, denoised[0], rows, False)
                unit.scored = core
                units.append(unit)
        self.validation = None
        if validation is not None:
            self.validation = len(units)
            units.append(self._unit(_run_name(validation), validation, denoised[-1], slice(None)))
        self.units = units

    def _unit(self, name, run, dn, part: slice | np.ndarray, windowed: bool = True) -> Unit:
        t_all = np.asarray(run.t_s, dtype=np.float64)
        rate = (t_all.shape[0] - 1) / max(float(t_all[-1] - t_all[0]), 1e-9)
        t = t_all[part]
        raw = run.drift(self.axis)[part]
        temp = None if run.temperature_c is None else np.asarray(run.temperature_c, float)[part]
        window, offset = None, float("nan")
        if self.anchor_s is not None and windowed:
            window = (t - t[0]) < self.anchor_s
            window[0] = True  # at least one sample
            offset = float(np.mean(raw[window]))
        return Unit(name, t, temp, raw, np.asarray(dn)[part], window, offset, rate)

    def _explain(self) -> None:
        """The notes that say why candidates are left out (every level's reasons)."""
        if not all(u.temp is not None for u in self.units):
            self.notes.append("temperature candidates: not every run carries temperature")
        else:
            span = self.temperature_span(self.levels[None])
            minimum = self.config.min_temperature_span_c
            if span < minimum:
                self.notes.append(
                    f"temperature candidates: the runs span {span:.2f} °C, under {minimum:g} °C"
                )
        if not self.by_runs:
            self.notes.append(
                "shapes of time since power-on: not with a single run (one power-on cannot "
                "show whether its course in time repeats at the next)"
            )
        if self.anchor_s is not None and not self.by_runs:
            self.notes.append(
                "anchored candidates: not with a single run (one power-on cannot show how "
                "the turn-on offset repeats)"
            )
        elif self.anchor_s is None:
            self.notes.append("anchored candidates: only with anchor_s (an anchor window)")

    @property
    def by_runs(self) -> bool:
        """Whether the units are runs (else folds of a single run)."""
        return self.scheme == "leave-one-run-out"

    def temperature_span(self, train: Sequence[int]) -> float:
        temps = [self.units[g].temp for g in train]
        if not train or any(t is None for t in temps):
            return 0.0
        pooled = np.concatenate(temps)
        return float(pooled.max() - pooled.min())

    def _applies(self, c: Candidate) -> bool:
        """Whether a candidate can be searched at all on these units."""
        if c.anchored and not self.anchoring:
            return False
        return not c.uses_temperature or all(u.temp is not None for u in self.units)

    def _ladder(self) -> tuple[str, ...]:
        return ANCHORED_LADDER if self.anchoring else LADDER

    def _qualifies(self, name: str, level) -> bool:
        """Whether candidate `name` stands on the ladder of `level`."""
        c = CANDIDATES[name]
        if c.shape == "grnn" and "t" in c.features and not self.by_runs:
            return False
        if c.uses_temperature:
            span = self.temperature_span(self.levels[level])
            if span < self.config.min_temperature_span_c:
                return False
        search = self._searches.get(name)
        return search is not None and search.usable(level)

    def _why(self, name: str) -> str:
        """Why candidate `name` cannot be fitted on every training unit."""
        why = named_problem(name, [self.units[g].temp for g in self.levels[None]])
        return why or "its inputs do not determine it"

    def _row(self, name: str) -> bool:
        """Whether candidate `name` is a row of the evaluation: the ladder's rungs, the
        paper's method (always a row of Table 1) and a named candidate."""
        if name == "identity":
            return True
        if name in ("paper", self.config.candidate):
            return True
        return name in self.eligible

    def ladder(self, level) -> list[str]:
        """The candidates the automatic choice weighs at `level`, simplest first."""
        return [n for n in self._ladder() if self._qualifies(n, level)]

    def report(self, stage: str, fraction: float) -> None:
        """Tell the progress callback how far this axis is (0 … 1): denoising to 0.1, the
        σ searches to 0.8, the evaluation's tables (`models.evaluation`) the rest."""
        if self._progress is not None:
            self._progress(stage, min(1.0, max(0.0, fraction)))

    # ------------------------------------------------------------ training sets

    def train_units(self, level) -> list[int]:
        """Units trained on at `level` (None: every training unit; k: all but k)."""
        return self.levels[level]

    def _others(self, unit: int, level) -> list[int]:
        return [g for g in self.levels[level] if g != unit]

    # ----------------------------------------------------------------- scores

    def errors(self, name: str, level) -> np.ndarray | None:
        """Candidate `name`'s error on each training unit of `level`, fitted on the other
        training units (in `train_units(level)` order); None when it cannot be fitted."""
        return self._searches[name].errors(level)

    def sigma(self, name: str, level) -> float | list[float] | None:
        """The σ (one per feature) chosen for GRNN candidate `name` at `level`."""
        search = self._searches.get(name)
        return None if search is None else search.sigma(level)

    def sigma_curve(self, name: str, level) -> dict:
        """The σ search of GRNN candidate `name` at `level`: σ values and mean fold RMS."""
        curve = self._searches[name].curve(level)
        return curve or {"sigma": [], "rms_mg": []}

    def choose(self, level) -> Choice:
        """The candidate served at `level`: the one named, or the automatic choice."""
        cfg = self.config
        if cfg.candidate is not None:
            evidence = {"chosen": cfg.candidate, "reason": "named by the request"}
            sigma = self.sigma(cfg.candidate, level)
            return Choice(cfg.candidate, sigma, {**evidence, "scheme": self.scheme})
        ladder = self.ladder(level)
        if len(self.train_units(level)) < 2:
            foot = ladder[0]
            reason = "a single training unit: nothing to cross-validate; the baseline"
            return Choice(foot, None, {"chosen": foot, "reason": reason, "scheme": self.scheme})
        errors = {n: e for n in ladder if (e := self.errors(n, level)) is not None}
        name, evidence = choose(ladder, errors)
        for n, row in evidence["candidates"].items():
            row["sigma"] = self.sigma(n, level)
            if CANDIDATES[n].shape == "grnn":  # σ from flat to sharp, and where it stopped
                row["sigma_path"] = {**self.sigma_curve(n, level), "rule": self._searches[n].rule}
            if CANDIDATES[n].anchored:
                row["anchored_form"] = anchored_form(CANDIDATES[n])
        name, evidence["raw_gate"] = self._never_worse(name, level, errors)
        if name != evidence["chosen"]:
            evidence["chosen"] = name
            evidence["reason"] = evidence["raw_gate"]["reason"]
        evidence["folds"] = [self.units[u].name for u in self.train_units(level)]
        evidence["scheme"] = self.scheme
        return Choice(name, self.sigma(name, level), evidence)

    def _never_worse(self, name: str, level, errors: dict) -> tuple[str, dict]:
        """Identity in place of a choice whose median fold error is above raw's."""
        raw = errors.get("identity")
        if raw is None:
            raw = self.errors("identity", level)
        model = errors[name]
        worse = name != "identity" and float(np.median(model)) > float(np.median(raw))
        gate = {
            "model_median_mg": float(np.median(model)),
            "raw_median_mg": float(np.median(raw)),
            "passed": not worse,
        }
        if worse:
            gate["reason"] = (
                f"identity: {name}'s median fold error {gate['model_median_mg']:.4g} mg is above "
                f"raw's {gate['raw_median_mg']:.4g} mg; the axis is not made worse"
            )
            return "identity", gate
        gate["reason"] = f"{name}: median fold error not above raw's"
        return name, gate

    # ------------------------------------------------------------ predictions

    def values(self, name: str, unit: int, level, rows: np.ndarray | slice = slice(None)):
        """Candidate `name` fitted on the training units of `level` (`unit` left out), at
        samples `rows` of `unit`; None when it cannot be fitted there."""
        return self._searches[name].values(unit, self._others(unit, level), rows, level)

    def series(self, name: str, unit: int, level, raw: bool = False) -> np.ndarray | None:
        """The unit's denoised drift (`raw`: its raw drift, what a stream's output holds)
        as serving would leave it under candidate `name` fitted at `level`
        (`models.folds.residual`); None when it cannot be fitted."""
        c = CANDIDATES[name]
        shape = self.values(name, unit, level)
        if shape is None:
            return None
        offset = 0.0
        if c.anchored:
            offset = self.mean_offset(name, self._others(unit, level), level)
        u = self.units[unit]
        signal = u.raw if raw else None
        return residual(u, shape, c.anchored, offset, c.offset_after_shape, signal)

    # ------------------------------------------------------------- what is left

    def noise_floor(self) -> float:
        """The white-noise floor of a 60 s mean (mg): the training runs' noise level (the
        BM estimate, or the raw drift's differences without denoising) over √(samples in
        60 s)."""
        levels = []
        rates = [self.units[g].rate_hz for g in self.levels[None]]
        for res in self.denoised[: len(self.runs)]:
            if res is not None:
                levels.append(float(res.sigma))
        if not levels:  # not denoising: the median absolute difference, as σ of §4
            for g in self.levels[None]:
                d = np.diff(self.units[g].raw)
                levels.append(float(np.median(np.abs(d - np.median(d)))) / 0.6745 / math.sqrt(2))
        per_block = max(1.0, float(np.median(rates)) * AVERAGING_S) if rates else 1.0
        return float(np.median(levels)) / math.sqrt(per_block) if levels else 0.0

    def residuals(self, name: str, level) -> list[Residual] | None:
        """The held-out output errors of candidate `name` on the training units of `level`
        (each fitted on the level's other units); None when it cannot be fitted."""
        out = []
        for u in self.train_units(level):
            error = self.series(name, u, level, raw=True)
            if error is None:
                return None
            out.append(self.residual(u, error))
        return out

    def residual(self, unit: int, error: np.ndarray) -> Residual:
        """A unit's output error over the samples its fold error counts (`Unit.score`)."""
        u = self.units[unit]
        window = None if u.window is None else u.score(u.window)
        return Residual(u.score(u.t), u.score(error), window)

    def error_model(self, name: str, level=None) -> ErrorModel | None:
        """The error model of candidate `name` at `level` (`models.uncertainty`) from its
        held-out residuals on that level's training units; None with fewer than two."""
        if len(self.train_units(level)) < 2:
            return None
        residuals = self.residuals(name, level)
        if residuals is None:
            return None
        c = CANDIDATES[name]
        return fit_error_model(
            residuals,
            anchored=c.anchored,
            floor_mg=self.noise_floor(),
            window_s=self.anchor_s if c.anchored else None,
            temperature=self._temperature_ends(name, level) if c.uses_temperature else None,
        )

    def _temperature_ends(self, name: str, level) -> dict:
        """The training range of temperature at `level` and the candidate's slope at each
        end (mg/°C): what a query beyond the range adds to σ."""
        train = self.train_units(level)
        temps = np.concatenate([self.units[g].temp for g in train])
        t_min, t_max = float(temps.min()), float(temps.max())
        t_mid = float(np.median(np.concatenate([self.units[g].t for g in train])))
        shape = self._searches[name].fit(train, level)
        step = max(0.5, 0.05 * (t_max - t_min))

        def at(temp: float) -> float:
            return float(shape.exact(np.array([t_mid]), np.array([temp]))[0])

        return {
            "t_min": t_min,
            "t_max": t_max,
            "slope_low": (at(t_min + step) - at(t_min)) / step,
            "slope_high": (at(t_max) - at(t_max - step)) / step,
        }

    def mean_offset(self, name: str, train: Sequence[int], level) -> float:
        """The mean own offset of runs `train` under candidate `name`'s shape fitted on
        them (what the candidate subtracts inside a stream's window)."""
        search = self._searches[name]
        return mean_offset(
            self.units,
            train,
            lambda r, rows: search.values(r, train, rows, level),
            CANDIDATES[name].offset_after_shape,
        )

    def raw_series(self, unit: int, level) -> np.ndarray:
        """The paper's GRNN (its σ at `level`) fitted on the raw drift instead of the
        denoised one, left from the unit's raw drift (the evaluation's "GRNN only" row)."""
        lattice = self._lattices[("t",)]
        pred = lattice.raw_values(unit, self._others(unit, level), self.sigma("paper", level))
        return self.units[unit].raw - pred

    def least_squares_series(self, unit: int, level) -> np.ndarray:
        """The unit's raw drift minus a cubic of the raw drift against t, fitted on the
        training units of `level` and extrapolated as a polynomial (the evaluation's
        "least squares" row)."""
        if self._ls_sums is None:
            self._ls_sums = PolynomialSums([u.t for u in self.units], [u.raw for u in self.units])
        poly = self._ls_sums.fit(self._others(unit, level), LS_DEGREE)
        u = self.units[unit]
        return u.raw if poly is None else u.raw - poly.polynomial(u.t, clip=False)

    # ------------------------------------------------------------------- fit

    def fit(self, name: str, level=None) -> tuple[FittedShape, float]:
        """Candidate `name` fitted on every training unit of `level` (every sample): its
        shape, and for an anchored candidate the runs' mean own offset under it (0 else)."""
        train = self.train_units(level)
        shape = self._searches[name].fit(train, level)
        if shape is None:
            raise ValueError(f"axis {self.axis}: {name} cannot be fitted on these runs")
        c = CANDIDATES[name]
        if not c.anchored:
            return shape, 0.0
        offsets = []
        for r in train:
            u = self.units[r]
            w = u.window
            temp = None if u.temp is None else u.temp[w]
            shape_w = shape.predict(u.t[w], temp)
            offsets.append(own_offset(u.raw[w], shape_w, c.offset_after_shape))
        return shape, float(np.mean(offsets))
