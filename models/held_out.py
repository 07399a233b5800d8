"""Exact held-out predictions of `models.grnn.LatticeCV` where its FFT cannot resolve them.

A held-out cell far from every training group (inside a block of a single run, several σ
from the other blocks; past the end of the shorter runs) has a denominator below the
rounding of the all-groups FFT sums. There the prediction is summed exactly, from the
sums of each training group j at the held-out group g's cells, combined in log space:

    ŷ = Σⱼ (Nⱼ − shiftⱼ·Dⱼ) e^λⱼ / Σⱼ Dⱼ e^λⱼ    over the fold's training groups j,

where (Nⱼ, Dⱼ, λⱼ) are group j's numerator and denominator with their log scale: the FFT
convolution of group j alone (λ = 0) where it is resolved (at least 1e-5 of what it
convolved, so that its rounding is 1e-11 of it), `models.kernels.lattice_sums` elsewhere.
A pair (j, g) depends on σ alone, not on which other groups train, so each σ computes it
once for every fold and nested level of the search, and a shifted target (anchoring) is
N − shift·D of the same sums.

With two features the kernel is separable. Along the lattice's longer axis, each line of a
group's cells across it is one such 1-D problem (its own 1-D FFT along the axis, or
`lattice_sums`); the lines are then combined in log space, each with its Gaussian factor
across. The line sums depend on the σ along the axis only, so a grid of σ pairs computes
them once per σ along it.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from models.kernels import convolve, gaussian_spectrum, lattice_sums, padded_shape, spectra

__all__ = ["HeldOutSums"]

# A group's own FFT sum counts as resolved above this fraction of what it convolved.
_FFT_RTOL = 1e-5
# A training group whose sums are below e^-80 of the nearer groups' at every cell is left
# out (the direct sums drop centres below e^-72 of the nearest).
_NEGLIGIBLE = 80.0


class HeldOutSums:
    """Exact held-out predictions on a 1-D or 2-D lattice from per-group sums.

    a, b: per-group lattice arrays (n_groups, cells) of centred Σ y and counts; shape:
    the lattice's shape; steps: its steps (scaled units); occ: each group's occupied cells.
    """

    def __init__(
        self, a: np.ndarray, b: np.ndarray, shape: tuple[int, ...], steps, occ: Sequence
    ) -> None:
        if len(shape) not in (1, 2):
            raise ValueError("HeldOutSums handles one or two features")
        self.shape = tuple(int(s) for s in shape)
        self.steps = np.asarray(steps, dtype=np.float64)
        self.along = int(np.argmax(self.shape))
        self.n_lines = 1 if len(self.shape) == 1 else self.shape[1 - self.along]
        n_groups = a.shape[0]
        self._a = self._lines(a)  # (groups, positions along, lines across)
        self._b = self._lines(b)
        self._line_totals = self._b.sum(axis=1)  # (groups, lines)
        self._lines_of = [np.flatnonzero(self._line_totals[g] > 0) for g in range(n_groups)]
        cells = [self._split(o) for o in occ]
        # per group: its distinct positions along, and each occupied cell's among them
        self._positions = [np.unique(pos) for pos, _ in cells]
        self._cell_pos = [
            np.searchsorted(p, pos) for p, (pos, _) in zip(self._positions, cells, strict=True)
        ]
        self._cell_line = [line for _, line in cells]
        self._occ = [np.asarray(o) for o in occ]
        # per group: its first and last position along, and log of its count (a bound on
        # its sums anywhere: count × the Gaussian of the distance to that extent)
        self._extent = [(int(p[0]), int(p[-1])) for p in self._positions]
        self._log_total = np.log(self._line_totals.sum(axis=1))
        self._spectra: np.ndarray | None = None  # of the lines along the axis, when needed
        self._conv: tuple | None = None  # (width, line convolutions of A, of B)
        self._width: float | None = None  # the width along the axis of `_pairs`
        self._pairs: dict[tuple[int, int], tuple[np.ndarray, ...]] = {}

    def _lines(self, arr: np.ndarray) -> np.ndarray:
        """Per-group flat lattice arrays as (groups, positions along, lines across)."""
        if len(self.shape) == 1:
            return arr.reshape(arr.shape[0], -1, 1)
        lattice = arr.reshape(arr.shape[0], *self.shape)
        return np.ascontiguousarray(lattice if self.along == 0 else lattice.transpose(0, 2, 1))

    def _split(self, cells: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(position along, line across) of flat lattice cells."""
        if len(self.shape) == 1:
            return cells, np.zeros(cells.shape[0], dtype=np.int64)
        idx = np.unravel_index(cells, self.shape)
        return idx[self.along], idx[1 - self.along]

    # ------------------------------------------------------------------ sums

    def _gap(self, group: int, target: int) -> int:
        """Distance along the axis between two groups' extents (0 when they overlap)."""
        (lo, hi), (t_lo, t_hi) = self._extent[group], self._extent[target]
        return max(lo - t_hi, t_lo - hi, 0)

    def _line_convolutions(self, width: float) -> tuple[np.ndarray, np.ndarray]:
        """Every group's lines convolved along the axis with the Gaussian of `width`
        lattice steps: (groups, positions, lines) for A and B."""
        n = self._a.shape[1]
        pad = padded_shape((n,))
        if self._spectra is None:
            stacked = np.stack([self._a, self._b]).transpose(0, 1, 3, 2)  # along: last axis
            self._spectra = spectra(stacked, pad)
        kernel = gaussian_spectrum((n,), pad, 1.0, width)
        out = convolve(self._spectra, kernel, pad, (n,)).transpose(0, 1, 3, 2)
        return out[0], out[1]

    def _convolved_lines(self, width: float) -> tuple[np.ndarray, np.ndarray]:
        if self._conv is None or self._conv[0] != width:
            self._conv = (width, *self._line_convolutions(width))
        return self._conv[1], self._conv[2]

    def _pair(self, width: float, source: int, target: int, convolved) -> tuple:
        """Group `source`'s prediction and log denominator at every position of group
        `target` (along the axis), per line of the source: (ratio, log_den, lines), each
        array (lines, positions)."""
        key = (source, target)
        if key not in self._pairs:
            ca, cb = self._convolved_lines(width) if convolved is None else convolved
            pos = self._positions[target]
            lines = self._lines_of[source]
            num = ca[source][np.ix_(pos, lines)].T.copy()
            den = cb[source][np.ix_(pos, lines)].T.copy()
            scale = np.zeros_like(den)
            for row, line in enumerate(lines):
                far = np.flatnonzero(den[row] < _FFT_RTOL * self._line_totals[source, line])
                if far.size:
                    centres = np.flatnonzero(self._b[source, :, line] > 0)
                    num[row, far], den[row, far], scale[row, far] = lattice_sums(
                        pos[far],
                        centres,
                        self._a[source, centres, line],
                        self._b[source, centres, line],
                        width,
                    )
            ratio = np.divide(num, den, out=num)
            log_den = np.log(den, out=den)
            log_den += scale
            self._pairs[key] = (ratio, log_den, lines)
        return self._pairs[key]

    def predict(
        self,
        sigma: np.ndarray,
        target: int,
        rows: np.ndarray,
        train: Sequence[int],
        shifts: np.ndarray | None,
        convolved: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> np.ndarray:
        """Centred predictions at some occupied cells of group `target` (`rows`: their
        indices among its occupied cells) from the groups `train`, with their targets
        shifted by `shifts`, at σ (scaled units, one per feature). `convolved`: with one
        feature, the groups' FFT sums at this σ (n_groups, cells), when the caller has
        them."""
        sig = np.broadcast_to(np.asarray(sigma, dtype=np.float64), (len(self.shape),))
        widths = sig / self.steps
        width = float(widths[self.along])
        if self._width != width:
            self._width, self._pairs = width, {}
        if convolved is not None and len(self.shape) == 1:
            ca, cb = convolved
            convolved = (ca[:, :, None], cb[:, :, None])
        pos_idx = self._cell_pos[target][rows]
        where = self._positions[target][pos_idx]
        values, log_w = [], []
        top = None  # the largest log weight so far, per cell
        for j in sorted(train, key=lambda g: self._gap(g, target)):
            if top is not None:  # skip a group too far to count anywhere (nearest first)
                lo, hi = self._extent[j]
                dist = np.maximum(np.maximum(lo - where, where - hi), 0) / width
                if np.all(self._log_total[j] - 0.5 * dist * dist < top - _NEGLIGIBLE):
                    continue
            ratio, log_den, lines = self._pair(width, j, target, convolved)
            value, weight = ratio[:, pos_idx], log_den[:, pos_idx]
            if shifts is not None:
                value -= float(shifts[j])
            if len(self.shape) == 2:  # each line's Gaussian across the axis
                q_line = self._cell_line[target][rows]
                offset = (q_line[None, :] - lines[:, None]) / float(widths[1 - self.along])
                weight -= 0.5 * offset * offset
            values.append(value)
            log_w.append(weight)
            nearest = weight.max(axis=0)
            top = nearest if top is None else np.maximum(top, nearest)
        values, weights = np.concatenate(values), np.concatenate(log_w)
        weights -= weights.max(axis=0)
        np.exp(weights, out=weights)
        return np.einsum("ij,ij->j", values, weights) / weights.sum(axis=0)
