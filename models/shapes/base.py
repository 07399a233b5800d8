"""What every drift shape is, fitted: a function of the inputs (time since power-on,
temperature) in mg, its streaming form, and its artifact form.

A shape is one class per kind (`models.shapes`): `NoShape`, `ConstantShape`,
`PolynomialShape`, `GrnnShape`. Each also has a search class beside it that fits it on an
axis's cross-validation units and scores it (`models.selection`). A *candidate*
(`models.candidates`) is a shape with its inputs and its anchoring.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping, Sequence
from typing import Any, ClassVar

import numpy as np

from models.folds import Unit, fold_errors

#: (t, temperature or None) -> the shape at those samples, mg.
Evaluator = Callable[[np.ndarray, np.ndarray | None], np.ndarray]
#: A shape of time alone for a few increasing Python floats (a stream's small frame), with
#: the bits of its array form; None where it needs that form after all.
ListEvaluator = Callable[[list[float]], "list[float] | None"]


class FittedShape(ABC):
    """A fitted drift shape: drift (mg) as a function of (t, temperature)."""

    kind: ClassVar[str]
    #: The inputs the shape reads ("t", "temperature").
    features: tuple[str, ...] = ()

    @property
    def uses_temperature(self) -> bool:
        return "temperature" in self.features

    @abstractmethod
    def predict(self, t: np.ndarray, temperature: np.ndarray | None = None) -> np.ndarray:
        """The shape at each sample (elementwise: a stream cut into frames gets the same
        numbers as the batch)."""

    def evaluator(self, increasing: bool = False) -> Evaluator:
        """`predict` resolved once for a stream (a shape with a faster form, such as the
        GRNN on time's table, returns that). `increasing`: the caller passes finite,
        strictly increasing times."""
        return self.predict

    def list_evaluator(self) -> ListEvaluator | None:
        """`evaluator(increasing=True)` in plain Python for a few floats (see
        `ListEvaluator`); None for a shape with no such path (one that reads temperature)."""
        return None

    def exact(self, t: np.ndarray, temperature: np.ndarray | None = None) -> np.ndarray:
        """The shape computed without any table (the same as `predict` unless the shape
        has a faster, tabulated form)."""
        return self.predict(t, temperature)

    def extrapolating(self, t: np.ndarray, temperature: np.ndarray | None = None) -> np.ndarray:
        """True where a query lies outside what the shape was fitted on."""
        return np.zeros(np.shape(t), dtype=bool)

    def prepare(self) -> None:  # noqa: B027 - optional: most shapes have nothing to build
        """Build what `evaluator` uses now, rather than on first use."""

    @property
    def sigma(self) -> float | list[float] | None:
        """The GRNN spread (one per feature), or None for a shape without one."""
        return None

    def summary(self) -> dict[str, Any]:
        """What the version's params show of the shape (JSON)."""
        return {"kind": self.kind, "features": list(self.features)}

    @abstractmethod
    def to_state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """The artifact form: (JSON-able state, named arrays)."""

    @classmethod
    @abstractmethod
    def from_state(cls, state: Mapping[str, Any], arrays: Mapping[str, np.ndarray]) -> FittedShape:
        """The shape back from `to_state`'s output."""


def temperatures(t: np.ndarray, temperature: np.ndarray | None) -> np.ndarray:
    """Temperature per sample (a scalar is broadcast); ValueError when it is missing."""
    if temperature is None:
        raise ValueError("this model uses temperature: give temperature_c")
    return np.broadcast_to(np.asarray(temperature, dtype=np.float64), np.shape(t))


class ShapeSearch(ABC):
    """A candidate's shape fitted and scored on one axis's cross-validation units.

    units: the axis's units (`models.folds.Unit`); levels: {level: the training units of
    that level} (None: every training unit; k: all but unit k, an outer fold of the nested
    evaluation); anchored: whether the candidate is anchored (its shape is then fitted on
    each run's drift relative to its window offset, and compensated by `models.folds`'
    rule); after_shape: its offset is what the shape leaves in the window. Fitting the
    shape, its hyper-parameters per level and its fold errors live here; how a residual is
    formed lives in `models.folds`, the same for every shape.
    """

    def __init__(
        self,
        units: Sequence[Unit],
        levels: Mapping[Any, list[int]],
        anchored: bool,
        after_shape: bool = False,
    ) -> None:
        self.units = units
        self.levels = levels
        self.anchored = anchored
        self.after_shape = after_shape

    def search(self, progress: Callable[[float], None] | None = None) -> None:  # noqa: B027
        """Do the work every level shares (a σ search); `progress(fraction)` as it goes."""

    def usable(self, level) -> bool:
        """Whether the shape can be fitted on the training units of `level`."""
        return True

    @abstractmethod
    def values(
        self, unit: int, train: Sequence[int], rows: np.ndarray | slice, level
    ) -> np.ndarray | None:
        """The shape fitted on units `train` (with the hyper-parameters chosen at `level`),
        at samples `rows` of `unit`; None when it cannot be fitted on them."""

    def errors(self, level) -> np.ndarray | None:
        """Each training unit's error at `level`, its shape fitted on the others and
        compensated as serving would (in training-unit order); None when it cannot fit."""
        return fold_errors(
            self.units,
            self.levels[level],
            self.anchored,
            lambda u, others, rows: self.values(u, others, rows, level),
            self.after_shape,
        )

    @abstractmethod
    def fit(self, train: Sequence[int], level) -> FittedShape | None:
        """The shape fitted on units `train` (every sample), for a model version."""

    def sigma(self, level) -> float | list[float] | None:
        """The GRNN spread chosen at `level`, or None."""
        return None

    def curve(self, level) -> dict | None:
        """The σ search at `level` (σ and mean fold RMS), or None."""
        return None

    def target(self, unit: int) -> np.ndarray:
        """What the shape is fitted to on a unit: its denoised drift, relative to its
        window offset when anchored (a constant per run, which the rule cancels; it keeps
        the runs' differing offsets out of the shape)."""
        u = self.units[unit]
        return u.dn - u.offset if self.anchored else u.dn
