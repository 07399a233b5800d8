"""The bounds of a sample's numbers, the one rule of every door that takes samples.

A time, a reading (in the unit it is given in) and a temperature must each be a finite
number within its bound: the schema states the bounds (service.schemas.runs), uploads and
`/compensate` check them on their arrays (service.upload.ingest.canonicalize, CSV bodies
and streamed JSON skipping per-number validation), and a stream checks every frame with
the same bounds before anything else reads it (service.streaming.session). The bounds hold
any real sensor with room to spare and keep every derived number finite (mg, drift
statistics, timestamps).

Numpy only, so that the stream does not import the upload machinery. The checks are
vectorised; a frame of a few rows (Python floats) is checked in plain Python first, where
numpy's per-call cost would be most of the work.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

MAX_READING = 1e9  # in the samples' unit: a 24-bit count, 10⁶ g or m/s² alike
MAX_SECONDS = 1e9  # 31 years since power-on; a 10 µs step still shows at the top
MIN_TEMPERATURE_C, MAX_TEMPERATURE_C = -273.15, 1000.0


@dataclass(frozen=True, slots=True)
class Bound:
    """A closed interval a sample's number must be finite and inside of."""

    low: float
    high: float

    @property
    def rule(self) -> str:
        return f"a finite number in [{self.low:g}, {self.high:g}]"


SECONDS = Bound(-MAX_SECONDS, MAX_SECONDS)
READING = Bound(-MAX_READING, MAX_READING)
CELSIUS = Bound(MIN_TEMPERATURE_C, MAX_TEMPERATURE_C)


class OutOfBounds(ValueError):
    """A number of column `column`, row `row`, that is not finite inside `bound`."""

    def __init__(self, column: str, row: int, value: float, bound: Bound) -> None:
        super().__init__(f"{column} row {row} is {value!r}: must be {bound.rule}")
        self.column, self.row, self.value, self.bound = column, row, value, bound


def first_outside(values: np.ndarray, bound: Bound) -> int | None:
    """The index of the first number of float64 `values` (flattened) outside `bound`
    (NaN is), None when all are inside."""
    if values.size == 0:
        return None
    # two reductions: NaN propagates through both and fails the comparison
    if (
        np.minimum.reduce(values, axis=None) >= bound.low
        and np.maximum.reduce(values, axis=None) <= bound.high
    ):
        return None
    flat = values.reshape(-1)
    return int(np.argmin((flat >= bound.low) & (flat <= bound.high)))


class SampleBounds:
    """The bounds of sample rows [t, each axis, temperature when carried], by column, with
    the columns' names for the error (`OutOfBounds`, at the first column, in order, with a
    number outside, and its first such row)."""

    def __init__(self, time: str, axes: Sequence[str], temperature: str | None = None) -> None:
        columns = [(time, SECONDS), *((a, READING) for a in axes)]
        if temperature is not None:
            columns.append((temperature, CELSIUS))
        self.names = tuple(name for name, _ in columns)
        self.bounds = tuple(bound for _, bound in columns)
        self.width = len(columns)
        # every column inside the widest bound is the common case's first test; the columns
        # with a narrower one are then tested on their own
        self._widest = Bound(min(b.low for b in self.bounds), max(b.high for b in self.bounds))
        self._narrower = tuple((k, b) for k, b in enumerate(self.bounds) if b != self._widest)
        # the small frames' test reads these per call: plain floats, and the columns with a
        # narrower bound as (start, low, high) slices of a row-after-row sequence
        self._low, self._high = self._widest.low, self._widest.high
        self._narrow_slices = tuple((k, b.low, b.high) for k, b in self._narrower)

    def check_rows(self, rows: np.ndarray) -> None:
        """OutOfBounds unless every number of float64 `rows` (n, width) is inside its
        column's bound."""
        if rows.size == 0:
            return
        # two reductions (NaN propagates through both and fails the comparison), inline:
        # this runs on every frame of the numpy path
        if np.minimum.reduce(rows, axis=None) >= self._low and (
            np.maximum.reduce(rows, axis=None) <= self._high
        ):
            for k, low, high in self._narrow_slices:
                column = rows[:, k]
                if not (np.minimum.reduce(column) >= low and np.maximum.reduce(column) <= high):
                    break
            else:
                return
        self.check_columns([rows[:, k] for k in range(self.width)])

    def check_values(self, values: Sequence[float]) -> None:
        """`check_rows` for rows given as Python floats, row after row."""
        if (
            values
            and math.isfinite(sum(values))  # NaN and ±inf propagate (min/max skip NaN)
            and min(values) >= self._low
            and max(values) <= self._high
        ):
            width = self.width
            for k, low, high in self._narrow_slices:
                column = values[k::width]
                if min(column) < low or max(column) > high:
                    break
            else:
                return
        self.check_rows(np.asarray(values, dtype=np.float64).reshape(-1, self.width))

    def check_columns(self, columns: Sequence[np.ndarray]) -> None:
        """OutOfBounds unless every number of each float64 column (in the order of the
        names; None: a column not given) is inside its bound."""
        given = [c.reshape(-1) for c in columns if c is not None]
        # the common case: all inside the widest bound at once (one pass), then the columns
        # with a narrower one
        if not given or (
            first_outside(np.concatenate(given), self._widest) is None
            and all(
                first_outside(columns[k], b) is None
                for k, b in self._narrower
                if k < len(columns) and columns[k] is not None
            )
        ):
            return
        for name, bound, column in zip(self.names, self.bounds, columns, strict=False):
            if column is None:
                continue
            row = first_outside(column, bound)
            if row is not None:
                raise OutOfBounds(name, row, float(column.reshape(-1)[row]), bound)
