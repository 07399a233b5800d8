"""The polynomial in temperature that users would otherwise pick (docs/method.md §7).

PX4's thermal calibration: offset = X0 + X1·Δ + X2·Δ² + X3·Δ³ with Δ = T − TREF and T
clipped to [TMIN, TMAX], the training range; ArduPilot's TCAL is the same without its
constant, beside the device's own offset. Here the degree is a ladder, 1 → 2 → 3, each
rung's limit the one below (its top coefficient at 0), so that soaks at a few fixed
temperatures get the degree they support (`supported_degree`). Degree 0 is the constant
offset.

`PolynomialShape` is the fitted polynomial, least squares on every training sample (the
same as `numpy.polyfit(Δ, drift, degree)`). `PolynomialSums` holds the normal-equation sums
per run, so that the fit on any subset of the runs is the sum of theirs: every fold of the
automatic choice is a solve of at most 4 × 4. (It fits a polynomial in any one input: the
evaluation's least-squares row is the cubic against time.)
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from models.shapes.base import FittedShape, ShapeSearch, temperatures

__all__ = [
    "MAX_DEGREE",
    "PolynomialSearch",
    "PolynomialShape",
    "PolynomialSums",
    "supported_degree",
]

MAX_DEGREE = 3
#: A degree-d polynomial needs its inputs at d + 1 levels at least, a level being a bin of
#: 1/SUPPORT_BINS of the runs' span (for the anchored form, of the inputs' spread within
#: each run): three soak temperatures support a quadratic at most, a sweep every degree.
SUPPORT_BINS = 20
#: A normal matrix worse conditioned than this is not solved (the inputs do not determine
#: the coefficients).
MAX_CONDITION = 1e12


class PolynomialShape(FittedShape):
    """drift(T) = Σ coef[p]·Δ^p, Δ = clip(T, t_min, t_max) − t_ref (°C, mg)."""

    kind = "polynomial"
    features = ("temperature",)

    def __init__(self, coef: Sequence[float], t_ref: float, t_min: float, t_max: float) -> None:
        self.coef = tuple(float(c) for c in coef)
        self.t_ref, self.t_min, self.t_max = float(t_ref), float(t_min), float(t_max)

    @property
    def degree(self) -> int:
        return len(self.coef) - 1

    def polynomial(self, x, clip: bool = True) -> np.ndarray:
        """The polynomial at `x`, held at its ends beyond the training range (`clip=False`:
        the plain polynomial, as the evaluation's least-squares row in t)."""
        x = np.asarray(x, dtype=np.float64)
        delta = (np.clip(x, self.t_min, self.t_max) if clip else x) - self.t_ref
        out = np.full(delta.shape, self.coef[-1])
        for c in self.coef[-2::-1]:
            out = c + delta * out
        return out

    def predict(self, t: np.ndarray, temperature: np.ndarray | None = None) -> np.ndarray:
        return self.polynomial(temperatures(t, temperature))

    def extrapolating(self, t: np.ndarray, temperature: np.ndarray | None = None) -> np.ndarray:
        temp = temperatures(t, temperature)
        return (temp < self.t_min) | (temp > self.t_max)

    def summary(self) -> dict[str, Any]:
        return {**super().summary(), **self._fields()}

    def _fields(self) -> dict[str, Any]:
        return {"coef": list(self.coef), "t_ref": self.t_ref, "t_min": self.t_min,
                "t_max": self.t_max}  # fmt: skip

    def to_state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        return {"kind": self.kind, **self._fields()}, {}

    @classmethod
    def from_state(
        cls, state: Mapping[str, Any], arrays: Mapping[str, np.ndarray]
    ) -> PolynomialShape:
        return cls(state["coef"], state["t_ref"], state["t_min"], state["t_max"])

    def __eq__(self, other: object) -> bool:
        return isinstance(other, PolynomialShape) and self._fields() == other._fields()

    def __hash__(self) -> int:
        return hash((self.coef, self.t_ref, self.t_min, self.t_max))

    def __repr__(self) -> str:
        return (
            f"PolynomialShape({self.coef}, t_ref={self.t_ref:g}, [{self.t_min:g}, {self.t_max:g}])"
        )


def supported_degree(inputs: Sequence[np.ndarray], anchored: bool = False) -> int:
    """The highest degree (≤ MAX_DEGREE) the runs' inputs support, -1 for none: inputs at
    d + 1 levels at least (see SUPPORT_BINS). The anchored form learns from what varies
    within each run (its offsets take the rest), so there the spread of each run's inputs
    about its own mean counts."""
    arrays = [np.asarray(x, dtype=np.float64) for x in inputs]
    pooled = np.concatenate(arrays)
    span = float(pooled.max() - pooled.min())
    if span <= 0:
        return -1
    values = np.sort(np.concatenate([x - x.mean() for x in arrays]) if anchored else pooled)
    width = span / SUPPORT_BINS
    # the inputs' levels: each cluster of values (no gap wider than a bin) counts its width
    # in bins, at least one: a soak is one level, a sweep over the span twenty
    gaps = np.flatnonzero(np.diff(values) > width)
    starts, ends = np.r_[0, gaps + 1], np.r_[gaps, values.shape[0] - 1]
    levels = int(np.sum(np.maximum(1, np.ceil((values[ends] - values[starts]) / width))))
    return int(min(MAX_DEGREE, levels - 1)) if levels > 1 else -1


class PolynomialSums:
    """Σ u^p (p ≤ 6) and Σ u^p·y (p ≤ 3) per group, with u = (x − centre)/scale on one
    common basis; `fit(groups, degree)` solves the normal equations of any subset."""

    def __init__(self, inputs: Sequence[np.ndarray], targets: Sequence[np.ndarray]) -> None:
        pooled = np.concatenate([np.asarray(x, dtype=np.float64) for x in inputs])
        lo, hi = float(pooled.min()), float(pooled.max())
        self.centre = 0.5 * (lo + hi)
        self.scale = 0.5 * (hi - lo) if hi > lo else 1.0
        self.x_min = np.array([float(np.min(x)) for x in inputs])
        self.x_max = np.array([float(np.max(x)) for x in inputs])
        self.gram, self.rhs = [], []
        for x, y in zip(inputs, targets, strict=True):
            u = (np.asarray(x, dtype=np.float64) - self.centre) / self.scale
            powers = np.vander(u, 2 * MAX_DEGREE + 1, increasing=True)  # u^0 … u^6
            moments = powers.sum(axis=0)
            self.gram.append(
                np.array([moments[i : i + MAX_DEGREE + 1] for i in range(MAX_DEGREE + 1)])
            )
            self.rhs.append(powers[:, : MAX_DEGREE + 1].T @ np.asarray(y, dtype=np.float64))

    def fit(self, groups: Sequence[int], degree: int = MAX_DEGREE) -> PolynomialShape | None:
        """The polynomial of the groups' samples, or None when their inputs do not
        determine `degree` + 1 coefficients."""
        groups = list(groups)
        k = degree + 1
        gram = sum(self.gram[g][:k, :k] for g in groups)
        rhs = sum(self.rhs[g][:k] for g in groups)
        if np.linalg.cond(gram) > MAX_CONDITION:
            return None
        return self._in_delta(groups, np.linalg.solve(gram, rhs))

    def fit_with_offsets(
        self, groups: Sequence[int], degree: int = MAX_DEGREE
    ) -> tuple[PolynomialShape, dict[int, float]] | None:
        """ArduPilot's form: one offset per group and a common polynomial without
        constant, by least squares over every sample (the offsets profiled out: each
        group's moments taken about its own means). Returns (the polynomial, coef[0] = 0;
        {group: offset}), or None when what varies within the groups does not determine
        `degree` coefficients."""
        groups = list(groups)
        gram = np.zeros((degree, degree))
        rhs = np.zeros(degree)
        for g in groups:
            n, first = self.gram[g][0, 0], self.gram[g][1 : degree + 1, 0]  # count, Σ u^p
            gram += self.gram[g][1 : degree + 1, 1 : degree + 1] - np.outer(first, first) / n
            rhs += self.rhs[g][1 : degree + 1] - first * (self.rhs[g][0] / n)
        if degree < 1 or np.linalg.cond(gram) > MAX_CONDITION:
            return None
        c_u = np.concatenate([[0.0], np.linalg.solve(gram, rhs)])
        poly = self._in_delta(groups, c_u)
        k0 = poly.coef[0]  # the constant of the re-expansion goes to the offsets
        offsets = {
            g: float(self.rhs[g][0] / self.gram[g][0, 0])  # the group's mean target …
            - float(np.dot(c_u[1:], self.gram[g][1 : degree + 1, 0]) / self.gram[g][0, 0])
            + k0  # … minus its mean shape
            for g in groups
        }
        shape = PolynomialShape((0.0, *poly.coef[1:]), poly.t_ref, poly.t_min, poly.t_max)
        return shape, offsets

    def _in_delta(self, groups: list[int], c_u: np.ndarray) -> PolynomialShape:
        """Coefficients in u = (x − centre)/scale re-expanded about t_ref, the groups'
        mid-range (Δ = x − t_ref), with their range as the clip."""
        x_min = float(min(self.x_min[g] for g in groups))
        x_max = float(max(self.x_max[g] for g in groups))
        t_ref = 0.5 * (x_min + x_max)
        poly = np.polynomial.Polynomial(c_u)
        u_of_delta = np.polynomial.Polynomial(
            [(t_ref - self.centre) / self.scale, 1.0 / self.scale]
        )
        coef = poly(u_of_delta).coef
        coef = np.pad(coef, (0, len(c_u) - coef.shape[0]))
        return PolynomialShape(coef, t_ref, x_min, x_max)


class PolynomialSearch(ShapeSearch):
    """A polynomial of `degree` in temperature, absolute (PX4) or, anchored, without its
    constant beside each run's offset (ArduPilot): fitted on any subset of the units from
    their per-unit sums."""

    def __init__(self, units, levels, anchored: bool, after_shape: bool, degree: int) -> None:
        super().__init__(units, levels, anchored, after_shape)
        self.degree = int(degree)
        self._sums = PolynomialSums([u.temp for u in units], [u.dn for u in units])
        self._fits: dict[frozenset, PolynomialShape | None] = {}

    def supported(self, train: Sequence[int]) -> bool:
        """Whether the units' temperatures support this degree (`supported_degree`)."""
        temps = [self.units[g].temp for g in train]
        return supported_degree(temps, self.anchored) >= self.degree

    def usable(self, level) -> bool:
        return (
            self.supported(self.levels[level]) and self.fit(self.levels[level], level) is not None
        )

    def fit(self, train, level) -> PolynomialShape | None:
        key = frozenset(train)
        if key not in self._fits:
            if not train or not self.supported(train):
                self._fits[key] = None
            elif self.anchored:
                fitted = self._sums.fit_with_offsets(list(train), self.degree)
                self._fits[key] = None if fitted is None else fitted[0]
            else:
                self._fits[key] = self._sums.fit(list(train), self.degree)
        return self._fits[key]

    def values(self, unit, train, rows, level) -> np.ndarray | None:
        poly = self.fit(train, level)
        return None if poly is None else poly.polynomial(self.units[unit].temp[rows])
