"""What is left after compensation: the error model σ(t[, T]) (docs/method.md §7.1).

An `ErrorModel` predicts, per axis, the standard deviation of the compensated output's
slow error: the error of its mean over `AVERAGING_S` (60 s), what a navigation filter's
bias state, an inclinometer's alarm threshold or a factory's pass/fail sees. It is built
from the leave-one-run-out residuals of the served candidate (each run compensated by the
candidate fitted on the other runs, as serving would compensate it; with a single run,
its blocks):

1. every unit's residual (its raw drift minus the candidate's compensation) is cut into
   consecutive 60 s means, after the anchor window for an anchored candidate; the window's
   own mean is kept apart (inside it the output takes the training runs' mean offset);
2. the means are pooled in bins of log-time, τ = time since power-on (since the start of
   the window, the stream's first sample, for an anchored candidate), at least
   `MIN_PER_BIN` a bin; each bin's σ is the RMS of its means (bias and spread together:
   the error a user meets);
3. beyond the anchor σ is made non-decreasing in τ (pool-adjacent-violators on σ²,
   weighted by counts: a device's own offset only ages); past the last bin σ² grows as a
   random walk, at the rate a least-squares line of σ² against τ gives over the bins
   (never below 0);
4. where the candidate reads temperature, a query beyond the training range adds, in
   quadrature, the shape's slope at that end times the distance past it (the polynomial
   and the GRNN are held at their ends there; the drift is not);
5. σ is scaled by Student's factor, t(0.975; ν)/z(0.975), for ν the independent 60 s
   means the residuals hold (each unit's count shrunk by the lag-one correlation ρ of its
   successive means, n(1 − ρ)/(1 + ρ), at least one a unit: a random walk's are about one
   per power-on, white noise's each its own): a spread estimated from a few power-ons is
   loose, and a new power-on's error is a Student variable about it;
6. σ is never below the white-noise floor of a 60 s mean: the runs' noise level (the BM
   estimate of §4) over √(samples in 60 s).

A sample's σ is that of the whole second of τ it lies in, and a second's that of its
step of τ: whole seconds below 2**STEP_BITS s, then steps that keep τ's first STEP_BITS
bits (HdrHistogram's buckets: 2 s from 256 s, 4 s from 512 s, …, 512 s from 18 h), at
most 1/128 of τ (σ moves over one by that times its slope in log-log: under 1 % unless σ
more than doubles as τ doubles). Each second a body covers is evaluated
once (`at_seconds`), and a stream reads its frames' from a table of the coming minutes, a
column per axis (`StreamSigma`), with the same bits; a frame within one step (most frames,
past the first minutes) takes one value.

Assumptions: the held-out power-ons' errors are representative of a new one's (the same
device, the same kind of runs); the error is stationary in T within the training range
(only τ is binned); the random walk continues past the longest run.

`calibration` scores an error model on a held-out unit: the share of its 60 s means within
±2σ (coverage) and the median σ over their RMS (sharpness); `models.evaluation` does so in
every outer fold, with an error model built from that fold's training runs alone.
"""

from __future__ import annotations

import math
from bisect import bisect_left
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np
from scipy.stats import norm as normal
from scipy.stats import t as student_t

__all__ = [
    "AVERAGING_S",
    "ErrorModel",
    "Residual",
    "STEP_BITS",
    "StreamSigma",
    "block_means",
    "calibration",
    "fit_error_model",
    "step_start",
    "summarise_calibration",
]

#: The slow error is that of a mean over this long.
AVERAGING_S = 60.0
#: Bins of log-time per decade, and the fewest 60 s means a bin holds (sparser ones merge).
BINS_PER_DECADE = 4
MIN_PER_BIN = 6
#: The coverage band, in σ.
BAND = 2.0
#: σ is resolved to steps of τ that keep its first STEP_BITS bits (whole seconds below
#: 2**STEP_BITS s; a step is at most 1/2**(STEP_BITS - 1) of τ).
STEP_BITS = 8


@dataclass
class Residual:
    """One unit's compensated output error: times since power-on, raw drift minus the
    candidate's compensation (mg), temperatures (or None) and the anchor window (or None)."""

    t: np.ndarray
    error: np.ndarray
    window: np.ndarray | None = None


def block_means(
    t: np.ndarray, error: np.ndarray, start: float, averaging_s: float = AVERAGING_S
) -> tuple[np.ndarray, np.ndarray]:
    """(the middle time, the mean error) of each whole block of `averaging_s` from `start`
    on (a unit shorter than one block gives its one mean)."""
    t = np.asarray(t, dtype=np.float64)
    keep = t >= start
    t, error = t[keep], np.asarray(error, dtype=np.float64)[keep]
    if t.size == 0:
        return np.empty(0), np.empty(0)
    span = float(t[-1] - start)
    if span < averaging_s:
        return np.array([float(t.mean())]), np.array([float(error.mean())])
    index = np.floor((t - start) / averaging_s).astype(np.int64)
    whole = int(span // averaging_s)  # blocks that end within the unit
    inside = index < whole
    index, t, error = index[inside], t[inside], error[inside]
    counts = np.bincount(index, minlength=whole)
    sums = np.bincount(index, weights=error, minlength=whole)
    times = np.bincount(index, weights=t, minlength=whole)
    full = counts > 0
    return times[full] / counts[full], sums[full] / counts[full]


@dataclass
class ErrorModel:
    """σ(τ[, T]) of one axis (see the module docstring); `sigma` evaluates it.

    anchored: τ counts from the first sample (a stream's start, the window's) instead of
    power-on; window_s, window_sigma_mg: the anchor window and σ inside it. tau_s,
    sigma_mg: the nodes (bins' τ, σ), σ interpolated in log τ between them; tail_q: the
    random walk's growth of σ² (mg²/s) past the last node. floor_mg: the white-noise floor.
    temperature: {"t_min", "t_max", "slope_low", "slope_high"} (°C, mg/°C) or None.
    """

    anchored: bool
    tau_s: np.ndarray
    sigma_mg: np.ndarray
    tail_q: float
    floor_mg: float
    window_s: float | None = None
    window_sigma_mg: float | None = None
    temperature: dict | None = None
    n_means: int = 0
    averaging_s: float = AVERAGING_S
    scale: float = 1.0
    effective_samples: float = 1.0
    notes: list[str] = field(default_factory=list)

    def sigma(
        self,
        t: np.ndarray,
        temperature: np.ndarray | None = None,
        t0: float | None = None,
        first: float | None = None,
        out: np.ndarray | None = None,
    ) -> np.ndarray:
        """σ (mg) at samples `t` (s since power-on), taken at the whole second of τ each
        sample lies in, and that second's step (`at_seconds`; σ describes 60 s means; the
        seconds a body covers are evaluated once each). `t0`: the first sample of the
        stream or body when it gives an anchor window (an anchored axis then takes the
        device's own offset after it); an anchored axis without one keeps the training
        runs' mean offset throughout, and adds its σ in quadrature, τ counting from `first`
        (the stream's first sample; default `t[0]`). `out`: where to write it (a column of
        an answer's rows), else a new array."""
        t = np.asarray(t, dtype=np.float64)
        if t.size == 0:
            return np.empty(t.shape) if out is None else out
        windowless = self.anchored and t0 is None
        if self.anchored:
            start = t0 if t0 is not None else first if first is not None else t[0]
            seconds = np.floor(t - float(start))
        else:
            seconds = np.floor(t)
        lo, hi = float(seconds.min()), float(seconds.max())
        beyond = self.temperature is not None and temperature is not None
        if hi - lo < max(seconds.size, 64):  # every second of the span, once
            values = self.at_seconds(np.arange(lo, hi + 1.0), windowless)
            index = (seconds - lo).astype(np.intp)
            if out is not None and not beyond:
                return values.take(index, out=out, mode="clip")
            sigma = values.take(index)
        else:  # a few samples spread over a long span
            sigma = self.at_seconds(seconds, windowless)
        if beyond:
            sigma = np.hypot(sigma, self._beyond(np.broadcast_to(temperature, t.shape)))
        if out is None:
            return sigma
        out[...] = sigma
        return out

    def at_seconds(self, seconds: np.ndarray, windowless: bool = False) -> np.ndarray:
        """σ (mg) at whole seconds of τ, each at the first second of its step
        (`step_start`), before any temperature term (elementwise: a second's σ is the same
        in every call). `windowless`: an anchored axis asked without
        its anchor window."""
        sigma = self._of_tau(step_start(seconds))
        if self.anchored:
            window = self.window_sigma_mg or 0.0
            if windowless:
                sigma = np.hypot(sigma, window)
            elif seconds.size and seconds.min() < (self.window_s or 0.0):
                sigma = np.where(seconds < self.window_s, max(window, self.floor_mg), sigma)
        return np.maximum(sigma, self.floor_mg, out=sigma)  # (sigma: a fresh array)

    def _of_tau(self, tau: np.ndarray) -> np.ndarray:
        if self.tau_s.size == 0:
            return np.full(tau.shape, self.floor_mg)
        last, base, q = self._tail
        if not tau.size or tau.min() > last:  # all in the tail (a stream's usual frame)
            return _random_walk(tau, last, base, q)
        past = tau > last
        if not past.any():
            return self._interpolated(tau)
        # each part on its own (elementwise: a sample's σ does not depend on the others)
        out = np.empty(tau.shape)
        before = ~past
        out[before] = self._interpolated(tau[before])
        out[past] = _random_walk(tau[past], last, base, q)
        return out

    def _interpolated(self, tau: np.ndarray) -> np.ndarray:
        """σ up to the last node: interpolated in log τ between the nodes."""
        nodes, sig = self.tau_s, self.sigma_mg
        if nodes.size == 1:
            return np.full(tau.shape, float(sig[0]))
        return np.interp(np.log(np.maximum(tau, nodes[0])), self._log_nodes, sig)

    @cached_property
    def _log_nodes(self) -> np.ndarray:
        return np.log(self.tau_s)

    @property
    def _tail(self) -> tuple[float, float, float]:
        """(the last node's τ, its σ², the random walk's growth of σ²): past the last node
        σ = √(σ² + q (τ − τ_last))."""
        end = float(self.sigma_mg[-1])
        return float(self.tau_s[-1]), end * end, self.tail_q

    def _beyond(self, temp: np.ndarray) -> np.ndarray:
        info = self.temperature
        below = np.maximum(info["t_min"] - temp, 0.0) * abs(info["slope_low"])
        above = np.maximum(temp - info["t_max"], 0.0) * abs(info["slope_high"])
        return below + above

    # -------------------------------------------------------------- artifact

    def to_state(self) -> dict[str, Any]:
        return {
            "kind": "binned-log-time",
            "anchored": self.anchored,
            "tau_s": [float(v) for v in self.tau_s],
            "sigma_mg": [float(v) for v in self.sigma_mg],
            "tail_q": self.tail_q,
            "floor_mg": self.floor_mg,
            "window_s": self.window_s,
            "window_sigma_mg": self.window_sigma_mg,
            "temperature": self.temperature,
            "n_means": self.n_means,
            "averaging_s": self.averaging_s,
            "scale": self.scale,
            "effective_samples": self.effective_samples,
            "notes": list(self.notes),
        }

    @classmethod
    def from_state(cls, state: Mapping[str, Any]) -> ErrorModel:
        if state.get("kind") != "binned-log-time":
            raise ValueError(f"unknown error model {state.get('kind')!r}")
        return cls(
            anchored=bool(state["anchored"]),
            tau_s=np.asarray(state["tau_s"], dtype=np.float64),
            sigma_mg=np.asarray(state["sigma_mg"], dtype=np.float64),
            tail_q=float(state["tail_q"]),
            floor_mg=float(state["floor_mg"]),
            window_s=state.get("window_s"),
            window_sigma_mg=state.get("window_sigma_mg"),
            temperature=state.get("temperature"),
            n_means=int(state.get("n_means", 0)),
            averaging_s=float(state.get("averaging_s", AVERAGING_S)),
            scale=float(state.get("scale", 1.0)),
            effective_samples=float(state.get("effective_samples", 1.0)),
            notes=list(state.get("notes", [])),
        )


class StreamSigma:
    """σ of one stream's frames (increasing times) for one or more axes whose τ counts
    from the same origin, read from one table of `ErrorModel.at_seconds` (a column per
    axis; one axis's a plain array) that runs minutes past the last second asked (a
    stream asks for the next seconds, in order): `put` for a frame of Python floats, `at`
    for an array. One table for the axes, so a frame's seconds are searched once, not once
    an axis.

    `models`: the axes' error models (none with a temperature term: σ then depends on each
    sample's temperature, `ErrorModel.sigma` does it); `t0`: the stream's anchor window's
    first sample, or None without a window; `first`: the stream's first sample. The same
    bits as `ErrorModel.sigma(t, t0=t0, first=first)`."""

    #: Seconds of σ tabulated past the last one asked, at least, and FRAMES_AHEAD frames'
    #: span: a table's cost is mostly fixed (a few numpy calls, whatever its length), and
    #: long frames (4,096 samples at 100 Hz span 41 s) would otherwise rebuild it every few.
    AHEAD_S = 256
    FRAMES_AHEAD = 16

    def __init__(self, models: Sequence[ErrorModel], t0: float | None, first: float) -> None:
        anchored = {m.anchored for m in models}
        if len(anchored) != 1 or any(m.temperature is not None for m in models):
            raise ValueError("one table holds axes of one kind of τ, with no temperature term")
        self.models = tuple(models)
        self.anchored = anchored.pop()
        self.windowless = self.anchored and t0 is None
        self.origin = (float(t0) if t0 is not None else float(first)) if self.anchored else 0.0
        self._lo = 0  # the table's first second
        self._hi = -1  # and its last
        self._table = np.empty(0)
        self._lists: list[list[float]] = [[] for _ in self.models]
        self._seconds = np.empty(0)  # the table's seconds, and the one after its last
        self._changes: list[int] = []  # the rows after which the next differs

    def _cover(self, lo: int, hi: int) -> None:
        """Make the table hold seconds lo … hi (the callers check first whether it does:
        a frame's call costs as much as the check)."""
        end = hi + max(self.AHEAD_S, self.FRAMES_AHEAD * (hi - lo + 1))
        seconds = np.arange(float(lo), float(end) + 2.0)
        columns = [m.at_seconds(seconds[:-1], self.windowless) for m in self.models]
        # one axis: a plain array (a row of one and its repeat cost more)
        self._table = table = columns[0] if len(columns) == 1 else np.column_stack(columns)
        self._lists = [c.tolist() for c in columns]
        self._seconds = seconds
        self._lo, self._hi = lo, end
        # the rows after which the next differs (a step of τ ends there, or the window)
        changes = table[1:] != table[:-1]
        self._changes = np.flatnonzero(changes if changes.ndim == 1 else changes.any(1)).tolist()

    def _one_value(self, row: int, last_row: int) -> bool:
        """Whether the table holds one value (a row) from `row` to `last_row`."""
        if row == last_row:  # a frame within one second (short frames: most)
            return True
        changes = self._changes
        k = bisect_left(changes, row)
        return k == len(changes) or changes[k] >= last_row

    def put(self, times: Sequence[float], out: list, columns: Sequence[int], stride: int) -> None:
        """σ of samples given as Python floats, written into rows flattened into `out` (each
        axis's at `out[column::stride]`)."""
        origin = self.origin
        first, last = math.floor(times[0] - origin), math.floor(times[-1] - origin)
        if first < self._lo or last > self._hi:
            self._cover(first, last)
        lo = self._lo
        row = first - lo
        # (a counter, not zip: a frame's whole call is about a microsecond)
        j = 0
        if self._one_value(row, last - lo):  # a frame within one step
            n = len(times)
            for values in self._lists:
                out[columns[j] :: stride] = [values[row]] * n
                j += 1
            return
        index = [math.floor(t - origin) - lo for t in times]
        for values in self._lists:
            out[columns[j] :: stride] = [values[i] for i in index]
            j += 1

    def at(self, t: np.ndarray) -> np.ndarray:
        """σ of samples `t` (an increasing array): each second's σ (a row of the axes', or
        one axis's value) repeated over its samples (where each second starts: a search of
        the few whole seconds the frame spans, not a pass over its samples); for a frame
        within one step of τ, its one value (a row) to broadcast."""
        tau = t - self.origin if self.origin else t
        first, last = math.floor(tau[0]), math.floor(tau[-1])
        if first < self._lo or last > self._hi:
            self._cover(first, last)
        lo = first - self._lo
        if self._one_value(lo, last - self._lo):  # a frame within one step
            return self._table[lo]
        # where each second starts (the first: at 0; then the frame's end), then its
        # samples, in one repeat (the arrays' own methods: numpy's functions add a
        # dispatch as long as a few seconds' search)
        stop = lo + last - first + 1
        bounds = tau.searchsorted(self._seconds[lo : stop + 1])
        return self._table[lo:stop].repeat(bounds[1:] - bounds[:-1], axis=0)


def step_start(seconds: np.ndarray) -> np.ndarray:
    """The first second of the step of τ each whole second (≥ 0) lies in: itself with all
    but its first STEP_BITS bits cleared, so itself below 2**STEP_BITS (exact: a whole
    number of float64 whose low mantissa bits are masked off, one operation for all)."""
    bits = np.ascontiguousarray(seconds, dtype=np.float64).view(np.uint64) & _STEP_MASK
    return bits.view(np.float64)


#: Keeps a float64's sign, exponent and its first STEP_BITS significant bits (the
#: implicit one and STEP_BITS − 1 of the 52 stored).
_STEP_MASK = np.uint64(~((1 << (53 - STEP_BITS)) - 1) & 0xFFFF_FFFF_FFFF_FFFF)


def _random_walk(tau: np.ndarray, last: float, base: float, q: float) -> np.ndarray:
    """√(base + q (τ − last)): σ past the last node, in place on one buffer."""
    out = np.subtract(tau, last)
    out *= q
    out += base
    return np.sqrt(out, out=out)


def _means_of(residuals: Sequence[Residual], anchored: bool, averaging_s: float):
    """(τ, mean) after each unit's window (or its start), and the window means."""
    taus, means, window_means = [], [], []
    for r in residuals:
        t = np.asarray(r.t, dtype=np.float64)
        origin = float(t[0]) if anchored else 0.0
        start = float(t[0])
        if anchored and r.window is not None and r.window.any():
            window_means.append(float(np.mean(r.error[r.window])))
            start = float(t[~r.window][0]) if (~r.window).any() else float(t[-1]) + 1.0
        tau, m = block_means(t, r.error, start, averaging_s)
        taus.append(tau - origin)
        means.append(m)
    tau = np.concatenate(taus) if taus else np.empty(0)
    return tau, (np.concatenate(means) if means else np.empty(0)), np.asarray(window_means)


def _isotonic(values: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """The non-decreasing least-squares fit (pool-adjacent-violators)."""
    blocks: list[list[float]] = []  # [value, weight, count]
    for v, w in zip(values, weights, strict=True):
        blocks.append([float(v), float(w), 1])
        while len(blocks) > 1 and blocks[-2][0] > blocks[-1][0]:
            v2, w2, c2 = blocks.pop()
            v1, w1, c1 = blocks.pop()
            blocks.append([(v1 * w1 + v2 * w2) / (w1 + w2), w1 + w2, c1 + c2])
    return np.concatenate([np.full(c, v) for v, _, c in blocks])


def _bins(tau: np.ndarray, means: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(node τ, σ² , count) of bins of log-time holding at least MIN_PER_BIN means."""
    order = np.argsort(tau)
    tau, means = tau[order], means[order]
    positive = np.maximum(tau, 1e-3)
    lo, hi = math.log10(positive[0]), math.log10(positive[-1])
    n_bins = max(1, math.ceil((hi - lo) * BINS_PER_DECADE))
    edges = np.linspace(lo, hi, n_bins + 1)
    index = np.clip(np.searchsorted(edges, np.log10(positive), side="right") - 1, 0, n_bins - 1)
    groups: list[np.ndarray] = []
    current: list[int] = []
    for b in range(n_bins):
        current.extend(np.flatnonzero(index == b).tolist())
        if len(current) >= MIN_PER_BIN:
            groups.append(np.array(current))
            current = []
    if current:
        if groups:
            groups[-1] = np.concatenate([groups[-1], np.array(current)])
        else:
            groups.append(np.array(current))
    node = np.array([math.exp(float(np.mean(np.log(positive[g])))) for g in groups])
    var = np.array([float(np.mean(means[g] ** 2)) for g in groups])
    count = np.array([g.size for g in groups], dtype=np.float64)
    return node, var, count


def fit_error_model(
    residuals: Sequence[Residual],
    anchored: bool,
    floor_mg: float,
    window_s: float | None = None,
    temperature: dict | None = None,
    averaging_s: float = AVERAGING_S,
) -> ErrorModel:
    """The error model of the held-out residuals of a candidate (see the module
    docstring), scaled by Student's factor for the independent 60 s means they hold."""
    model = _fit(residuals, anchored, floor_mg, window_s, temperature, averaging_s)
    if model.n_means == 0:
        return model
    scale = float(student_t.ppf(0.975, model.effective_samples) / normal.ppf(0.975))
    model.scale = scale
    model.sigma_mg = model.sigma_mg * scale
    model.tail_q *= scale * scale
    if model.window_sigma_mg is not None:
        model.window_sigma_mg *= scale
    return model


def _fit(
    residuals: Sequence[Residual],
    anchored: bool,
    floor_mg: float,
    window_s: float | None,
    temperature: dict | None,
    averaging_s: float,
) -> ErrorModel:
    """The error model of some residuals, unscaled."""
    tau, means, window_means = _means_of(residuals, anchored, averaging_s)
    notes = []
    if means.size == 0:
        notes.append("no 60 s mean in the residuals: σ is the white-noise floor")
        node, var, count = np.empty(0), np.empty(0), np.empty(0)
    else:
        node, var, count = _bins(tau, means)
    if anchored and var.size:
        var = _isotonic(var, count)
    tail_q = 0.0
    if var.size >= 2:
        w = count / count.sum()
        x_mean, y_mean = float(np.dot(w, node)), float(np.dot(w, var))
        spread = float(np.dot(w, (node - x_mean) ** 2))
        if spread > 0:
            tail_q = max(0.0, float(np.dot(w, (node - x_mean) * (var - y_mean))) / spread)
    sigma = np.sqrt(var)  # the floor is `ErrorModel.sigma`'s
    effective = _effective_samples(residuals, anchored, averaging_s)
    window_sigma = None
    if anchored and window_means.size:
        window_sigma = float(np.sqrt(np.mean(window_means**2)))
    return ErrorModel(
        anchored=anchored,
        tau_s=node,
        sigma_mg=sigma,
        tail_q=tail_q,
        floor_mg=float(floor_mg),
        window_s=window_s,
        window_sigma_mg=window_sigma,
        temperature=temperature,
        n_means=int(means.size),
        averaging_s=averaging_s,
        effective_samples=effective,
        notes=notes,
    )


def _effective_samples(residuals: Sequence[Residual], anchored: bool, averaging_s: float) -> float:
    """How many independent 60 s means the residuals hold: each unit's count shrunk by the
    lag-one correlation ρ of its successive means, n(1 − ρ)/(1 + ρ), at least one a unit (a
    random walk's means are one sample a power-on; white noise's each its own)."""
    per_unit = []
    lagged, products = 0.0, 0.0
    for r in residuals:
        _tau, m = _means_of([r], anchored, averaging_s)[:2]
        per_unit.append(m)
        if m.size > 1:
            lagged += float(np.dot(m[1:], m[:-1]))
            products += float(np.dot(m, m))
    rho = min(0.999, max(0.0, lagged / products)) if products > 0 else 0.0
    return float(sum(max(1.0, m.size * (1 - rho) / (1 + rho)) for m in per_unit if m.size))


def calibration(
    model: ErrorModel, residual: Residual, temperature: np.ndarray | None = None
) -> dict[str, Any]:
    """How `model` covers a held-out unit: its 60 s means (after the window for an anchored
    model, the window's mean apart) against ±2σ at their middles."""
    t = np.asarray(residual.t, dtype=np.float64)
    start = float(t[0])
    window_mean = None
    if model.anchored and residual.window is not None and residual.window.any():
        window_mean = float(np.mean(residual.error[residual.window]))
        start = float(t[~residual.window][0]) if (~residual.window).any() else float(t[-1]) + 1
    tau, means = block_means(t, residual.error, start, model.averaging_s)
    if means.size == 0:
        return {"means": [], "sigmas": []}
    temp = None
    if temperature is not None:
        temp = np.interp(tau, t, np.asarray(temperature, dtype=np.float64))
    sig = model.sigma(tau, temp, t0=float(t[0]) if model.anchored else None)
    out_means, out_sigmas = list(means), list(sig)
    if window_mean is not None and model.window_sigma_mg is not None:
        out_means.append(window_mean)
        out_sigmas.append(max(model.window_sigma_mg, model.floor_mg))
    return {"means": [float(v) for v in out_means], "sigmas": [float(v) for v in out_sigmas]}


def summarise_calibration(scored: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Coverage of ±2σ and sharpness over every held-out 60 s mean of `scored` (the
    `calibration` of each outer fold)."""
    means = np.concatenate([np.asarray(s["means"], dtype=np.float64) for s in scored] or [[]])
    sigmas = np.concatenate([np.asarray(s["sigmas"], dtype=np.float64) for s in scored] or [[]])
    if means.size == 0:
        return {"n_means": 0, "coverage_2sigma": None, "sharpness": None}
    rms = float(np.sqrt(np.mean(means**2)))
    return {
        "n_means": int(means.size),
        "coverage_2sigma": float(np.mean(np.abs(means) <= BAND * sigmas)),
        "sharpness": float(np.median(sigmas) / rms) if rms > 0 else None,
        "rms_of_means_mg": rms,
        "median_sigma_mg": float(np.median(sigmas)),
    }
