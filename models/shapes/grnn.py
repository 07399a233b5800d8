"""The GRNN shape: the paper's drift against time since power-on, or against temperature,
or against both with one σ per feature (a `models.grnn.GRNN` on the scaled inputs).

Its streaming form, for a GRNN on time alone, is the tabulated `FastPredictor` (within
1e-6 mg of the exact sum), built on first use or by `prepare`.
"""

from __future__ import annotations

import functools
import math
import weakref
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from models.fast_predictor import FastPredictor
from models.folds import fold_errors
from models.grnn import GRNN, LatticeCV, choose_sigma, cv_steps, sigma_lattice
from models.jsonable import jsonable
from models.shapes.base import Evaluator, FittedShape, ListEvaluator, ShapeSearch, temperatures

#: Input scales of the GRNN features: σ is reported in seconds and °C.
FEATURE_SCALES = {"t": 1.0, "temperature": 1.0}


def design(features: Sequence[str], t: np.ndarray, temperature: np.ndarray | None) -> np.ndarray:
    """The GRNN's input matrix for samples at `t` (and temperature), scaled."""
    columns = []
    for feature in features:
        column = np.asarray(t, dtype=np.float64) if feature == "t" else temperatures(t, temperature)
        columns.append(column / FEATURE_SCALES[feature])
    return np.column_stack(columns)


class GrnnShape(FittedShape):
    kind = "grnn"

    def __init__(self, grnn: GRNN, features: Sequence[str]) -> None:
        self.grnn = grnn
        self.features = tuple(features)
        self._fast: FastPredictor | None = None

    @classmethod
    def fit(cls, features: Sequence[str], X: np.ndarray, y: np.ndarray, sigma) -> GrnnShape:
        """The GRNN of targets `y` at inputs `X` (already `design`ed) with spread `sigma`."""
        grnn = GRNN(sigma=sigma, feature_scales=[1.0] * len(features))
        return cls(grnn.fit(X, y), features)

    @property
    def sigma(self) -> float | list[float]:
        s = np.atleast_1d(np.asarray(self.grnn.sigma_, dtype=np.float64))
        return float(s[0]) if s.shape[0] == 1 else [float(v) for v in s]

    def exact(self, t: np.ndarray, temperature: np.ndarray | None = None) -> np.ndarray:
        return self.grnn.predict(design(self.features, t, temperature))

    def predict(self, t: np.ndarray, temperature: np.ndarray | None = None) -> np.ndarray:
        fast = self.fast_predictor()
        if fast is not None:
            return fast(np.asarray(t, dtype=np.float64))
        return self.exact(t, temperature)

    def evaluator(self, increasing: bool = False) -> Evaluator:
        fast = self.fast_predictor()
        if fast is None:
            return self.exact
        return lambda t, temperature=None: fast(t, increasing)

    def list_evaluator(self) -> ListEvaluator | None:
        fast = self.fast_predictor()
        return None if fast is None else functools.partial(fast.predict_list, increasing=True)

    def fast_predictor(self) -> FastPredictor | None:
        """The table of a GRNN on time alone (built on first use), else None."""
        if self.features != ("t",):
            return None
        if self._fast is None:
            self._fast = self.grnn.make_fast_predictor()
        return self._fast

    def prepare(self) -> None:
        self.fast_predictor()

    def extrapolating(self, t: np.ndarray, temperature: np.ndarray | None = None) -> np.ndarray:
        return self.grnn.extrapolating(design(self.features, t, temperature))

    def summary(self) -> dict[str, Any]:
        return {**super().summary(), "sigma": self.sigma}

    def to_state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        arrays: dict[str, np.ndarray] = {}
        scalars: dict[str, Any] = {}
        for name, value in vars(self.grnn).items():
            if not name.endswith("_") or name.startswith("_"):
                continue
            if isinstance(value, np.ndarray):
                arrays[name] = value
            else:
                scalars[name] = jsonable(value)
        state = {
            "kind": self.kind,
            "features": list(self.features),
            "params": jsonable(self.grnn.get_params()),
            "fitted": scalars,
        }
        return state, arrays

    @classmethod
    def from_state(cls, state: Mapping[str, Any], arrays: Mapping[str, np.ndarray]) -> GrnnShape:
        grnn = GRNN(**state["params"])
        for name, value in state["fitted"].items():
            setattr(grnn, name, value)
        for name, value in arrays.items():
            setattr(grnn, name, value)
        return cls(grnn, state["features"])


class GrnnLattice:
    """The σ search shared by the GRNN candidates of one feature set on one axis.

    Per level, the σ grid comes from that level's training units alone (`sigma_lattice`,
    whose values are common to every data set, so that the levels' grids share theirs);
    one pass over the union of the grids scores every level of every candidate registered
    (`GrnnSearch`), each σ's convolutions computed once (`LatticeCV`).
    """

    def __init__(self, units, levels, features: Sequence[str], sigma: float | str) -> None:
        self.units, self.levels = units, levels
        self.features = tuple(features)
        self.xs = [design(self.features, u.t, u.temp) for u in units]
        d = len(self.features)
        self.grids: dict = {}
        for level, train in levels.items():
            if isinstance(sigma, str):
                if train:
                    self.grids[level] = sigma_lattice(np.concatenate([self.xs[g] for g in train]))
            else:
                self.grids[level] = np.full((1, d), float(sigma))
        self.union = np.unique(np.concatenate(list(self.grids.values())), axis=0)
        self.rows = {
            level: np.array([_row_of(self.union, s) for s in grid])
            for level, grid in self.grids.items()
        }
        xs = np.concatenate(self.xs)
        groups = np.concatenate([np.full(x.shape[0], g) for g, x in enumerate(self.xs)])
        y = np.concatenate([u.dn for u in units])
        steps = cv_steps(xs, self.union.min(axis=0))
        scored = None
        if any(u.scored is not None for u in units):
            scored = np.concatenate(
                [np.ones(u.t.shape[0], bool) if u.scored is None else u.scored for u in units]
            )
        self.cv = LatticeCV(xs, y, groups, len(units), steps, scored)
        self.shifts = np.array([0.0 if math.isnan(u.offset) else u.offset for u in units])
        # Weak: each search holds this lattice, and a cycle would keep an axis's engine
        # (hundreds of MB on long runs) alive until the next cycle collection.
        self._searches: list[weakref.ref[GrnnSearch]] = []
        self._raw: LatticeCV | None = None
        self._unit_sigma: dict[int, np.ndarray] = {}
        self._shared: dict | None = None  # within `run`: anchored predictions at one σ

    def run(self, progress: Callable[[float], None] | None = None) -> None:
        """Score every registered candidate at every σ of the union, then choose σ."""
        searches = [s for s in (ref() for ref in self._searches) if s is not None]
        for i, sigma in enumerate(self.union):
            if progress is not None:
                progress(i / self.union.shape[0])
            # the anchored forms differ only in how a run's offset is taken: the held-out
            # predictions at σ serve them all; a unit's window, on the same training units,
            # recurs across levels (a few samples: held for σ), its whole series does not
            # (held for one level alone: long runs)
            self._shared = {"window": {}}
            for level in self.levels:
                self._shared["all"] = {}
                for search in searches:
                    search.score(i, sigma, level)
        self._shared = None
        for search in searches:
            search.choose()

    def shifted_values(self, sigma, unit: int, train: Sequence[int], rows) -> np.ndarray:
        """The GRNN of `train`'s window-relative targets (each run less its window offset)
        at samples `rows` of `unit`; within `run`, computed once for every anchored search
        of the lattice (`rows` all of the unit's samples, or its window)."""
        kind = "all" if isinstance(rows, slice) else "window"
        if kind == "window" and rows is not self.units[unit].window:
            kind = None
        memo = None if self._shared is None or kind is None else self._shared[kind]
        key = (unit, tuple(train))
        if memo is not None and key in memo:
            return memo[key]
        out = self.cv.predict_at(sigma, unit, rows, train, self.shifts)
        if memo is not None:
            memo[key] = out
        return out

    def register(self, search: GrnnSearch) -> None:
        """Score `search` in `run` (held weakly: its engine holds it)."""
        self._searches.append(weakref.ref(search))

    def unit_sigma(self, unit: int, n_blocks: int) -> np.ndarray:
        """σ of a GRNN on one training unit alone, by its own contiguous blocks in time
        (`GRNN`'s rule), searched once for the absolute and the anchored candidates: their
        targets differ by a constant, which no fold error depends on."""
        if unit not in self._unit_sigma:
            model = GRNN(n_blocks=n_blocks).fit(self.xs[unit], self.units[unit].dn)
            self._unit_sigma[unit] = np.atleast_1d(np.asarray(model.sigma_, dtype=np.float64))
        return self._unit_sigma[unit]

    def raw_values(self, unit: int, train: Sequence[int], sigma) -> np.ndarray:
        """A GRNN on the raw (not denoised) drift of `train` at `unit`'s samples (the
        evaluation's "GRNN only" row)."""
        if self._raw is None:
            self._raw = self.cv.retarget(np.concatenate([u.raw for u in self.units]))
        return self._raw.predict_at(sigma, unit, slice(None), train)


def _row_of(union: np.ndarray, sigma: np.ndarray) -> int:
    return int(np.flatnonzero(np.all(union == sigma, axis=1))[0])


class GrnnSearch(ShapeSearch):
    """A GRNN of the drift against `lattice.features`, absolute or anchored, its σ chosen
    per level over the level's grid by `choose_sigma`'s `rule`: "min", the lowest mean
    fold error, inside the automatic choice (whose ladder rule then judges the rung once,
    σ → ∞ being the rung below it); "one_se" for a GRNN fitted on its own. With a single
    training unit, σ comes from that unit's own blocks in time (`GRNN`'s rule)."""

    def __init__(
        self,
        units,
        levels,
        anchored: bool,
        after_shape: bool,
        lattice: GrnnLattice,
        n_blocks: int,
        rule: str = "min",
    ) -> None:
        super().__init__(units, levels, anchored, after_shape)
        self.lattice = lattice
        self.n_blocks = int(n_blocks)
        self.rule = rule
        self.features = lattice.features
        n = lattice.union.shape[0]
        self._curves = {
            level: np.full((n, len(train)), np.nan)
            for level, train in levels.items()
            if len(train) >= 2 and level in lattice.grids
        }
        self._sigma: dict = {}
        lattice.register(self)

    def _values_at(self, sigma, unit, train, rows) -> np.ndarray:
        if self.anchored:
            return self.lattice.shifted_values(sigma, unit, train, rows)
        return self.lattice.cv.predict_at(sigma, unit, rows, train)

    def score(self, i: int, sigma: np.ndarray, level) -> None:
        """The fold errors of `level` at σ (union row `i`), when its grid holds σ."""
        curve = self._curves.get(level)
        if curve is None or i not in self.lattice.rows[level]:
            return
        train = self.levels[level]
        if self.anchored:
            errors = fold_errors(
                self.units,
                train,
                True,
                lambda u, others, rows: self._values_at(sigma, u, others, rows),
                self.after_shape,
            )
        else:  # the sums at the units' cells: the same RMS without forming residuals
            excluded = [g for g in range(len(self.units)) if g not in set(train)]
            errors = self.lattice.cv.fold_errors(sigma, excluded)[train]
        curve[i] = errors

    def choose(self) -> None:
        for level, train in self.levels.items():
            if level not in self.lattice.grids or not train:
                continue
            grid = self.lattice.grids[level]
            if grid.shape[0] == 1:
                self._sigma[level] = grid[0]
            elif len(train) >= 2:
                curve = self._curves[level][self.lattice.rows[level]]
                self._sigma[level] = grid[choose_sigma(grid, curve, self.rule)]
            else:  # one training unit: its own σ search by contiguous blocks in time
                self._sigma[level] = self.lattice.unit_sigma(train[0], self.n_blocks)

    def usable(self, level) -> bool:
        return level in self._sigma

    def sigma(self, level) -> float | list[float] | None:
        s = self._sigma.get(level)
        if s is None:
            return None
        return float(s[0]) if s.shape[0] == 1 else [float(v) for v in s]

    def errors(self, level) -> np.ndarray | None:
        if level not in self._curves:
            return super().errors(level) if level in self._sigma else None
        row = _row_of(self.lattice.union, self._sigma[level])
        return self._curves[level][row]

    def curve(self, level) -> dict | None:
        if level not in self._curves:
            return None
        grid = self.lattice.grids[level]
        curve = self._curves[level][self.lattice.rows[level]]
        with np.errstate(invalid="ignore"):
            rms = np.nanmean(curve, axis=1) if np.isfinite(curve).any() else []
        sigmas = grid[:, 0].tolist() if grid.shape[1] == 1 else grid.tolist()
        return {"sigma": sigmas, "rms_mg": [float(v) for v in rms]}

    def values(self, unit, train, rows, level) -> np.ndarray | None:
        if level not in self._sigma or not train:
            return None
        return self._values_at(self._sigma[level], unit, list(train), rows)

    def fit(self, train, level) -> GrnnShape | None:
        if level not in self._sigma:
            return None
        X = np.concatenate([self.lattice.xs[g] for g in train])
        y = np.concatenate([self.target(g) for g in train])
        return GrnnShape.fit(self.features, X, y, self.sigma(level))
