"""The cross-validation units of one axis, and the one rule by which a unit is compensated:
in training folds, in the evaluation and in serving alike.

A unit is a run (leave-one-run-out), or a contiguous block of the single run. With an
anchor window W, a run's first W seconds are its *window*.

The anchoring rule (docs/method.md §7). An anchored candidate's shape s is fitted on the
training runs; a run's own offset b is taken from its window; a sample inside the window is
compensated with the training runs' mean offset (its own is not known yet: a stream is
still in its window), every later one with its own. How b is taken depends on the shape:
- a shape of time is learnt relative to each run's window mean (each run's drift minus
  its own mean there), so b is the window's mean drift;
- a shape of temperature is fitted with one free offset per run (the window's temperature
  differs from one power-on to the next), so b is what the shape leaves there, the mean of
  drift − s over the window (`after_shape`).
A candidate that is not anchored subtracts its shape alone.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

__all__ = [
    "Unit",
    "fold_errors",
    "mean_offset",
    "own_offset",
    "residual",
    "rms",
    "sample_offsets",
]


@dataclass
class Unit:
    """One cross-validation unit: a run, or a block of the single run.

    dn is the denoised drift (the raw drift when not denoising); window marks the samples
    in the first W seconds (None without an anchor, and for blocks); offset is the raw
    drift's mean there (nan without a window)."""

    name: str
    t: np.ndarray
    temp: np.ndarray | None
    raw: np.ndarray
    dn: np.ndarray
    window: np.ndarray | None
    offset: float

    @property
    def duration_s(self) -> float:
        return float(self.t[-1] - self.t[0])


def rms(x: np.ndarray) -> float:
    return math.sqrt(float(np.mean(np.square(x))))


def own_offset(raw_window: np.ndarray, shape_window: np.ndarray, after_shape: bool) -> float:
    """A run's (or a stream's) own offset from its anchor window: the mean drift there, or
    with `after_shape` the mean of what the shape leaves of it."""
    return float(np.mean(raw_window - shape_window if after_shape else raw_window))


def sample_offsets(
    inside: np.ndarray | None, mean_offset_mg: float, own: float | None
) -> np.ndarray | float:
    """The offset subtracted from each sample besides the shape: the training runs' mean
    offset inside the window (`inside`, per sample) and wherever the device's own (`own`)
    is not known; the device's own after the window."""
    if inside is None or own is None:
        return mean_offset_mg
    return np.where(inside, mean_offset_mg, own)


#: (unit, its samples) -> the shape fitted on some training units, at those samples.
Values = Callable[[int, np.ndarray | slice], np.ndarray]


def mean_offset(
    units: Sequence[Unit], train: Sequence[int], values: Values, after_shape: bool
) -> float:
    """The training runs' mean own offset under a shape (`values`: the shape at a unit's
    samples, fitted on `train`)."""
    return float(
        np.mean(
            [
                own_offset(units[r].raw[units[r].window], values(r, units[r].window), after_shape)
                for r in train
            ]
        )
    )


def residual(
    unit: Unit,
    shape: np.ndarray,
    anchored: bool,
    mean_offset_mg: float = 0.0,
    after_shape: bool = False,
    signal: np.ndarray | None = None,
) -> np.ndarray:
    """A unit's denoised drift (or `signal`, e.g. its raw drift) as serving would leave
    it: minus the shape, and for an anchored candidate minus the training runs' mean offset
    in its window and its own offset after (always taken from the raw drift, as a stream
    takes it)."""
    signal = unit.dn if signal is None else signal
    if not anchored:
        return signal - shape
    own = own_offset(unit.raw[unit.window], shape[unit.window], after_shape)
    return signal - shape - sample_offsets(unit.window, mean_offset_mg, own)


def fold_errors(
    units: Sequence[Unit],
    train: Sequence[int],
    anchored: bool,
    values: Callable[[int, list[int], np.ndarray | slice], np.ndarray | None],
    after_shape: bool = False,
) -> np.ndarray | None:
    """Each training unit's RMS residual, its shape fitted on the other units of `train`
    (`values(unit, others, samples)`, None when it cannot be fitted there): the
    candidate's leave-one-out errors, in `train` order; None when some fold cannot fit."""
    out = []
    for u in train:
        others = [g for g in train if g != u]
        shape = values(u, others, slice(None))
        if shape is None:
            return None
        offset = 0.0
        if anchored:
            offset = mean_offset(
                units, others, lambda r, rows, o=others: values(r, o, rows), after_shape
            )
        out.append(rms(residual(units[u], shape, anchored, offset, after_shape)))
    return np.array(out)
