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

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from models.kernels import convolve, gaussian_spectrum, nw_1d, nw_beyond, padded_shape, spectra

__all__ = ["SMALL_CALL", "FastPredictor"]

#: Array calls with at most this many inputs take the plain-Python path.
SMALL_CALL = 16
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
    two, linear in w between them. Only exact steps after 1 + w (frexp, a power-of-two
    scale), so numpy and plain Python give the same bits."""
    m, e = np.frexp(1.0 + np.asarray(w, dtype=np.float64))
    return e + (2.0 * m - 2.0)


def _octave_inverse(z: np.ndarray) -> np.ndarray:
    """w with _octave(w) = z: 1 + w = 2^k·(1 + z − k) on octave k = floor(z)."""
    k = np.floor(z)
    return np.ldexp(1.0 + (z - k), k.astype(np.int64)) - 1.0


def _horner(cols: tuple, i: np.ndarray, s: np.ndarray) -> np.ndarray:
    """c0 + s(c1 + s(c2 + s c3)) of table intervals i (cols: the four coefficient
    columns, contiguous), in place on one buffer."""
    c0, c1, c2, c3 = cols
    out = c3.take(i)
    out *= s
    out += c2.take(i)
    out *= s
    out += c1.take(i)
    out *= s
    out += c0.take(i)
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
    """A Hermite table beyond one end of FastPredictor's main table (_tail_table).

    proven: past its last interval the tail bound guarantees the end value; otherwise
    (a table stopped at the horizon) inputs past it take the exact sum.
    """

    def __init__(self, origin, direction, inv_dz, n_int, coef, bad, proven) -> None:
        self.origin, self.direction, self.inv_dz = float(origin), float(direction), inv_dz
        self.n_int, self.coef, self.bad, self.proven = int(n_int), coef, bad, bool(proven)
        self.cols = tuple(np.ascontiguousarray(coef[:, j]) for j in range(4))
        #: the coefficients as one flat sequence of Python floats (row i at 4i … 4i + 3)
        self.flat = memoryview(np.ascontiguousarray(coef)).cast("B").cast("d")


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
        self._end_values = (float(means[0]), float(means[-1]))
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
        self._coef_flat = memoryview(np.ascontiguousarray(coef)).cast("B").cast("d")
        # u = t·_mul − _off: position in the table, in intervals (one expression for the
        # array and the small-call paths, so both give bit-identical values).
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
        uniform in z = _octave(w); beyond `length`, the end value when `proven`.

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
                return _TailTable(
                    origin, direction, 1.0 / dz, n_int, coef, bad if bad.any() else None, proven
                )
            dz *= 0.5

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

    def _eval_tail(self, side: int, q: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """ŷ at scaled inputs q beyond one end, and a mask of those left to exact (None:
        none is)."""
        table = self._tails[side]
        # in intervals; _tail_position does the same steps for one number
        p = _octave(np.maximum((q - table.origin) * table.direction, 0.0) / self._step)
        p *= table.inv_dz
        beyond = p >= table.n_int
        i = np.minimum(p, table.n_int - 1).astype(np.intp)
        out = _horner(table.cols, i, np.clip(p - i, 0.0, 1.0))
        slow = None if table.bad is None else table.bad[i] & ~beyond
        if beyond.any():
            if table.proven:
                out[beyond] = self._end_values[side]  # past the proven tail length
            else:  # past the horizon
                slow = beyond if slow is None else slow | beyond
        return out, slow

    def _tail_position(self, side: int, q: float) -> float:
        """Where scaled input q falls in the tail table of `side`, in intervals: the
        steps of _eval_tail for one number."""
        table = self._tails[side]
        m, e = math.frexp(1.0 + max((q - table.origin) * table.direction, 0.0) / self._step)
        return (e + (2.0 * m - 2.0)) * table.inv_dz

    def __call__(self, t: Any, increasing: bool = False) -> np.ndarray:
        """ŷ(t) for a 1-D array of inputs in the model's input units. `increasing`: the
        caller guarantees the inputs finite and strictly increasing (a validated stream
        frame), so the range check reads the two ends instead of reducing the array."""
        if type(t) is not np.ndarray or t.dtype != np.float64:
            t = np.asarray(t, dtype=np.float64)
        if t.ndim != 1:
            raise ValueError(f"expected a 1-D array of inputs, got shape {t.shape}.")
        n = t.shape[0]
        if n == 0:
            return np.empty(0)
        if n <= SMALL_CALL:
            small = self.predict_list(t.tolist())
            if small is not None:
                return np.array(small)  # Python floats: float64
        u = t * self._mul
        u -= self._off
        if increasing:  # u = t·mul − off with mul > 0 keeps the order
            u_min, u_max = float(u[0]), float(u[-1])
        else:
            u_min, u_max = float(np.minimum.reduce(u)), float(np.maximum.reduce(u))
        if not (math.isfinite(u_min) and math.isfinite(u_max)):
            raise ValueError("inputs must be finite.")
        if u_min >= 0.0 and u_max < self._n_int:
            i = u.astype(np.intp)
            # Only the intervals these queries use need to have passed the check.
            if self._bad is None or not self._bad[i].any():
                return _horner(self._cols, i, u - i)
        elif u_min >= self._n_int or u_max < 0.0:  # all on one side: a long stream
            side = 0 if u_max < 0.0 else 1
            if self._clamp[side]:
                return np.full(n, self._end_values[side])
            table = self._tails[side]
            if table is not None:
                # the input nearest the table past the proven tail: all of them are
                near = float(np.minimum.reduce(t) if side else np.maximum.reduce(t))
                if table.proven and self._tail_position(side, near / self.scale) >= table.n_int:
                    return np.full(n, self._end_values[side])
                out, slow = self._eval_tail(side, t / self.scale)
                if slow is None or not slow.any():
                    return out
        i = np.clip(np.floor(u), 0, self._n_int - 1).astype(np.intp)
        out = _horner(self._cols, i, np.clip(u - i, 0.0, 1.0))
        left, right = u < 0.0, u >= self._n_int
        slow = np.zeros(n, dtype=bool)
        for side, mask in ((0, left), (1, right)):
            if not mask.any():
                continue
            if self._clamp[side]:
                out[mask] = self._end_values[side]
            elif self._tails[side] is not None:
                values, tail_slow = self._eval_tail(side, t[mask] / self.scale)
                out[mask] = values
                if tail_slow is not None:
                    slow[np.flatnonzero(mask)[tail_slow]] = True
            else:
                slow |= mask
        if self._bad is not None:
            slow |= self._bad[i] & ~left & ~right
        if slow.any():
            out[slow] = self.exact(t[slow])
        return out

    def predict_list(self, t: Sequence[float]) -> list[float] | None:
        """ŷ at a few inputs given as Python floats, computed in plain Python, where
        numpy's per-call cost would dominate (a stream's frame of ten samples). The same
        operations in the same order as the array path, so the same bits. None when an
        input needs more than the tables or an end value (an interval left exact, an input
        past the horizon, a non-finite input): then call the predictor with an array."""
        mul, off, n_int, bad = self._mul, self._off, self._n_int, self._bad
        coef = self._coef_flat
        out = []
        append = out.append
        # A frame's inputs mostly share an interval (the table's step is at most σ/16):
        # the interval whose coefficients c0 … c3 are held is [lo, lo + 1) in u, and an
        # input inside it is one Horner step (as _horner: s = u − i, then c0 + s(c1 + …)).
        lo = hi = 0.0  # none held yet
        for q in t:
            u = q * mul - off
            if not lo <= u < hi:
                if 0.0 <= u < n_int:  # so finite: NaN and ±inf fail the comparison
                    i = int(u)
                    if bad is not None and bad[i]:
                        return None
                    j = 4 * i
                    c0, c1, c2, c3 = coef[j], coef[j + 1], coef[j + 2], coef[j + 3]
                    lo, hi = float(i), i + 1.0
                elif not math.isfinite(u):
                    return None
                else:  # beyond the main table: _eval_tail's steps for one input (the
                    # clips are comparisons), so the same bits
                    side = 0 if u < 0.0 else 1
                    if self._clamp[side]:
                        append(self._end_values[side])
                        continue
                    table = self._tails[side]
                    if table is None:
                        return None
                    p = self._tail_position(side, q / self.scale)
                    if p >= table.n_int:
                        if not table.proven:
                            return None
                        append(self._end_values[side])
                        continue
                    k = int(p) if p < table.n_int - 1 else table.n_int - 1
                    if table.bad is not None and table.bad[k]:
                        return None
                    s = p - k
                    s = 0.0 if s < 0.0 else (1.0 if s > 1.0 else s)
                    c, j = table.flat, 4 * k
                    append(c[j] + s * (c[j + 1] + s * (c[j + 2] + s * c[j + 3])))
                    continue
            s = u - lo
            append(c0 + s * (c1 + s * (c2 + s * c3)))
        return out
