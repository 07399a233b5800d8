"""Per-stream compensation (ALGORITHM.md §8).

A `StreamCompensator` holds one device stream's state: the time of the last sample, the
turn-on anchor window, and, when the stream is denoised, a bounded buffer of raw samples.
Frames go in with `push`; whatever is ready comes out. Denoise modes:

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

import numpy as np

from models.drift import DriftModel

DENOISE_MODES = ("off", "causal", "lag")
MIN_LAG = 694  # (2**6 - 1) * (12 - 1) + 1: support of a level-6 sym6 atom
#: push_list computes frames of at most this many samples in plain Python (mode "off").
SMALL_FRAME = 16


@dataclass(frozen=True)
class StreamOutput:
    """Compensated samples ready to send: times and, per axis, values in mg."""

    t_s: np.ndarray
    axes: dict[str, np.ndarray]

    @property
    def n_samples(self) -> int:
        return int(len(self.t_s))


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
    """

    def __init__(
        self,
        model: DriftModel,
        axes: Sequence[str] | None = None,
        denoise: str = "off",
        anchor_s: float | None = None,
        lag: int = MIN_LAG,
        window: int = 1024,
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
        self._axis_set = frozenset(self.axes)
        self.model = model
        self.denoise = denoise
        self.anchor_s = anchor_s
        self.lag = int(lag)
        self.window = int(window)
        self.lag_samples = self.lag if denoise == "lag" else 0
        self._last_t = -np.inf
        self._t0: float | None = None
        # Anchor: raw window samples, kept so a model switch can re-derive the offset.
        self._anchor_parts: list[_Block] = []
        self._anchor_done = anchor_s is None
        self._own_offset: dict[str, float] = {}
        empty = self._empty_block()
        self._pending = empty  # lag: received, not yet emitted
        self._context = empty  # lag: the last G emitted raw samples; causal: history
        self.last_window: tuple[np.ndarray, dict[str, np.ndarray]] | None = None

    # ------------------------------------------------------------ public

    def set_model(self, model: DriftModel) -> None:
        """Use `model` from the next frame on (the stream's axes must be in it)."""
        _check_axes(model, self.axes)
        if model.has_temperature_ and not self.model.has_temperature_:
            raise ValueError("the new model needs temperature, which this stream does not send")
        self.model = model
        if self._anchor_done and self.anchor_s is not None:
            self._own_offset = self._offsets_from(_concat(self._anchor_parts))

    def push(self, t_s, values: Mapping[str, np.ndarray], temperature_c=None) -> StreamOutput:
        """Take one frame of raw samples (mg); return the compensated samples ready now."""
        block = self._validate(t_s, values, temperature_c)
        if len(block) == 0:
            return self._output(self._empty_block(), {})
        if self._t0 is None:
            self._t0 = float(block.t[0])
        self._last_t = float(block.t[-1])
        self._update_anchor(block)
        if self.denoise == "off":
            return self._compensate(block, block.x)
        if self.denoise == "causal":
            return self._push_causal(block)
        return self._push_lag(block)

    def push_list(
        self,
        t_s: Sequence[float],
        values: Mapping[str, Sequence[float]],
        temperature_c: Sequence[float] | None = None,
    ) -> tuple[list[float], dict[str, list[float]]]:
        """`push` for a frame given as Python floats (a binary frame unpacked with
        struct); returns (times, values per axis) as lists. The same checks and the same
        numbers, bit for bit. A small frame in mode "off" is compensated in plain Python,
        where numpy's per-call cost would dominate (frames of ten samples at 100 Hz);
        anything else goes through `push`."""
        if self.denoise == "off" and len(t_s) <= SMALL_FRAME and temperature_c is None:
            done = self._push_small(t_s, values)
            if done is not None:
                return done
        out = self.push(
            np.array(t_s, dtype=np.float64),
            {a: np.array(v, dtype=np.float64) for a, v in values.items()},
            None if temperature_c is None else np.array(temperature_c, dtype=np.float64),
        )
        return out.t_s.tolist(), {a: v.tolist() for a, v in out.axes.items()}

    def push_rows(self, rows: np.ndarray) -> np.ndarray | None:
        """`push` for a frame given as one float64 array of rows [t, values (mg) of each
        axis in the stream's order] (a binary frame, viewed in place), in mode "off"
        without temperature; returns rows [t, compensated values…]. The same checks and
        numbers as `push`, bit for bit, in a third of its numpy calls (frames of a few
        hundred samples). None, with the state untouched, when the frame needs `push`:
        another mode, the anchor window still open, or a failed check (then `push`
        raises the error)."""
        model = self.model
        if self.denoise != "off" or model.has_temperature_ or not self._anchor_done:
            return None
        if rows.ndim != 2 or rows.shape[1] != 1 + len(self.axes) or not rows.shape[0]:
            return None
        t = rows[:, 0]
        if not (_increasing_from(t, self._last_t) and math.isfinite(t[-1])):
            return None
        # a finite sum proves every value finite; otherwise push checks them one by one
        if not math.isfinite(np.add.reduce(rows[:, 1:], axis=None)):
            return None
        t0 = float(t[0]) if self._t0 is None else self._t0
        # the formula of _compensate, column by column: (x − ĝ_rel) − offset
        inside = None if self.anchor_s is None else (t - t0) < self.anchor_s
        out = np.empty_like(rows)
        out[:, 0] = t
        for k, axis in enumerate(self.axes, 1):
            shape = model.drift_shape(axis, t, increasing=True)  # t was checked above
            column = out[:, k]
            np.subtract(rows[:, k], shape, out=column)
            column -= self._offsets(axis, inside)
        self._t0 = t0
        self._last_t = float(t[-1])
        return out

    def _push_small(
        self, t: Sequence[float], values: Mapping[str, Sequence[float]]
    ) -> tuple[list[float], dict[str, list[float]]] | None:
        """The plain-Python "off" path of push_list; None (state untouched) whenever a
        check fails or a value needs the array path, which then raises or computes."""
        model = self.model
        if model.has_temperature_ or not self._anchor_done or values.keys() != self._axis_set:
            return None
        t = list(t)
        n = len(t)
        if n == 0:
            return None
        if not (_increasing_list(t, self._last_t) and math.isfinite(t[-1])):
            return None
        t0 = t[0] if self._t0 is None else self._t0
        anchor_s = self.anchor_s
        out = {}
        for axis in self.axes:
            x = values[axis]
            if len(x) != n or not math.isfinite(sum(x)):
                return None
            shape = model.drift_shape_list(axis, t)
            if shape is None:
                return None
            mean_offset = model.anchor_offset_mg_[axis]
            own = self._own_offset.get(axis) if anchor_s is not None else None
            if own is None:
                out[axis] = [(xi - si) - mean_offset for xi, si in zip(x, shape, strict=True)]
            else:  # the formula of _compensate: the mean offset inside the anchor window
                out[axis] = [
                    (xi - si) - (mean_offset if (ti - t0) < anchor_s else own)
                    for xi, si, ti in zip(x, shape, t, strict=True)
                ]
        self._t0 = t0
        self._last_t = t[-1]
        return t, out

    def flush(self) -> StreamOutput:
        """Everything still held back (lag mode: denoised with what has arrived)."""
        if self.denoise != "lag" or len(self._pending) == 0:
            return self._output(self._empty_block(), {})
        window = _Block.join(self._context, self._pending)
        emit = self._pending
        denoised = self._denoise(window, start=len(self._context), stop=len(window))
        self._context = window.slice(-self.lag, None)
        self._pending = self._empty_block()
        return self._compensate(emit, denoised)

    @property
    def held_samples(self) -> int:
        """Samples received but not answered yet."""
        return len(self._pending)

    # ----------------------------------------------------------- helpers

    def _empty_block(self) -> _Block:
        empty = np.empty(0, dtype=np.float64)
        temp = empty if self.model.has_temperature_ else None
        return _Block(empty, {a: empty for a in self.axes}, temp)

    def _validate(self, t_s, values, temperature_c) -> _Block:
        t = np.asarray(t_s, dtype=np.float64)
        if t.ndim != 1:
            raise ValueError("t_s must be a 1-D sequence")
        # Fast path (the common case): t[0] > last and strictly increasing, with finite
        # ends, implies every time is finite (NaN fails every comparison). Otherwise the
        # checks below run in their order, for the same error as before.
        n = len(t)
        if not (n == 0 or (_increasing_from(t, self._last_t) and math.isfinite(t[-1]))):
            if not np.all(np.isfinite(t)):
                raise ValueError("t_s contains NaN or infinite values")
            if n and (t[0] <= self._last_t or np.any(np.diff(t) <= 0)):
                raise ValueError("t_s must be strictly increasing, within and across frames")
        if not values.keys() <= self._axis_set:
            extra = sorted(set(values) - self._axis_set)
            raise ValueError(f"axis {extra[0]!r} is not one of this stream's axes {self.axes}")
        x = {}
        for axis in self.axes:
            if axis not in values:
                raise ValueError(f"the frame has no values for axis {axis!r}")
            v = np.asarray(values[axis], dtype=np.float64)
            if v.ndim != 1 or len(v) != len(t):
                raise ValueError(f"axis {axis!r} has {v.size} values for {len(t)} timestamps")
            if not _all_finite(v):
                raise ValueError(f"axis {axis!r} contains NaN or infinite values")
            x[axis] = v
        temp = None
        if self.model.has_temperature_:
            if temperature_c is None:
                raise ValueError("this model uses temperature: every frame needs temperature_c")
            temp = np.asarray(temperature_c, dtype=np.float64)
            if temp.ndim != 1 or len(temp) != len(t):
                raise ValueError(f"temperature_c has {temp.size} values for {len(t)} timestamps")
            if not _all_finite(temp):
                raise ValueError("temperature_c contains NaN or infinite values")
        return _Block(t, x, temp)

    def _update_anchor(self, block: _Block) -> None:
        if self._anchor_done:
            return
        inside = (block.t - self._t0) < self.anchor_s
        self._anchor_parts.append(block.slice(None, int(inside.sum())))
        if not inside.all():  # a sample past the window arrived: the window is complete
            self._anchor_done = True
            self._own_offset = self._offsets_from(_concat(self._anchor_parts))

    def _offsets_from(self, window: _Block) -> dict[str, float]:
        """The device's own offset of each anchored axis, from its anchor window."""
        model = self.model
        return {
            axis: model.device_offset(
                axis, window.x[axis], model.drift_shape(axis, window.t, window.temp)
            )
            for axis in self.axes
            if model.anchored_[axis]
        }

    def _compensate(self, block: _Block, signal: Mapping[str, np.ndarray]) -> StreamOutput:
        """signal − ĝ_rel − offset for each sample of `block` (the formula of
        DriftModel.compensate, elementwise, so frames and batch agree exactly)."""
        out = {}
        inside = None if self.anchor_s is None else (block.t - self._t0) < self.anchor_s
        for axis in self.axes:
            shape = self.model.drift_shape(axis, block.t, block.temp)
            out[axis] = signal[axis] - shape - self._offsets(axis, inside)
        return self._output(block, out)

    def _offsets(self, axis: str, inside: np.ndarray | None) -> float | np.ndarray:
        """The offset subtracted from each sample of `axis`: the training runs' mean turn-on
        offset, or, once the anchor window is complete, the device's own outside it
        (`inside`: the samples within the window, None without anchoring)."""
        mean_offset = self.model.anchor_offset_mg_[axis]
        if inside is None or axis not in self._own_offset:
            return mean_offset
        return np.where(inside, mean_offset, self._own_offset[axis])

    def _output(self, block: _Block, axes: dict[str, np.ndarray]) -> StreamOutput:
        if not axes:
            axes = {a: np.empty(0, dtype=np.float64) for a in self.axes}
        return StreamOutput(block.t, axes)

    def _denoise(self, window: _Block, start: int, stop: int) -> dict[str, np.ndarray]:
        denoised = {a: self.model.denoise_window(a, window.x[a]) for a in self.axes}
        self.last_window = (window.t, window.x)
        return {a: v[start:stop] for a, v in denoised.items()}

    def _push_causal(self, block: _Block) -> StreamOutput:
        keep = min(max(self.window - len(block), 0), len(self._context))
        history = self._context.slice(len(self._context) - keep, None)
        window = _Block.join(history, block)
        denoised = self._denoise(window, start=len(window) - len(block), stop=len(window))
        self._context = window.slice(-self.window, None)
        return self._compensate(block, denoised)

    def _push_lag(self, block: _Block) -> StreamOutput:
        self._pending = _Block.join(self._pending, block)
        ready = len(self._pending) - self.lag
        if ready <= 0:
            return self._output(self._empty_block(), {})
        window = _Block.join(self._context, self._pending)
        start = len(self._context)
        emit = self._pending.slice(None, ready)
        denoised = self._denoise(window, start=start, stop=start + ready)
        self._context = _Block.join(self._context, emit).slice(-self.lag, None)
        self._pending = self._pending.slice(ready, None)
        return self._compensate(emit, denoised)


def _check_axes(model: DriftModel, axes: Sequence[str]) -> None:
    if not axes:
        raise ValueError("a stream needs at least one axis")
    missing = [a for a in axes if a not in model.axes_]
    if missing:
        raise ValueError(f"the model has no axis {missing[0]!r}; it has {model.axes_}")
    if len(set(axes)) != len(axes):
        raise ValueError(f"axes must be distinct, got {list(axes)}")


def _increasing_from(t: np.ndarray, last: float) -> bool:
    """True when last < t[0] < t[1] < … (False for any NaN). A few values are compared in
    plain Python, where numpy's per-call cost would dominate (frames of ten samples)."""
    if len(t) <= SMALL_FRAME:
        return _increasing_list(t.tolist(), last)
    return bool(t[0] > last) and bool(np.greater(t[1:], t[:-1]).all())


def _increasing_list(t: Sequence[float], last: float) -> bool:
    """_increasing_from for Python floats."""
    prev = last
    for v in t:
        if not v > prev:
            return False
        prev = v
    return True


def _all_finite(v: np.ndarray) -> bool:
    """True when every value is finite: a finite sum proves it (NaN and ±inf propagate);
    an infinite or NaN sum (possibly an overflow of finite values) is checked exactly."""
    return math.isfinite(np.add.reduce(v, axis=None)) or bool(np.isfinite(v).all())


def _concat(blocks: list[_Block]) -> _Block:
    out = blocks[0]
    for block in blocks[1:]:
        out = _Block.join(out, block)
    return out
