"""Drift shapes, one class per kind: none, the constant offset, the polynomial in
temperature, the GRNN. Each fitted shape predicts, gives its streaming form and its
artifact form (`models.shapes.base.FittedShape`); `from_state` reads any of them back."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from models.shapes.base import Evaluator, FittedShape, ListEvaluator
from models.shapes.constant import ConstantShape, NoShape
from models.shapes.grnn import FEATURE_SCALES, GrnnShape, design
from models.shapes.polynomial import PolynomialShape, PolynomialSums, supported_degree

KINDS: dict[str, type[FittedShape]] = {
    cls.kind: cls for cls in (NoShape, ConstantShape, PolynomialShape, GrnnShape)
}


def from_state(state: Mapping[str, Any], arrays: Mapping[str, np.ndarray]) -> FittedShape:
    """The fitted shape an artifact stored (`FittedShape.to_state`)."""
    kind = state.get("kind")
    if kind not in KINDS:
        raise ValueError(f"unknown shape kind {kind!r}")
    return KINDS[kind].from_state(state, arrays)


__all__ = [
    "FEATURE_SCALES",
    "KINDS",
    "ConstantShape",
    "Evaluator",
    "FittedShape",
    "GrnnShape",
    "ListEvaluator",
    "NoShape",
    "PolynomialShape",
    "PolynomialSums",
    "design",
    "from_state",
    "supported_degree",
]
