"""The per-axis cubic in temperature that users would otherwise pick (docs/method.md §7).

PX4's thermal calibration: offset = X0 + X1·Δ + X2·Δ² + X3·Δ³ with Δ = T − TREF and T
clipped to [TMIN, TMAX], the training range (ArduPilot's TCAL is the same cubic without
its constant, beside an ordinary offset). `CubicInTemperature` is that model, fitted by
least squares on every training sample, exactly `numpy.polyfit(Δ, drift, 3)`.

`CubicSums` holds the normal-equation sums per run, so that the fit on any subset of the
runs is the sum of theirs: the leave-one-run-out folds of the automatic selection need a
cubic for each subset, and this makes each of them a 4×4 solve. (It fits a cubic in any one
input: the evaluation's least-squares row is the same fit against time.)
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["DEGREE", "CubicInTemperature", "CubicSums"]

DEGREE = 3


@dataclass(frozen=True)
class CubicInTemperature:
    """drift(T) = Σ coef[p]·Δ^p, Δ = clip(T, t_min, t_max) − t_ref (°C, mg)."""

    coef: tuple[float, float, float, float]
    t_ref: float
    t_min: float
    t_max: float

    def predict(self, temperature_c, clip: bool = True) -> np.ndarray:
        """The cubic at `temperature_c`, held at its ends beyond the training range
        (`clip=False`: the plain polynomial, as the evaluation's least-squares row in t)."""
        x = np.asarray(temperature_c, dtype=np.float64)
        delta = (np.clip(x, self.t_min, self.t_max) if clip else x) - self.t_ref
        c0, c1, c2, c3 = self.coef
        return c0 + delta * (c1 + delta * (c2 + delta * c3))

    def to_dict(self) -> dict:
        return {
            "coef": list(self.coef),
            "t_ref": self.t_ref,
            "t_min": self.t_min,
            "t_max": self.t_max,
        }

    @classmethod
    def from_dict(cls, data: dict) -> CubicInTemperature:
        return cls(
            tuple(float(c) for c in data["coef"]),
            *(float(data[k]) for k in ("t_ref", "t_min", "t_max")),
        )


class CubicSums:
    """Σ Δ^p (p ≤ 6) and Σ Δ^p·y (p ≤ 3) per group, with Δ = (T − centre)/scale on one
    common basis; `fit(groups)` solves the normal equations of any subset."""

    def __init__(self, temps: Sequence[np.ndarray], targets: Sequence[np.ndarray]) -> None:
        all_t = np.concatenate([np.asarray(t, dtype=np.float64) for t in temps])
        lo, hi = float(all_t.min()), float(all_t.max())
        self.centre = 0.5 * (lo + hi)
        self.scale = 0.5 * (hi - lo) if hi > lo else 1.0
        self.t_min = np.array([float(np.min(t)) for t in temps])
        self.t_max = np.array([float(np.max(t)) for t in temps])
        self.gram, self.rhs = [], []
        for t, y in zip(temps, targets, strict=True):
            u = (np.asarray(t, dtype=np.float64) - self.centre) / self.scale
            powers = np.vander(u, 2 * DEGREE + 1, increasing=True)  # u^0 … u^6
            moments = powers.sum(axis=0)
            self.gram.append(np.array([moments[i : i + DEGREE + 1] for i in range(DEGREE + 1)]))
            self.rhs.append(powers[:, : DEGREE + 1].T @ np.asarray(y, dtype=np.float64))

    def fit(self, groups: Sequence[int]) -> CubicInTemperature | None:
        """The cubic of the groups' samples, or None when they span too little temperature
        for four coefficients."""
        groups = list(groups)
        gram = sum(self.gram[g] for g in groups)
        rhs = sum(self.rhs[g] for g in groups)
        if np.linalg.cond(gram) > 1e12:
            return None
        return self._in_delta(groups, np.linalg.solve(gram, rhs))

    def fit_with_offsets(
        self, groups: Sequence[int]
    ) -> tuple[CubicInTemperature, dict[int, float]] | None:
        """ArduPilot's form: one offset per group and a common cubic without constant,
        by least squares over every sample (the offsets profiled out: each group's moments
        taken about its own means). Returns (the cubic, coef[0] = 0; {group: offset}), or
        None when the groups span too little temperature."""
        groups = list(groups)
        gram = np.zeros((DEGREE, DEGREE))
        rhs = np.zeros(DEGREE)
        for g in groups:
            n, first = self.gram[g][0, 0], self.gram[g][1:, 0]  # count, Σ u^p (p = 1 … 3)
            gram += self.gram[g][1:, 1:] - np.outer(first, first) / n
            rhs += self.rhs[g][1:] - first * (self.rhs[g][0] / n)
        if np.linalg.cond(gram) > 1e12:
            return None
        c_u = np.concatenate([[0.0], np.linalg.solve(gram, rhs)])
        cubic = self._in_delta(groups, c_u)
        k0 = cubic.coef[0]  # the constant of the re-expansion goes to the offsets
        offsets = {
            g: float(self.rhs[g][0] / self.gram[g][0, 0])  # the group's mean drift …
            - float(np.dot(c_u[1:], self.gram[g][1:, 0]) / self.gram[g][0, 0])  # … − shape
            + k0
            for g in groups
        }
        shape = CubicInTemperature((0.0, *cubic.coef[1:]), cubic.t_ref, cubic.t_min, cubic.t_max)
        return shape, offsets

    def _in_delta(self, groups: list[int], c_u: np.ndarray) -> CubicInTemperature:
        """Coefficients in u = (T − centre)/scale re-expanded about t_ref, the groups'
        mid-range, in °C (Δ = T − t_ref), with their range as the clip."""
        t_min = float(min(self.t_min[g] for g in groups))
        t_max = float(max(self.t_max[g] for g in groups))
        t_ref = 0.5 * (t_min + t_max)
        poly = np.polynomial.Polynomial(c_u)
        u_of_delta = np.polynomial.Polynomial(
            [(t_ref - self.centre) / self.scale, 1.0 / self.scale]
        )
        coef = poly(u_of_delta).coef
        coef = np.pad(coef, (0, DEGREE + 1 - coef.shape[0]))
        return CubicInTemperature(tuple(float(c) for c in coef), t_ref, t_min, t_max)
