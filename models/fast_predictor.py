"""Tabulated evaluation of a fitted 1-D GRNN: the streaming hot path (docs/method.md §8).

`FastPredictor` replaces the GRNN sum by a cubic Hermite table of ŷ and dŷ, within `tol`
(1e-7 in the input's units of y) of the exact sum wherever the table is used, and falls
back to the exact sum elsewhere. It is built from the fitted arrays alone (centres, A, B,
σ, scale), so a model reloaded from its artifact gives the identical predictor, and its
array and plain-Python paths give the same bits, so a stream cut into frames gets the
values of one batch.

Building the table costs about one FFT convolution of the centres' lattice: the clustered
GRNN's centres lie on a regular grid, so ŷ and dŷ at every node are ratios of Gaussian
convolutions of A and B (`models.kernels`). Nodes where the FFT's rounding is not small
against the denominator (far beyond the data) take the exact windowed sum, which there
involves only the centres near the end.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from models.kernels import convolve, gaussian_spectrum, nw_1d, nw_beyond, padded_shape, spectra

__all__ = ["SMALL_CALL", "FastPredictor"]

#: Array calls with at most this many inputs take the plain-Python path.
SMALL_CALL = 16
_FLOAT64 = np.dtype(np.float64)  # (an identity test: cheaper than comparing dtypes)
# A node whose FFT denominator is below this fraction of ΣB takes the exact sum (the
# FFT's error is ~1e-16 of ΣB: this keeps ŷ within ~1e-10 of its range).
_FFT_DEN_RTOL = 1e-5
# The FFT covers the data and this many σ on each side (beyond, weights fall below
# e^-18 of the data's: the exact sum is cheap and needed there anyway).
_FFT_REACH_SIGMAS = 6.0
# Largest FFT lattice (points) used to build a table.
_MAX_FFT_POINTS = 2**21
# Centres count as lying on a lattice when within this fraction of its step of it.
_LATTICE_RTOL = 1e-6


def _octave(w):
    """z = e + 2m − 2 where 1 + w = m·2^e, m ∈ [½, 1): log2(1 + w) at every power of
    two, linear in w between them (the tail tables' grid is uniform in z)."""
    m, e = np.frexp(1.0 + np.asarray(w, dtype=np.float64))
    return e + (2.0 * m - 2.0)


def _octave_inverse(z: np.ndarray) -> np.ndarray:
    """w with _octave(w) = z: 1 + w = 2^k·(1 + z − k) on octave k = floor(z)."""
    k = np.floor(z)
    return np.ldexp(1.0 + (z - k), k.astype(np.int64)) - 1.0


#: Calls with at most this many inputs read their intervals' coefficients with one take of
#: rows (four numbers each), larger ones column by column (a take of rows holds them all).
_ROW_TAKE = 4096


def _horner(coef: np.ndarray, cols: tuple, i: np.ndarray, s: np.ndarray) -> np.ndarray:
    """c0 + s(c1 + s(c2 + s c3)) of table intervals i (coef: their (n, 4) coefficients,
    cols: the same as four contiguous columns), in place on one buffer."""
    if i.shape[0] <= _ROW_TAKE:
        c = coef.take(i, axis=0)
        c0, c1, c2, c3 = c[:, 0], c[:, 1], c[:, 2], c[:, 3]
    else:
        c0, c1, c2, c3 = (col.take(i) for col in cols)
    out = c3 * s
    out += c2
    out *= s
    out += c1
    out *= s
    out += c0
    return out


def _horner_piece(flat, k: int, s: np.ndarray) -> np.ndarray:
    """_horner for inputs that all fall in one interval, whose coefficients are
    flat[k] … flat[k + 3]: the same operations on the same numbers, so the same bits."""
    out = s * flat[k + 3]
    out += flat[k + 2]
    out *= s
    out += flat[k + 1]
    out *= s
    out += flat[k]
    return out


def _lattice_step(c: np.ndarray) -> float | None:
    """h when the sorted centres c all lie on c[0] + k·h (the clustered form), else None."""
    if c.shape[0] < 2:
        return None
    h = float(np.min(np.diff(c)))
    if not h > 0:
        return None
    k = (c - c[0]) / h
    if np.max(np.abs(k - np.rint(k))) > _LATTICE_RTOL:
        return None
    return float((c[-1] - c[0]) / np.rint(k[-1]))


class _TailTable:
    """A Hermite table beyond one end of FastPredictor's main table (_tail_table), in the
    main table's coordinate u (its intervals): nodes uniform within each octave of the
    distance past the table's end, so each interval is a plain affine piece of u.

    bounds: the nodes in increasing u; interval j is bounds[j] <= u < bounds[j + 1] and is
    read at s = (u − start[j])·slope[j] (s = 0 at its node nearer the main table, 1 at the
    farther one), computed from the input q as s = q·a[j] − b[j]. proven: past the farthest
    node the tail bound guarantees the end value; otherwise (a table stopped at the horizon)
    inputs past it take the exact sum.
    """

    def __init__(self, bounds, start, slope, coef, bad, proven, mul, off) -> None:
        self.bounds = np.ascontiguousarray(bounds, dtype=np.float64)
        slope = np.asarray(slope, dtype=np.float64)
        # u = q·mul − off, so (u − start)·slope = q·(mul·slope) − (off + start)·slope
        self.a = np.ascontiguousarray(mul * slope)
        self.b = np.ascontiguousarray((off + np.asarray(start, dtype=np.float64)) * slope)
        self.n_int = int(self.a.shape[0])
        self.bad, self.proven = bad, bool(proven)
        self.coef = np.ascontiguousarray(coef)
        self.cols = tuple(np.ascontiguousarray(coef[:, j]) for j in range(4))
        # the same numbers as Python floats, for the small-call path (bisect on the list)
        self.bounds_list = self.bounds.tolist()
        self.a_list, self.b_list = self.a.tolist(), self.b.tolist()
        #: the coefficients as one flat sequence of Python floats (row j at 4j … 4j + 3)
        self.flat = memoryview(np.ascontiguousarray(coef)).cast("B").cast("d")

    def positions(self, u: np.ndarray) -> np.ndarray:
        """The interval of each u (−1 below the first node, n_int from the last on)."""
        j = np.searchsorted(self.bounds, u, side="right")
        j -= 1
        return j

    def evaluate(self, q: np.ndarray, j: np.ndarray) -> np.ndarray:
        """The table at inputs q, in intervals j (all of them in range)."""
        s = q * self.a.take(j)
        s -= self.b.take(j)
        return _horner(self.coef, self.cols, j, s)


class FastPredictor:
    """Fast evaluation of a fitted 1-D GRNN by cubic Hermite interpolation.

    ŷ and its analytic derivative are tabulated on a uniform grid (step ≤ σ/16, a
    power-of-two multiple or fraction of the centres' lattice step, halved until the
    interpolant at every interval midpoint is within tol/2 of the value there) over
    [first centre − L, last centre + L]. L is where the prediction provably stays within
    tol/10 of the end centre's mean: |ŷ − ȳ_end| ≤ R·(ΣB − B_end)/B_end · exp(−g·u/σ²) at a
    distance u beyond the end centre (g: gap to the next centre), so beyond L the end value
    is returned. When L would need more than 1024 intervals the main table stops there and a
    tail table takes over, uniform in an exact octave coordinate of the distance past it
    (about log2), so a stream hours after the training runs stays on the fast path. No table
    reaches farther than `horizon` (input units) beyond the centres: past it, and in any
    interval that failed its midpoint check, the exact windowed sum is used.

    Every table is read the same way: an input's position u = t·mul − off (in main-table
    intervals) falls in a piece [lo, hi) of one table, read as a cubic in
    s = (u − start)·slope. A stream's inputs mostly share a piece, so past the training
    runs a frame costs what it costs inside them: one interval's coefficients for the
    frame (a bisection of the tail's nodes when it leaves the piece), then one Horner step
    per input.

    Call it with a 1-D array of inputs in the model's input units, or `predict_list` with
    a few Python floats (the same bits, without numpy's per-call cost).
    """

    _MAX_NODES = 2**21
    _MAX_TAIL = 1024
    #: Default horizon: a year of seconds (for the time feature).
    HORIZON = 365.0 * 86400.0

    def __init__(
        self,
        centres: np.ndarray,
        a: np.ndarray,
        b: np.ndarray,
        sigma: float,
        scales: np.ndarray,
        tol: float = 1e-7,
        horizon: float = HORIZON,
    ) -> None:
        centres = np.asarray(centres, dtype=np.float64)
        if centres.ndim != 2 or centres.shape[1] != 1:
            raise ValueError("FastPredictor needs a GRNN fitted on exactly one feature.")
        if not (tol > 0 and math.isfinite(tol)):
            raise ValueError(f"tol must be finite and > 0, got {tol!r}.")
        if not horizon > 0:
            raise ValueError(f"horizon must be > 0, got {horizon!r}.")
        c = centres[:, 0]
        order = np.argsort(c, kind="stable")
        c = c[order]
        a = np.asarray(a, dtype=np.float64)[order]
        b = np.asarray(b, dtype=np.float64)[order]
        self._c, self._a, self._b = c, a, b
        self.sigma = float(sigma)
        self.scale = float(np.asarray(scales, dtype=np.float64).reshape(-1)[0])
        self.tol = float(tol)
        reach = float(horizon) / self.scale  # in scaled units, like c and σ
        means = a / b
        spread = float(means.max() - means.min())
        # (+ 0.0: never −0.0, so that a constant piece c0 + s·0 gives the same bits)
        self._end_values = (float(means[0]) + 0.0, float(means[-1]) + 0.0)
        self._lattice = _lattice_step(c)

        def tail(end: int, nxt: int) -> float:
            gap = abs(c[end] - c[nxt])
            if c.shape[0] == 1 or spread == 0.0 or gap == 0.0:
                return 0.0
            ratio = spread * (b.sum() - b[end]) / b[end] / (0.1 * self.tol)
            return self.sigma**2 / gap * math.log(max(ratio, 1.0))

        n_c = c.shape[0]
        tails = (tail(0, min(1, n_c - 1)), tail(n_c - 1, max(0, n_c - 2)))
        step = self._first_step()
        span = float(c[-1] - c[0])
        while True:
            m_left, m_right = (
                min(t, self._MAX_TAIL * step, reach) for t in tails
            )  # whole steps, so that nodes stay on the centres' lattice
            m_left, m_right = math.ceil(m_left / step) * step, math.ceil(m_right / step) * step
            n_int = max(1, math.ceil((span + m_left + m_right) / step))
            if n_int + 1 > self._MAX_NODES:  # too fine: coarsen the step to fit
                step = (span + m_left + m_right) / (self._MAX_NODES - 1)
                n_int = self._MAX_NODES - 1
            x0 = float(c[0]) - m_left
            # nodes and interval midpoints: one lattice of half steps
            y_all, dy_all = self._values(x0, 0.5 * step, 2 * n_int + 1)
            y, dy = y_all[::2], dy_all[::2]
            coef = self._hermite(y, dy, step)
            mid_approx = coef[:, 0] + 0.5 * (coef[:, 1] + 0.5 * (coef[:, 2] + 0.5 * coef[:, 3]))
            bad = np.abs(mid_approx - y_all[1::2]) > 0.5 * self.tol
            # A few failing intervals (a sharp transition across a wide gap) are left
            # to the exact computation rather than refining the whole table.
            if bad.mean() <= 1e-3 or 2 * n_int + 1 > self._MAX_NODES:
                break
            step *= 0.5
        self._x0 = x0
        self._step = step
        self._inv_step = 1.0 / step
        self._n_int = n_int
        # flat, for the small-call path: row i at 4i … 4i + 3, read as Python floats
        self._coef = np.ascontiguousarray(coef)
        self._coef_flat = memoryview(self._coef).cast("B").cast("d")
        # u = t·_mul − _off: position in the table, in intervals; interval i is read at
        # s = t·_mul − (_off + i). One expression each for the array and the small-call
        # paths, so both give bit-identical values.
        self._mul = self._inv_step / self.scale
        self._off = x0 * self._inv_step
        # Columns of coef, contiguous, for np.take in the array path.
        self._cols = tuple(np.ascontiguousarray(coef[:, j]) for j in range(4))
        if bad.any():  # neighbours too: the midpoint check only samples each interval
            bad = bad | np.concatenate([[False], bad[:-1]]) | np.concatenate([bad[1:], [False]])
            self._bad = bad
        else:
            self._bad = None
        # Beyond the table: the end value when the tail bound covers it; in between, a
        # table uniform in z = _octave(w / step), about log2 of the distance w past the
        # table's end, up to the horizon.
        margins = (m_left, m_right)
        self._clamp = tuple(tails[s] <= margins[s] for s in (0, 1))
        starts = (x0, x0 + n_int * step)
        self._tails = tuple(
            None
            if self._clamp[s] or margins[s] >= reach
            else self._tail_table(
                starts[s],
                (-1.0, 1.0)[s],
                min(tails[s], reach) - margins[s],
                proven=tails[s] <= reach,
            )
            for s in (0, 1)
        )
        #: the constant pieces of the small-call path beyond each end, where the end value
        #: is the answer: (lo, hi, start, slope, c0, c1, c2, c3) with slope 0
        self._beyond = tuple(self._constant_piece(s) for s in (0, 1))

    # ---------------------------------------------------------------- build

    def _first_step(self) -> float:
        """σ/16, or on a lattice the largest power-of-two multiple or fraction of its step
        not above σ/16 (so that nodes, midpoints and centres share one FFT lattice)."""
        step = self.sigma / 16.0
        if self._lattice is None:
            return step
        return self._lattice * 2.0 ** math.floor(math.log2(step / self._lattice))

    def _values(self, x0: float, spacing: float, count: int) -> tuple[np.ndarray, np.ndarray]:
        """ŷ and dŷ at x0 + i·spacing, i < count (scaled units): FFT convolutions where
        they are accurate, the exact sum elsewhere."""
        points = x0 + np.arange(count) * spacing
        y, dy = np.empty(count), np.empty(count)
        exact = np.ones(count, dtype=bool)
        h = self._lattice
        if h is not None:
            sel, fy, fdy = self._fft_values(x0, spacing, count, h)
            if sel is not None:
                y[sel], dy[sel] = fy, fdy
                exact[sel] = False
        c = self._c
        for side, where in (
            (0, exact & (points <= c[0])),
            (1, exact & (points >= c[-1])),
            (None, exact & (points > c[0]) & (points < c[-1])),
        ):
            if not where.any():
                continue
            if side is None:  # inside the data: a wide gap between centres
                y[where], dy[where] = nw_1d(points[where], c, self._a, self._b, self.sigma, True)
            else:
                y[where], dy[where] = nw_beyond(
                    points[where], c, self._a, self._b, self.sigma, side
                )
        return y, dy

    def _fft_values(self, x0: float, spacing: float, count: int, h: float):
        """(indices, ŷ, dŷ) of the points x0 + i·spacing that one FFT convolution on the
        centres' lattice gives accurately, or (None, None, None)."""
        c, a, b, sigma = self._c, self._a, self._b, self.sigma
        fine = min(h, spacing)  # a lattice holding the centres and the points
        per_point, per_centre = round(spacing / fine), round(h / fine)
        reach = _FFT_REACH_SIGMAS * sigma
        first = max(0, math.ceil((float(c[0]) - reach - x0) / spacing))
        last = min(count - 1, math.floor((float(c[-1]) + reach - x0) / spacing))
        n_fine = (last - first) * per_point + 1
        if last < first or n_fine > _MAX_FFT_POINTS:
            return None, None, None
        origin = x0 + first * spacing
        position = (c - origin) / fine
        cells = np.rint(position).astype(np.int64)
        aligned = (
            abs(spacing / fine - per_point) <= _LATTICE_RTOL * per_point
            and abs(h / fine - per_centre) <= _LATTICE_RTOL * per_centre
            and np.max(np.abs(position - cells)) <= _LATTICE_RTOL
        )
        if not aligned or cells[0] < 0 or cells[-1] >= n_fine:
            return None, None, None
        mean = float(a.sum() / b.sum())
        lattice = np.zeros((2, n_fine))
        lattice[0, cells] = a - mean * b  # centred: smaller FFT rounding
        lattice[1, cells] = b
        pad = padded_shape((n_fine,))
        f = spectra(lattice, pad)
        sums = convolve(f, gaussian_spectrum((n_fine,), pad, fine, sigma), pad, (n_fine,))
        slopes = convolve(
            f, gaussian_spectrum((n_fine,), pad, fine, sigma, deriv_axis=0), pad, (n_fine,)
        )
        take = slice(None, None, per_point)
        num, den = sums[0, take], sums[1, take]
        dnum, dden = slopes[0, take], slopes[1, take]
        ok = den >= _FFT_DEN_RTOL * float(b.sum())
        centred = num[ok] / den[ok]
        dy = (dnum[ok] - centred * dden[ok]) / den[ok]
        return np.flatnonzero(ok) + first, centred + mean, dy

    def _tail_table(
        self, origin: float, direction: float, length: float, proven: bool
    ) -> _TailTable | None:
        """Hermite table of ŷ at origin + direction·step·w for 0 ≤ w·step ≤ length,
        uniform in z = _octave(w); beyond `length`, the end value when `proven`. Its nodes
        are then placed in the main table's coordinate u (w intervals past its end), where
        each interval is affine in u (z is linear in w within an octave).

        None when the table cannot meet tol (those queries stay exact).
        """
        c, a, b, step = self._c, self._a, self._b, self._step
        z_max = _octave(min(length, 1e300) / step)
        # The refinement stops at dz = 1/256: intervals still failing stay exact.
        dz = 1.0 / 32.0  # a power of two dividing 1: every interval lies in one octave
        while True:
            n_int = max(1, math.ceil(z_max / dz))
            if n_int + 1 > self._MAX_NODES:
                return None
            z = np.arange(2 * n_int + 1) * (0.5 * dz)  # nodes and midpoints
            side = 1 if direction > 0 else 0
            y, dy = nw_beyond(
                origin + direction * step * _octave_inverse(z), c, a, b, self.sigma, side
            )
            mid_exact, y, dy, z = y[1::2], y[::2], dy[::2], z[::2]
            # dw/dz = 2^k on octave k = floor(z): per interval, from its left node
            coef = self._hermite(y, dy * direction * step, dz * np.exp2(np.floor(z[:-1])))
            mid_approx = coef[:, 0] + 0.5 * (coef[:, 1] + 0.5 * (coef[:, 2] + 0.5 * coef[:, 3]))
            bad = np.abs(mid_approx - mid_exact) > 0.5 * self.tol
            if bad.mean() <= 1e-3 or dz <= 1.0 / 256.0:
                if bad.any():
                    bad = bad | np.r_[False, bad[:-1]] | np.r_[bad[1:], False]
                return self._in_table_units(
                    side, _octave_inverse(z), coef, bad if bad.any() else None, proven
                )
            dz *= 0.5

    def _in_table_units(self, side: int, w: np.ndarray, coef, bad, proven: bool) -> _TailTable:
        """A tail table whose nodes lie w intervals past the main table's end `side`, with
        its intervals in increasing u (the left tail's reversed)."""
        if side:  # right: u = n_int + w, increasing with w
            nodes = self._n_int + w
            return _TailTable(
                nodes, nodes[:-1], 1.0 / np.diff(nodes), coef, bad, proven, self._mul, self._off
            )
        nodes = -w  # left: u = −w, decreasing with w; s still runs outward from the table
        slope = 1.0 / np.diff(nodes)  # negative
        return _TailTable(
            nodes[::-1],
            nodes[:-1][::-1],
            slope[::-1],
            coef[::-1],
            None if bad is None else bad[::-1],
            proven,
            self._mul,
            self._off,
        )

    def _constant_piece(self, side: int) -> tuple | None:
        """The small-call piece beyond end `side` where the end value is the answer (past
        a main table whose tail bound covers it, or past a proven tail table), else None."""
        end = self._end_values[side]
        if self._clamp[side]:
            edge = float(self._n_int) if side else 0.0
        else:
            table = self._tails[side]
            if table is None or not table.proven:
                return None
            edge = table.bounds_list[-1] if side else table.bounds_list[0]
        if side:  # s = q·0 − 0: the end value, whatever q
            return (edge, math.inf, 0.0, 0.0, end, 0.0, 0.0, 0.0)
        return (-math.inf, edge, 0.0, 0.0, end, 0.0, 0.0, 0.0)

    @staticmethod
    def _hermite(y: np.ndarray, dy: np.ndarray, step) -> np.ndarray:
        """Per-interval cubic coefficients in s ∈ [0, 1): c0 + c1 s + c2 s² + c3 s³.
        `step`: d(input)/ds, one number or one per interval."""
        y0, y1 = y[:-1], y[1:]
        m0, m1 = dy[:-1] * step, dy[1:] * step
        return np.stack(
            [y0, m0, 3.0 * (y1 - y0) - 2.0 * m0 - m1, 2.0 * (y0 - y1) + m0 + m1], axis=1
        )

    # ------------------------------------------------------------- evaluate

    @property
    def n_nodes(self) -> int:
        """Number of main-table nodes."""
        return self._n_int + 1

    def exact(self, t: np.ndarray) -> np.ndarray:
        """The exact GRNN prediction at inputs t (input units)."""
        q = np.asarray(t, dtype=np.float64) / self.scale
        return nw_1d(q, self._c, self._a, self._b, self.sigma)

    def __call__(self, t: Any, increasing: bool = False) -> np.ndarray:
        """ŷ(t) for a 1-D array of inputs in the model's input units. `increasing`: the
        caller guarantees the inputs finite and strictly increasing (a validated stream
        frame), so the range checks read the two ends instead of reducing the array."""
        if type(t) is not np.ndarray or (t.dtype is not _FLOAT64 and t.dtype != _FLOAT64):
            t = np.asarray(t, dtype=np.float64)
        if t.ndim != 1:
            raise ValueError(f"expected a 1-D array of inputs, got shape {t.shape}.")
        n = t.shape[0]
        if n == 0:
            return np.empty(0)
        if n <= SMALL_CALL:
            small = self.predict_list(t.tolist(), increasing)
            if small is not None:
                return np.array(small)  # Python floats: float64
        mul, off = self._mul, self._off
        if increasing:  # u = t·mul − off with mul > 0 keeps the order: read the ends
            u = None
            u_min, u_max = float(t[0]) * mul - off, float(t[-1]) * mul - off
        else:
            u = t * mul
            u -= off
            u_min, u_max = float(np.minimum.reduce(u)), float(np.maximum.reduce(u))
        if not (math.isfinite(u_min) and math.isfinite(u_max)):
            raise ValueError("inputs must be finite.")
        if u_min >= 0.0 and u_max < self._n_int:  # the main table (the training range)
            if increasing and int(u_min) == int(u_max):  # a frame inside one interval
                i = int(u_min)
                if self._bad is None or not self._bad[i]:
                    s = t * mul
                    s -= off + i
                    return _horner_piece(self._coef_flat, 4 * i, s)
            u = self._positions(t) if u is None else u
            i = u.astype(np.intp)
            # Only the intervals these queries use need to have passed the check.
            if self._bad is None or not self._bad[i].any():
                return _horner(self._coef, self._cols, i, self._main_s(t, i))
        elif u_min >= self._n_int or u_max < 0.0:  # all beyond one end: a long stream
            side = 1 if u_min >= 0.0 else 0
            out = self._one_side(side, t, u, u_min, u_max, increasing)
            if out is not None:
                return out
        return self._mixed(t, self._positions(t) if u is None else u)

    def _positions(self, t: np.ndarray) -> np.ndarray:
        """u = t·mul − off: each input's position in the main table, in intervals."""
        u = t * self._mul
        u -= self._off
        return u

    def _main_s(self, t: np.ndarray, i: np.ndarray) -> np.ndarray:
        """s = t·mul − (off + i): where inputs t fall in their main-table intervals i."""
        s = t * self._mul
        s -= i + self._off
        return s

    def _one_side(
        self,
        side: int,
        t: np.ndarray,
        u: np.ndarray | None,
        u_min: float,
        u_max: float,
        increasing: bool,
    ) -> np.ndarray | None:
        """ŷ at inputs t (positions u_min … u_max; u, or None when only the ends were read)
        all beyond end `side`, from the tables alone, or None when one of them needs the
        exact sum."""
        if self._clamp[side]:
            return np.full(t.shape[0], self._end_values[side])
        table = self._tails[side]
        if table is None:
            return None
        if increasing:  # a frame inside one interval (a tail's grow with the distance)
            j = bisect.bisect_right(table.bounds_list, u_min) - 1
            if 0 <= j < table.n_int and u_max < table.bounds_list[j + 1]:
                if table.bad is None or not table.bad[j]:
                    s = t * table.a_list[j]
                    s -= table.b_list[j]
                    return _horner_piece(table.flat, 4 * j, s)
            elif table.proven and (j >= table.n_int if side else u_max < table.bounds_list[0]):
                return np.full(t.shape[0], self._end_values[side])  # all past the tail table
        j = table.positions(self._positions(t) if u is None else u)
        j_min, j_max = int(np.minimum.reduce(j)), int(np.maximum.reduce(j))
        if j_min >= 0 and j_max < table.n_int:
            if table.bad is None or not table.bad[j].any():
                return table.evaluate(t, j)
        elif table.proven and (j_min >= table.n_int if side else j_max < 0):
            return np.full(t.shape[0], self._end_values[side])  # all past the tail table
        return None

    def _mixed(self, t: np.ndarray, u: np.ndarray) -> np.ndarray:
        """ŷ at inputs t (table positions u) anywhere: each from its own table, the end
        values past the proven tails, the exact sum where no table holds."""
        out = np.empty(u.shape[0])
        slow = np.zeros(u.shape[0], dtype=bool)
        left, right = u < 0.0, u >= self._n_int
        main = ~(left | right)
        if main.any():
            i = u[main].astype(np.intp)
            out[main] = _horner(self._coef, self._cols, i, self._main_s(t[main], i))
            if self._bad is not None:
                slow[main] = self._bad[i]
        for side, mask in ((0, left), (1, right)):
            if not mask.any():
                continue
            if self._clamp[side]:
                out[mask] = self._end_values[side]
                continue
            table = self._tails[side]
            if table is None:
                slow |= mask
                continue
            j = table.positions(u[mask])
            inside = (j >= 0) & (j < table.n_int)
            values = table.evaluate(t[mask], np.clip(j, 0, table.n_int - 1))
            past = ~inside
            part = np.zeros(values.shape[0], dtype=bool)
            if table.proven:
                values[past] = self._end_values[side]
            else:  # past the horizon
                part |= past
            if table.bad is not None:
                part |= inside & table.bad[np.clip(j, 0, table.n_int - 1)]
            out[mask] = values
            slow[mask] = part
        if slow.any():
            out[slow] = self.exact(t[slow])
        return out

    def _piece(self, u: float) -> tuple | None:
        """The table piece holding position u, for the small-call path: (lo, hi, a, b, c0,
        c1, c2, c3), read as c0 + s(c1 + s(c2 + s c3)) with s = q·a − b (q the input) for
        lo <= u < hi; None when u needs the exact sum (an interval left exact, past the
        horizon, not finite)."""
        if 0.0 <= u < self._n_int:  # so finite: NaN and ±inf fail the comparison
            i = int(u)
            if self._bad is not None and self._bad[i]:
                return None
            coef, j = self._coef_flat, 4 * i
            lo = float(i)  # s = q·mul − (off + i), as _main_s
            c0, c1, c2, c3 = coef[j], coef[j + 1], coef[j + 2], coef[j + 3]
            return (lo, lo + 1.0, self._mul, self._off + i, c0, c1, c2, c3)
        if not math.isfinite(u):
            return None
        side = 0 if u < 0.0 else 1
        beyond = self._beyond[side]
        if beyond is not None and beyond[0] <= u < beyond[1]:
            return beyond
        table = self._tails[side]
        if table is None:
            return None
        j = bisect.bisect_right(table.bounds_list, u) - 1  # as np.searchsorted(side="right")
        if not 0 <= j < table.n_int or (table.bad is not None and table.bad[j]):
            return None  # past the horizon, or an interval left exact
        coef, k = table.flat, 4 * j
        bounds = table.bounds_list
        c0, c1, c2, c3 = coef[k], coef[k + 1], coef[k + 2], coef[k + 3]
        return (bounds[j], bounds[j + 1], table.a_list[j], table.b_list[j], c0, c1, c2, c3)

    def predict_list(self, t: Sequence[float], increasing: bool = False) -> list[float] | None:
        """ŷ at a few inputs given as Python floats, computed in plain Python, where
        numpy's per-call cost would dominate (a stream's frame of ten samples). The same
        operations in the same order as the array path, so the same bits. None when an
        input needs more than the tables or an end value (an interval left exact, an input
        past the horizon, a non-finite input): then call the predictor with an array.
        `increasing`: the caller guarantees finite, strictly increasing inputs (a
        validated frame), so inputs between two in one piece are in it too."""
        mul, off = self._mul, self._off
        if increasing and t:
            piece = self._piece(t[0] * mul - off)
            if piece is not None and t[-1] * mul - off < piece[1]:  # one piece holds them
                _, _, a, b, c0, c1, c2, c3 = piece
                # the loop's steps below, for every input
                return [c0 + (s := q * a - b) * (c1 + s * (c2 + s * c3)) for q in t]
        out = []
        append = out.append
        # A frame's inputs mostly share a table interval (the main table's step is at most
        # σ/16, a tail's grows with the distance): the piece [lo, hi) in u whose
        # coefficients are held costs one comparison and one Horner step per input.
        lo = hi = 0.0  # none held yet
        for q in t:
            u = q * mul - off
            if not lo <= u < hi:
                piece = self._piece(u)
                if piece is None:
                    return None
                lo, hi, a, b, c0, c1, c2, c3 = piece
            s = q * a - b
            append(c0 + s * (c1 + s * (c2 + s * c3)))
        return out
