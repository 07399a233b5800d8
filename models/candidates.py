"""The candidates an axis can be served with, and the ladders they stand on.

A candidate is a shape (`models.shapes`) with its inputs and its anchoring: one row of
`CANDIDATES`. The automatic choice walks a ladder, simplest first, each richer rung
containing the simpler one as a limit (docs/method.md §7):

- without an anchor: identity → the constant offset (the training runs' mean drift, the
  paper's GRNN at σ → ∞ and a polynomial of degree 0) → the polynomial in temperature of
  degree 1 → 2 → 3 (each the one below when its top coefficient is 0) → the paper's GRNN
  on time → the GRNNs on temperature and on (time, temperature);
- with an anchor window: offset-only anchoring → the anchored constant (the device's own
  offset plus the training runs' mean departure from theirs after the window; 0:
  offset-only) → the anchored polynomial in temperature, 1 → 2 → 3 (all coefficients 0:
  offset-only) → the anchored GRNNs on time: the shape less its own mean over the window
  (σ → ∞: offset-only), and the shape learnt on each run's drift less its window mean
  (σ → ∞: the anchored constant) → the GRNNs on temperature and on (time, temperature).

Temperature rungs stand on the ladder when the runs qualify (`models.selection`).
To add a candidate: add its row here, and if its shape is new, a shape class with its
search (`models.shapes`); `search_for` builds the search of a row.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from models.shapes.base import ShapeSearch
from models.shapes.constant import ConstantSearch, NoShapeSearch
from models.shapes.grnn import GrnnLattice, GrnnSearch
from models.shapes.polynomial import PolynomialSearch

__all__ = [
    "ANCHORED_LADDER",
    "CANDIDATES",
    "LADDER",
    "Candidate",
    "method_candidate",
    "search_for",
    "sigma_rule",
]


@dataclass(frozen=True)
class Candidate:
    """A model an axis can be served with: a shape kind, its inputs, its anchoring."""

    name: str
    shape: str  # "none" | "constant" | "polynomial" | "grnn"
    features: tuple[str, ...]
    anchored: bool
    description: str
    degree: int | None = None  # the polynomial's
    #: How an anchored candidate takes a run's own offset (`models.folds`): False, the
    #: window's mean drift (a shape of time learnt relative to it); True, what the shape
    #: leaves in the window (a shape of temperature fitted with one offset per run, and
    #: §7's shape of time less its own mean over the window).
    offset_after_shape: bool = False

    @property
    def uses_temperature(self) -> bool:
        return "temperature" in self.features


def _poly(degree: int, anchored: bool) -> Candidate:
    word = {1: "linear", 2: "quadratic", 3: "cubic"}[degree]
    if anchored:
        how = "ArduPilot's form: without constant, beside the device's own offset"
        return Candidate(
            f"anchored_{word}_temperature", "polynomial", ("temperature",), True,
            f"polynomial of degree {degree} in temperature; {how}", degree, True,
        )  # fmt: skip
    return Candidate(
        f"{word}_temperature", "polynomial", ("temperature",), False,
        f"polynomial of degree {degree} in temperature (PX4's form)", degree,
    )  # fmt: skip


CANDIDATES: dict[str, Candidate] = {
    c.name: c
    for c in (
        Candidate("identity", "none", (), False, "no compensation"),
        Candidate("constant", "constant", (), False, "the training runs' mean offset"),
        *(_poly(d, False) for d in (1, 2, 3)),
        Candidate("paper", "grnn", ("t",), False, "the paper: GRNN of drift against time"),
        Candidate(
            "offset_only_anchor",
            "none",
            (),
            True,
            "no shape: the device's own offset over its first W s",
        ),
        Candidate(
            "anchored_constant",
            "constant",
            (),
            True,
            "the device's own offset plus the training runs' mean departure from theirs",
        ),  # fmt: skip
        *(_poly(d, True) for d in (1, 2, 3)),
        Candidate(
            "anchored_shape",
            "grnn",
            ("t",),
            True,
            "GRNN of drift against time less its own mean over the anchor window, beside "
            "the device's own offset (σ → ∞: offset-only)",
            offset_after_shape=True,
        ),
        Candidate(
            "anchored",
            "grnn",
            ("t",),
            True,
            "GRNN of each run's drift less its window mean, beside the device's own offset "
            "(σ → ∞: the anchored constant)",
        ),
        Candidate("temperature_only", "grnn", ("temperature",), False, "GRNN on temperature"),
        Candidate(
            "temperature",
            "grnn",
            ("t", "temperature"),
            False,
            "GRNN on (t, temperature), one σ per feature",
        ),  # fmt: skip
    )
}

#: The ladders, simplest first.
LADDER = (
    "identity",
    "constant",
    "linear_temperature",
    "quadratic_temperature",
    "cubic_temperature",
    "paper",
    "temperature_only",
    "temperature",
)
ANCHORED_LADDER = (
    "offset_only_anchor",
    "anchored_constant",
    "anchored_linear_temperature",
    "anchored_quadratic_temperature",
    "anchored_cubic_temperature",
    "anchored_shape",
    "anchored",
    "temperature_only",
    "temperature",
)


def method_candidate(method: str, features: Sequence[str], anchored: bool) -> str:
    """The candidate an explicit `method` names ("paper": a GRNN on `features`)."""
    if method == "identity":
        return "identity"
    if method == "constant":
        if anchored:
            raise ValueError("method 'constant' with anchor_s is method 'offset'")
        return "constant"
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
            "anchoring applies to a GRNN on time alone and to the polynomial; a GRNN on "
            "temperature predicts the drift itself"
        )
    return {("temperature",): "temperature_only", ("t", "temperature"): "temperature"}[feats]


def search_for(
    candidate: Candidate,
    units,
    levels: Mapping[Any, list[int]],
    lattices: dict[tuple[str, ...], GrnnLattice],
    sigma: float | str,
    n_blocks: int,
    automatic: bool = True,
) -> ShapeSearch:
    """The search of `candidate` on an axis's units (GRNNs of one feature set share a
    lattice, made on first use in `lattices`); `automatic`: inside the automatic choice
    (else the candidate is named and fitted on its own)."""
    anchoring = (candidate.anchored, candidate.offset_after_shape)
    if candidate.shape == "none":
        return NoShapeSearch(units, levels, *anchoring)
    if candidate.shape == "constant":
        return ConstantSearch(units, levels, *anchoring)
    if candidate.shape == "polynomial":
        return PolynomialSearch(units, levels, *anchoring, candidate.degree)
    lattice = lattices.get(candidate.features)
    if lattice is None:
        lattice = lattices[candidate.features] = GrnnLattice(
            units, levels, candidate.features, sigma
        )
    return GrnnSearch(
        units, levels, *anchoring, lattice, n_blocks, sigma_rule(candidate, automatic)
    )


def sigma_rule(candidate: Candidate, automatic: bool) -> str:
    """How a GRNN candidate's σ is taken from its grid (`choose_sigma`'s rule): inside the
    automatic choice its lowest-error σ, the ladder's rule then judging the rung once; a
    GRNN fitted on its own, and σ pairs of a GRNN on (t, T), by the one-standard-error
    rule (the pairs' minimum lies at the 2-D lattice's resolution, where its binning
    decides more than the data do)."""
    return "min" if automatic and len(candidate.features) == 1 else "one_se"
