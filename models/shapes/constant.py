"""No shape, and the constant offset: the bottom rungs of every ladder.

`NoShape` is identity's (and offset-only anchoring's: with an anchor, the device's own
offset is all it subtracts). `ConstantShape` is the training runs' mean offset, what a
factory calibration stores: the mean of their denoised drift over every sample, which is
also the paper's GRNN at σ → ∞ and a polynomial of degree 0.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from models.shapes.base import FittedShape, ListEvaluator, ShapeSearch


class NoShape(FittedShape):
    kind = "none"

    def predict(self, t: np.ndarray, temperature: np.ndarray | None = None) -> np.ndarray:
        return np.zeros(np.shape(t))

    def list_evaluator(self) -> ListEvaluator:
        return lambda t: [0.0] * len(t)

    def to_state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        return {"kind": self.kind}, {}

    @classmethod
    def from_state(cls, state: Mapping[str, Any], arrays: Mapping[str, np.ndarray]) -> NoShape:
        return cls()


class ConstantShape(FittedShape):
    kind = "constant"

    def __init__(self, value_mg: float) -> None:
        self.value_mg = float(value_mg)

    def predict(self, t: np.ndarray, temperature: np.ndarray | None = None) -> np.ndarray:
        return np.full(np.shape(t), self.value_mg)

    def list_evaluator(self) -> ListEvaluator:
        value = self.value_mg
        return lambda t: [value] * len(t)

    def summary(self) -> dict[str, Any]:
        return {**super().summary(), "value_mg": self.value_mg}

    def to_state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        return {"kind": self.kind, "value_mg": self.value_mg}, {}

    @classmethod
    def from_state(
        cls, state: Mapping[str, Any], arrays: Mapping[str, np.ndarray]
    ) -> ConstantShape:
        return cls(float(state["value_mg"]))


class NoShapeSearch(ShapeSearch):
    """Identity, or (anchored) offset-only anchoring: nothing to fit."""

    def values(self, unit, train, rows, level) -> np.ndarray:
        return np.zeros(self.units[unit].t[rows].shape)

    def fit(self, train, level) -> NoShape:
        return NoShape()


class ConstantSearch(ShapeSearch):
    """The training units' mean denoised drift over every sample."""

    def __init__(self, units, levels, anchored: bool, after_shape: bool = False) -> None:
        super().__init__(units, levels, anchored, after_shape)
        self._sums = [(float(np.sum(self.target(g))), u.dn.shape[0]) for g, u in enumerate(units)]

    def value(self, train: Sequence[int]) -> float:
        total = sum(self._sums[g][0] for g in train)
        return total / sum(self._sums[g][1] for g in train)

    def values(self, unit, train, rows, level) -> np.ndarray:
        return np.full(self.units[unit].t[rows].shape, self.value(train))

    def fit(self, train, level) -> ConstantShape:
        return ConstantShape(self.value(train))
