"""The cross-validation units of one axis, and the one rule by which a unit is compensated:
in training folds, in the evaluation and in serving alike.

A unit is a run (leave-one-run-out), or, with a single run, one of its folds: short blocks
of it in time dealt round-robin (`interleaved_folds`), each block scored on its core only.
With an anchor window W, a run's first W seconds are its *window*.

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
    "BLOCKS_PER_FOLD",
    "Unit",
    "fold_errors",
    "interleaved_folds",
    "mean_offset",
    "own_offset",
    "residual",
    "rms",
    "sample_offsets",
]


@dataclass
class Unit:
    """One cross-validation unit: a run, or a fold of the single run.

    dn is the denoised drift (the raw drift when not denoising); window marks the samples
    in the first W seconds (None without an anchor, and for a fold of one run); offset is
    the raw drift's mean there (nan without a window); rate_hz is its run's mean sample
    rate; scored marks the samples its fold error is taken over (None: all; a fold of one
    run leaves out its blocks' ends, see `interleaved_folds`). Every sample trains."""

    name: str
    t: np.ndarray
    temp: np.ndarray | None
    raw: np.ndarray
    dn: np.ndarray
    window: np.ndarray | None
    offset: float
    rate_hz: float
    scored: np.ndarray | None = None

    def score(self, x: np.ndarray) -> np.ndarray:
        """The part of a series over this unit's samples that its fold error counts."""
        return x if self.scored is None else x[self.scored]


def rms(x: np.ndarray) -> float:
    return math.sqrt(float(np.mean(np.square(x))))


#: A single run's folds are each made of this many blocks (fewer on a short run).
BLOCKS_PER_FOLD = 4


def interleaved_folds(
    t: np.ndarray, n_folds: int, min_buffer_s: float = 0.0
) -> tuple[list[np.ndarray], list[np.ndarray], float]:
    """A single run's folds (docs/method.md, "One run"): the run cut into n_folds ×
    `BLOCKS_PER_FOLD` blocks of equal sample counts, dealt round-robin, so that every fold
    spans the run and its temperatures; each block scored on its core only, a buffer of
    a quarter of the block (at least `min_buffer_s`) left out at each end, so that no
    scored sample lies within the buffer of a sample the other folds train on. Returns
    (each fold's sample indices, each fold's scored mask over them, the buffer in s)."""
    t = np.asarray(t, dtype=np.float64)
    n, k = t.shape[0], int(n_folds)
    duration = float(t[-1] - t[0])
    m = BLOCKS_PER_FOLD
    # fewer blocks where a block would be under 8 samples or shorter than 4 buffers
    while m > 1 and (n < 8 * k * m or duration / (k * m) < 4 * min_buffer_s):
        m -= 1
    edges = [(i * n) // (k * m) for i in range(k * m + 1)]
    buffer_s = max(duration / (k * m) / 4, float(min_buffer_s))
    rows: list[list[np.ndarray]] = [[] for _ in range(k)]
    cores: list[list[np.ndarray]] = [[] for _ in range(k)]
    for b in range(k * m):
        block = np.arange(edges[b], edges[b + 1])
        tb = t[block]
        rows[b % k].append(block)
        cores[b % k].append((tb - tb[0] >= buffer_s) & (tb[-1] - tb >= buffer_s))
    folds = [np.concatenate(r) for r in rows]
    scored = [np.concatenate(c) for c in cores]
    if not all(c.any() for c in scored):  # blocks too short for a core: score them whole
        scored, buffer_s = [np.ones(f.shape[0], dtype=bool) for f in folds], 0.0
    return folds, scored, buffer_s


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
        out.append(rms(units[u].score(residual(units[u], shape, anchored, offset, after_shape))))
    return np.array(out)
