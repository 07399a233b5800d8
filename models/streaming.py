"""Per-stream compensation (docs/method.md §8).

A `StreamCompensator` holds one device stream's state: the time of the last sample, the
turn-on anchor window, and, when the stream is denoised, a bounded buffer of raw samples.
A frame goes in as one array of rows (`push_rows`: [t, each axis (mg), temperature when the
stream carries it]) or as named columns (`push`, which makes the rows); whatever is ready
comes out. A stream carries temperature when the model uses it, or when it says so
(`temperature=True`: a model switch may then go either way). Denoise modes:

- ``off``: every sample is answered at once; the output equals `DriftModel.compensate` on
  the same samples, bit for bit, however the stream is cut into frames.
- ``causal``: each frame is denoised with the last `window` raw samples before it and the
  newest samples are emitted: no delay, but edge effects at the window's end.
- ``lag``: sample k is emitted once sample k + G has arrived (G = `lag`, at least 694, the
  support of a level-6 sym6 atom), denoised in a window with G samples of context on each
  side: near-offline quality for a delay of G samples. The output of one `push` equals the
  offline denoise of exactly that window (`last_window` tells which it was).

The thresholds are the ones frozen in the model at training, so windows are comparable.
Memory per stream is bounded: at most `lag` + one frame (lag), `window` (causal), plus the
anchor window's samples.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from itertools import repeat
from operator import sub as _sub

import numpy as np

from models.drift import DriftModel
from models.fast_predictor import SMALL_CALL

DENOISE_MODES = ("off", "causal", "lag")
_FLOAT64 = np.dtype(np.float64)  # (an identity test: cheaper than comparing dtypes)
MIN_LAG = 694  # (2**6 - 1) * (12 - 1) + 1: support of a level-6 sym6 atom


@dataclass(frozen=True)
class StreamOutput:
    """Compensated samples ready to send: rows [t, each axis (mg)(, each axis's σ (mg))]
    in the stream's axis order, with the columns by name."""

    rows: np.ndarray
    axis_names: tuple[str, ...]

    @property
    def t_s(self) -> np.ndarray:
        return self.rows[:, 0]

    @property
    def axes(self) -> dict[str, np.ndarray]:
        return {a: self.rows[:, k] for k, a in enumerate(self.axis_names, 1)}

    @property
    def uncertainty(self) -> dict[str, np.ndarray] | None:
        """Each axis's 1-σ (mg), when the stream asks for it (None otherwise)."""
        n = len(self.axis_names)
        if self.rows.shape[1] < 1 + 2 * n:
            return None
        return {a: self.rows[:, 1 + n + k] for k, a in enumerate(self.axis_names)}

    @property
    def n_samples(self) -> int:
        return int(self.rows.shape[0])


@dataclass
class _Block:
    """Raw samples of one stream: times, values per axis (mg), temperature or None."""

    t: np.ndarray
    x: dict[str, np.ndarray]
    temp: np.ndarray | None

    def __len__(self) -> int:
        return len(self.t)

    def slice(self, start: int | None, stop: int | None) -> _Block:
        return _Block(
            self.t[start:stop],
            {a: v[start:stop] for a, v in self.x.items()},
            None if self.temp is None else self.temp[start:stop],
        )

    def copy(self) -> _Block:
        return _Block(
            self.t.copy(),
            {a: v.copy() for a, v in self.x.items()},
            None if self.temp is None else self.temp.copy(),
        )

    @staticmethod
    def join(first: _Block, second: _Block) -> _Block:
        return _Block(
            np.concatenate([first.t, second.t]),
            {a: np.concatenate([first.x[a], second.x[a]]) for a in first.x},
            None if first.temp is None else np.concatenate([first.temp, second.temp]),
        )


class StreamCompensator:
    """Compensate one device's stream frame by frame.

    model: a fitted DriftModel. axes: the stream's axes (default: the model's).
    denoise: "off" | "causal" | "lag". anchor_s: the stream's first `anchor_s` seconds are
    static at the training input and give the device's own turn-on offset (§7).
    lag: G for "lag" (≥ 694). window: raw samples of history for "causal" (≥ 12).
    temperature: whether every frame carries temperature (the rows' last column); None: as
    the model needs. A model that uses temperature needs a stream that carries it.
    uncertainty: each answer's rows also carry each axis's 1-σ (`DriftModel.uncertainty`,
    the stream's first sample starting its anchor window), after the compensated axes; the
    model needs an error model.
    """

    def __init__(
        self,
        model: DriftModel,
        axes: Sequence[str] | None = None,
        denoise: str = "off",
        anchor_s: float | None = None,
        lag: int = MIN_LAG,
        window: int = 1024,
        temperature: bool | None = None,
        uncertainty: bool = False,
    ) -> None:
        if denoise not in DENOISE_MODES:
            raise ValueError(f"denoise must be one of {list(DENOISE_MODES)}, got {denoise!r}")
        if anchor_s is not None and not (np.isfinite(anchor_s) and anchor_s > 0):
            raise ValueError(f"anchor_s must be a positive number of seconds, got {anchor_s!r}")
        if denoise == "lag" and int(lag) < MIN_LAG:
            raise ValueError(f"lag must be at least {MIN_LAG} samples, got {lag}")
        if denoise == "causal" and int(window) < 12:
            raise ValueError(f"window must be at least 12 samples, got {window}")
        self.axes = list(model.axes_ if axes is None else axes)
        _check_axes(model, self.axes)
        self._axis_names = tuple(self.axes)
        self.denoise = denoise
        self.anchor_s = anchor_s
        self.lag = int(lag)
        self.window = int(window)
        self.lag_samples = self.lag if denoise == "lag" else 0
        #: whether the rows carry temperature (their last column)
        self.temperature = bool(model.has_temperature_ if temperature is None else temperature)
        #: whether the answers' rows carry σ per axis after the compensated axes
        self.uncertainty = bool(uncertainty)
        self._use_model(model)
        self.n_columns = 1 + len(self.axes) + (1 if self.temperature else 0)
        #: columns of an answer's rows: t, each axis, each axis's σ when asked for
        self._out_columns = 1 + len(self.axes) * (2 if self.uncertainty else 1)
        self._last_t = -np.inf
        self._t0: float | None = None
        # Anchor: raw window samples, kept so a model switch can re-derive the offset.
        self._anchor_parts: list[_Block] = []
        self._anchor_done = anchor_s is None
        self._own_offset: dict[str, float] = {}
        self._refresh_small()
        empty = self._empty_block()
        self._pending = empty  # lag: received, not yet emitted
        self._context = empty  # lag: the last G emitted raw samples; causal: history
        self.last_window: tuple[np.ndarray, dict[str, np.ndarray]] | None = None

    # ------------------------------------------------------------ public

    def set_model(self, model: DriftModel) -> None:
        """Use `model` from the next frame on (the stream's axes must be in it, and its
        temperature when it uses it)."""
        _check_axes(model, self.axes)
        self._use_model(model)
        if self._anchor_done and self.anchor_s is not None:
            self._own_offset = self._offsets_from(_concat(self._anchor_parts))
        self._refresh_small()

    def push_rows(self, rows: np.ndarray) -> np.ndarray:
        """Take one frame as float64 rows [t, each axis (mg) in the stream's order,
        temperature (°C) when the stream carries it]; return rows [t, each compensated axis,
        each axis's σ when the stream asks for it] of the samples ready now. The one entry
        point of a frame: `push` and the service come through here."""
        if type(rows) is not np.ndarray or (rows.dtype is not _FLOAT64 and rows.dtype != _FLOAT64):
            rows = np.asarray(rows, dtype=np.float64)
        if rows.ndim != 2 or rows.shape[1] != self.n_columns:
            raise ValueError(
                f"a frame's rows have {self.n_columns} columns "
                f"[t_s, {', '.join(self.axes)}{', temperature_c' if self.temperature else ''}], "
                f"got shape {rows.shape}"
            )
        n = rows.shape[0]
        if n == 0:
            return self._no_rows()
        first, last = self._check(rows)
        if self._t0 is None:
            self._t0 = first
            if self.uncertainty:  # σ's plain-Python path counts from the first sample
                self._refresh_small()
        self._last_t = last
        t = rows[:, 0]
        temp = rows[:, -1] if self.temperature else None
        if self.denoise == "off":
            steady = self._steady
            if steady is not None:  # past the anchor window: one offset per axis
                if self.uncertainty:  # room for the σ columns from the start
                    out = np.empty((n, self._out_columns))
                    out[:, 0] = t
                    for k, (shape, _, offset) in enumerate(steady, 1):
                        column = np.subtract(rows[:, k], shape(t, temp), out=out[:, k])
                        column -= offset
                    self._fill_sigma(out, temp)
                    return out
                out = (rows[:, : 1 + len(self.axes)] if self.temperature else rows).copy()
                for k, (shape, _, offset) in enumerate(steady, 1):
                    column = out[:, k]
                    column -= shape(t, temp)
                    column -= offset
                return out
            if not self._anchor_done:
                self._update_anchor(self._block(rows, t, temp))
            signal = rows[:, : 1 + len(self.axes)] if self.temperature else rows
            return self._compensate(t, signal.copy(), temp)
        block = self._block(rows, t, temp)
        self._update_anchor(block)
        if self.denoise == "causal":
            return self._push_causal(block)
        return self._push_lag(block)

    def push_values(self, values: Sequence[float]) -> list[float] | None:
        """`push_rows` for a small frame (at most SMALL_CALL rows) given as Python floats,
        row after row, in plain Python, where numpy's per-call cost would be most of the
        work (frames of ten samples): the same checks, the same offset rule and the same
        bits. The rows of the answer come back flattened the same way; None, with nothing
        changed, when the frame needs push_rows: a denoised stream, an anchor window still
        open, a shape (or, asked for, a σ: `StreamSigma`) with no
        plain-Python path, a frame that fails a check (push_rows says which)."""
        small = self._small
        width = self.n_columns
        times = values[::width]
        if small is None or not 0 < len(times) <= SMALL_CALL or len(values) % width:
            return None
        if not self._small_ok(values, times):
            return None
        stride = self._out_columns
        out = [0.0] * (len(times) * stride)
        out[::stride] = times
        for columns, put_sigma in self._small_sigmas:
            put_sigma(times, out, columns, stride)
        for k, (_, shape, offset) in enumerate(small, 1):
            drift = shape(times)
            if drift is None:
                return None
            # x − ĝ_rel(t) − offset, elementwise, as _compensate does it in numpy (map: no
            # Python frame per sample)
            out[k::stride] = map(_sub, map(_sub, values[k::width], drift), repeat(offset))
        if self._t0 is None:
            self._t0 = times[0]
        self._last_t = times[-1]
        return out

    def push(self, t_s, values: Mapping[str, np.ndarray], temperature_c=None) -> StreamOutput:
        """`push_rows` for a frame given as times, values per axis (mg) and temperature."""
        t = np.asarray(t_s, dtype=np.float64)
        if t.ndim != 1:
            raise ValueError("t_s must be a 1-D sequence")
        if not values.keys() <= set(self.axes):
            extra = sorted(set(values) - set(self.axes))
            raise ValueError(f"axis {extra[0]!r} is not one of this stream's axes {self.axes}")
        rows = np.empty((len(t), self.n_columns))
        rows[:, 0] = t
        for k, axis in enumerate(self.axes, 1):
            if axis not in values:
                raise ValueError(f"the frame has no values for axis {axis!r}")
            v = np.asarray(values[axis], dtype=np.float64)
            if v.ndim != 1 or len(v) != len(t):
                raise ValueError(f"axis {axis!r} has {v.size} values for {len(t)} timestamps")
            rows[:, k] = v
        if self.temperature:
            if temperature_c is None:
                raise ValueError("this stream carries temperature: every frame needs temperature_c")
            temp = np.asarray(temperature_c, dtype=np.float64)
            if temp.ndim != 1 or len(temp) != len(t):
                raise ValueError(f"temperature_c has {temp.size} values for {len(t)} timestamps")
            rows[:, -1] = temp
        return StreamOutput(self.push_rows(rows), self._axis_names)

    def flush(self) -> StreamOutput:
        """Everything still held back (lag mode: denoised with what has arrived)."""
        if self.denoise != "lag" or len(self._pending) == 0:
            return StreamOutput(self._no_rows(), self._axis_names)
        window = _Block.join(self._context, self._pending)
        emit = self._pending
        denoised = self._denoise(window, start=len(self._context), stop=len(window))
        self._context = window.slice(-self.lag, None)
        self._pending = self._empty_block()
        return StreamOutput(self._compensate_block(emit, denoised), self._axis_names)

    @property
    def held_samples(self) -> int:
        """Samples received but not answered yet."""
        return len(self._pending)

    # ----------------------------------------------------------- helpers

    def _use_model(self, model: DriftModel) -> None:
        if model.has_temperature_ and not self.temperature:
            raise ValueError("the model uses temperature, and this stream's frames carry none")
        if self.uncertainty and not model.has_error_model_:
            raise ValueError(
                "the model has no error model (trained before versions had one), and this "
                "stream asks for the uncertainty"
            )
        self.model = model
        # resolved once per model: a frame calls them directly (a validated frame's times
        # are finite and increasing)
        self._shapes = {a: model.shape_function(a, increasing=True) for a in self.axes}
        self._sigmas: tuple | None = None  # (uncertainty: resolved at the first sample)

    def _refresh_small(self) -> None:
        """A frame's work once the anchor window is behind (or there is none), per axis:
        (its shape, its shape for Python floats or None, the offset of every sample from
        now on: the one offset rule, DriftModel.sample_offsets, for a sample after the
        window). `_steady` is None while a frame needs more (a denoised stream, an anchor
        window not complete yet); `_small`, for push_values, also when an axis's shape (or,
        asked for, its σ) has no plain-Python path: temperature, or σ before the stream's
        first sample."""
        self._steady = self._small = None
        self._small_sigmas: tuple = ()
        if self.denoise != "off" or not self._anchor_done:
            return
        after = None if self.anchor_s is None else np.zeros(1, dtype=bool)  # past the window
        steady = []
        for axis in self.axes:
            offset = self.model.sample_offsets(axis, after, self._own_offset.get(axis))
            shape_list = self.model.shape_list_function(axis)
            steady.append(
                (self._shapes[axis], shape_list, float(np.asarray(offset).reshape(-1)[0]))
            )
        self._steady = tuple(steady)
        sigmas = ()
        plain = True  # σ, when asked for, has a plain-Python path
        if self.uncertainty:
            plain = self._t0 is not None  # before the first sample: push_rows
            if plain:
                tables, per_sample = self._sigma_paths()
                plain = not per_sample
                sigmas = tuple((listed, table.put) for table, _, listed in tables)
        self._small_sigmas = sigmas
        if all(shape_list is not None for _, shape_list, _ in steady) and plain:
            self._small = self._steady

    def _small_ok(self, values: Sequence[float], times: Sequence[float]) -> bool:
        """Whether a small frame's values are all finite and its times increase from the
        last frame's on: the times in order (NaN fails every comparison) up to a finite
        last one, and a finite sum (NaN and ±inf propagate)."""
        return (
            _increasing(times, self._last_t)
            and math.isfinite(times[-1])
            and math.isfinite(sum(values))
        )

    def _block(self, rows: np.ndarray, t: np.ndarray, temp: np.ndarray | None) -> _Block:
        """A frame's rows as a block of columns (views)."""
        return _Block(t, {a: rows[:, k] for k, a in enumerate(self.axes, 1)}, temp)

    def _no_rows(self) -> np.ndarray:
        """The answer with nothing ready: rows [t, each axis(, each σ)] of no sample."""
        return np.empty((0, self._out_columns))

    def _empty_block(self) -> _Block:
        empty = np.empty(0, dtype=np.float64)
        temp = empty if self.temperature else None
        return _Block(empty, {a: empty for a in self.axes}, temp)

    def _check(self, rows: np.ndarray) -> tuple[float, float]:
        """(first time, last time) of a frame; ValueError unless every value is finite and
        the times increase strictly, within the frame and from the last frame on."""
        # The common case in two passes: times that increase from the last one with a
        # finite end are all finite (NaN fails every comparison), and a finite sum proves
        # every value finite (NaN and ±inf propagate). A few rows are read as Python
        # floats, where numpy's per-call cost would dominate (frames of ten samples).
        if rows.shape[0] <= SMALL_CALL:
            values = rows.ravel().tolist()  # row after row
            times = values[:: self.n_columns]
            if self._small_ok(values, times):
                return times[0], times[-1]
            increasing = _increasing(times, self._last_t) and math.isfinite(times[-1])
        else:
            t = rows[:, 0]
            first, last = t.item(0), t.item(-1)
            increasing = (
                first > self._last_t
                and math.isfinite(last)
                and bool(np.greater(t[1:], t[:-1]).all())
            )
            if increasing and math.isfinite(np.add.reduce(rows, axis=None)):
                return first, last
        # then each check in its order, for its error
        if not increasing:
            if not np.isfinite(rows[:, 0]).all():
                raise ValueError("t_s contains NaN or infinite values")
            raise ValueError("t_s must be strictly increasing, within and across frames")
        for k, axis in enumerate(self.axes, 1):
            if not np.isfinite(rows[:, k]).all():
                raise ValueError(f"axis {axis!r} contains NaN or infinite values")
        if self.temperature and not np.isfinite(rows[:, -1]).all():
            raise ValueError("temperature_c contains NaN or infinite values")
        return float(rows[0, 0]), float(rows[-1, 0])  # finite values whose sum overflowed

    def _update_anchor(self, block: _Block) -> None:
        if self._anchor_done:
            return
        inside = (block.t - self._t0) < self.anchor_s
        self._anchor_parts.append(block.slice(None, int(inside.sum())).copy())
        if not inside.all():  # a sample past the window arrived: the window is complete
            self._anchor_done = True
            self._own_offset = self._offsets_from(_concat(self._anchor_parts))
            self._refresh_small()

    def _offsets_from(self, window: _Block) -> dict[str, float]:
        """The device's own offset of each anchored axis, from its anchor window."""
        model = self.model
        return {
            axis: model.device_offset(
                axis, window.x[axis], self._shapes[axis](window.t, window.temp)
            )
            for axis in self.axes
            if model.anchored_[axis]
        }

    def _compensate(self, t: np.ndarray, out: np.ndarray, temp: np.ndarray | None) -> np.ndarray:
        """Rows [t, signal of each axis] (`out`, a fresh array) made, in place, rows [t,
        signal − ĝ_rel(t) − offset]: the formula of DriftModel.compensate, elementwise, so
        frames and batch agree exactly."""
        inside = None if self.anchor_s is None else (t - self._t0) < self.anchor_s
        sample_offsets, own = self.model.sample_offsets, self._own_offset
        for k, axis in enumerate(self.axes, 1):
            column = out[:, k]
            column -= self._shapes[axis](t, temp)
            column -= sample_offsets(axis, inside, own.get(axis))
        return self._with_sigma(out, temp) if self.uncertainty else out

    def _with_sigma(self, out: np.ndarray, temp: np.ndarray | None) -> np.ndarray:
        """Rows [t, compensated axes…] with each axis's σ appended (mg)."""
        wide = np.empty((out.shape[0], self._out_columns))
        wide[:, : out.shape[1]] = out
        self._fill_sigma(wide, temp)
        return wide

    def _fill_sigma(self, wide: np.ndarray, temp: np.ndarray | None) -> None:
        """Write each axis's σ (mg) into the last columns of rows [t, axes…, σ…]."""
        t = wide[:, 0]
        tables, per_sample = self._sigma_paths()
        for table, columns, _ in tables:
            wide[:, columns] = table.at(t)
        for k, sigma in per_sample:
            sigma(t, temp, out=wide[:, k])

    def _sigma_paths(self) -> tuple[tuple, tuple]:
        """How the answers' σ columns are written, resolved once the stream's first sample
        is known: (the tables, each (one `StreamSigma` for its axes
        (`DriftModel.uncertainty_tables`), their σ columns as an index of the rows (one
        axis's column, a slice when they are consecutive), and as a list (`put`'s))),
        and, for an axis whose model reads temperature, (its σ column, its σ per sample,
        `DriftModel.uncertainty_function`)."""
        if self._sigmas is None:
            model, anchor_s, first = self.model, self.anchor_s, self._t0
            start = 1 + len(self.axes)
            tables, covered = [], set()
            for ks, table in model.uncertainty_tables(self.axes, anchor_s, first):
                listed = [start + k for k in ks]
                if len(ks) == 1:  # one axis: its column (its table is a plain array)
                    columns = listed[0]
                elif ks == list(range(ks[0], ks[-1] + 1)):
                    columns = slice(listed[0], listed[-1] + 1)
                else:
                    columns = listed
                tables.append((table, columns, listed))
                covered.update(ks)
            per_sample = tuple(
                (start + k, model.uncertainty_function(axis, anchor_s, first))
                for k, axis in enumerate(self.axes)
                if k not in covered
            )
            self._sigmas = (tuple(tables), per_sample)
        return self._sigmas

    def _compensate_block(self, block: _Block, denoised: Mapping[str, np.ndarray]) -> np.ndarray:
        out = np.column_stack([block.t] + [denoised[a] for a in self.axes])
        return self._compensate(block.t, out, block.temp)

    def _denoise(self, window: _Block, start: int, stop: int) -> dict[str, np.ndarray]:
        denoised = {a: self.model.denoise_window(a, window.x[a]) for a in self.axes}
        self.last_window = (window.t, window.x)
        return {a: v[start:stop] for a, v in denoised.items()}

    def _push_causal(self, block: _Block) -> np.ndarray:
        keep = min(max(self.window - len(block), 0), len(self._context))
        history = self._context.slice(len(self._context) - keep, None)
        window = _Block.join(history, block)
        denoised = self._denoise(window, start=len(window) - len(block), stop=len(window))
        self._context = window.slice(-self.window, None)
        return self._compensate_block(block, denoised)

    def _push_lag(self, block: _Block) -> np.ndarray:
        self._pending = _Block.join(self._pending, block)
        ready = len(self._pending) - self.lag
        if ready <= 0:
            return self._no_rows()
        window = _Block.join(self._context, self._pending)
        start = len(self._context)
        emit = self._pending.slice(None, ready)
        denoised = self._denoise(window, start=start, stop=start + ready)
        self._context = _Block.join(self._context, emit).slice(-self.lag, None)
        self._pending = self._pending.slice(ready, None)
        return self._compensate_block(emit, denoised)


def _check_axes(model: DriftModel, axes: Sequence[str]) -> None:
    if not axes:
        raise ValueError("a stream needs at least one axis")
    missing = [a for a in axes if a not in model.axes_]
    if missing:
        raise ValueError(f"the model has no axis {missing[0]!r}; it has {model.axes_}")
    if len(set(axes)) != len(axes):
        raise ValueError(f"axes must be distinct, got {list(axes)}")


def _increasing(t: Sequence[float], last: float) -> bool:
    """True when last < t[0] < t[1] < … (False for any NaN)."""
    prev = last
    for v in t:
        if not v > prev:
            return False
        prev = v
    return True


def _concat(blocks: list[_Block]) -> _Block:
    out = blocks[0]
    for block in blocks[1:]:
        out = _Block.join(out, block)
    return out
