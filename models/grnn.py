"""General regression neural network (Specht 1991), docs/method.md §6.

``GRNN`` is the Nadaraya–Watson estimator with a Gaussian kernel::

    ŷ(x) = Σᵢ Aᵢ kᵢ(x) / Σᵢ Bᵢ kᵢ(x),   kᵢ(x) = exp(−Σⱼ ((x − xᵢ)ⱼ/sⱼ)² / 2σⱼ²)

with s the per-feature scales fixed at fit time and one σ per feature (scaled units). In
the plain form every training sample is a pattern (Aᵢ = yᵢ, Bᵢ = 1); in Specht's clustered
form the patterns are the non-empty cells of a regular grid (step h per feature, in scaled
units, aligned at the per-feature minimum), Aᵢ = Σ y and Bᵢ = count of the samples in
cell i. The exact sums are `models.kernels`; the streaming table is
`models.fast_predictor`.

Clustered-form error bound
--------------------------
Moving every pattern xᵢ to its cell centre cᵢ moves it by at most δ = ½‖h/σ‖ (Euclidean
norm over the features, in units of σ). The log-weight of pattern i at a query x changes
by εᵢ = (‖x − cᵢ‖² − ‖x − xᵢ‖²)/2 (distances in units of σ), and |εᵢ| ≤ δ(2rᵢ + δ)/2
with rᵢ = ‖x − xᵢ‖. A weighted mean of values spread over a range R_y whose weights are
all multiplied by factors in [e^−ε, e^ε] moves by at most R_y·tanh(ε/2) (the worst case
is two values with equal weight, one scaled up and one down). Hence, for every query x,

    |ŷ_clustered(x) − ŷ_exact(x)| ≤ R_y · tanh(δ(2D + δ) / 4)

where R_y = max y − min y and D = maxᵢ ‖x − xᵢ‖ (for queries inside the data's bounding
box, the diagonal of that box). To first order this is R_y·(h/σ)·(D/σ)/4 in 1-D, so it
vanishes linearly in h. When every input already lies on a grid point (several 1 Hz runs
on t = 0, 1, 2, …) the clustered form is exact (``exact_ = True``).

σ selection
-----------
``sigma="auto"`` scores a log-spaced grid of σ (one grid per feature; their product with
several features) by leave-one-group-out cross-validation (contiguous blocks in time when
there are fewer than two groups; never leave-one-sample-out). A fold's error is the RMS
of its held-out residuals. The one-standard-error rule then takes the flattest σ (the
largest; with several features, the largest geometric mean) whose mean fold error lies
within one standard error (over folds) of the minimum: a shape that is 1 % better than the
flat model is noise, and costs more than it gains on a new power-on.

`LatticeCV` does the scoring. The inputs are binned once on a dense lattice; per group,
the kernel sums at every cell are a separable Gaussian convolution of that group's A and B
arrays, evaluated with FFTs whose spectra are computed once. Any training subset's sums
are then the all-groups sums minus those of the groups left out, so one pass over the σ
grid scores every fold of every nested cross-validation (`models.selection`). Cells where
a held-out denominator is too small for the FFT's rounding (a block of a single run,
several σ from the other blocks) are recomputed exactly, from each training group's own
sums combined in log space (`models.held_out`).
"""

from __future__ import annotations

import copy
import math
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
from scipy.spatial import cKDTree
from sklearn.base import BaseEstimator, RegressorMixin
from sklearn.utils.validation import check_is_fitted, validate_data

from models.fast_predictor import FastPredictor
from models.held_out import HeldOutSums
from models.kernels import (
    convolve,
    gaussian_spectrum,
    nw,
    padded_shape,
    spectra,
)

__all__ = [
    "GRNN",
    "LatticeCV",
    "choose_sigma",
    "cv_steps",
    "sigma_bounds",
    "sigma_grid",
    "sigma_lattice",
]

# Above this many samples clustered="auto" always uses the clustered form.
_AUTO_CLUSTER_MIN = 4096
# Relative tolerance (in grid steps) under which an input counts as lying on the grid.
_ON_GRID_RTOL = 1e-7
# A held-out denominator below this fraction of the training count is recomputed
# directly rather than trusted from the FFT (whose error is ~1e-16 of the total).
_FFT_DEN_RTOL = 1e-5
# Lattice points of the σ search with several features (a 2-D FFT per σ and group).
_MAX_CV_CELLS_MULTI = 16384
# σ values per feature of the search grid with several features (their product is
# searched).
_N_SIGMAS_MULTI = 10
# Centres farther than this many σ (after the nearest) are dropped from a direct sum.
_CUTOFF = 12.0


# ------------------------------------------------------------------------------ grid


def _median_spacing(col: np.ndarray) -> float | None:
    """Median positive spacing of the sorted unique values (None for a constant)."""
    u = np.unique(col)
    if u.shape[0] < 2:
        return None
    return float(np.median(np.diff(u)))


def _lattice_shape(span: np.ndarray, h: np.ndarray) -> np.ndarray:
    """Number of grid points per feature for centres at min + k·h covering the span."""
    return np.rint(span / h).astype(np.int64) + 1


def _cap_steps(span: np.ndarray, h0: np.ndarray, max_cells: int) -> np.ndarray:
    """Steps h_j = max(h0_j, H) with the smallest common H for which the lattice has at
    most ``max_cells`` points.

    A common floor H (rather than one factor for all features) keeps the grid as
    isotropic as possible in scaled units, which is what the error bound depends on, and
    leaves a feature whose own spacing is already coarse (t of 1 Hz runs) untouched.
    """
    h0 = np.asarray(h0, dtype=np.float64)
    active = span > 0

    def cells(steps: np.ndarray) -> float:
        return float(np.prod(_lattice_shape(span, steps).astype(np.float64)))

    if not active.any() or cells(h0) <= max_cells:
        return h0.copy()
    lo, hi = float(np.min(h0[active])), float(np.max(span[active]))
    for _ in range(100):  # bisection on log H
        mid = math.sqrt(lo * hi)
        if cells(np.where(active, np.maximum(h0, mid), h0)) <= max_cells:
            hi = mid
        else:
            lo = mid
        if hi / lo < 1.0 + 1e-9:
            break
    h = np.where(active, np.maximum(h0, hi), h0)
    # Snap coarsened steps so the span is a whole number of them (never more cells).
    coarse = active & (h > h0)
    h[coarse] = span[coarse] / np.maximum(1.0, np.floor(span[coarse] / h[coarse]))
    while cells(h) > max_cells:  # rounding guard
        h[coarse] *= 1.0 + 1e-6
    return h


def _auto_steps(xs: np.ndarray, max_cells: int) -> tuple[np.ndarray, np.ndarray]:
    """Automatic grid step per feature and the median spacings (scaled units).

    The step is the median positive spacing of the unique inputs, snapped so that the
    span is a whole number of steps (inputs on a regular grid then land exactly on grid
    points), then coarsened so the lattice has at most ``max_cells`` points.
    """
    span = xs.max(axis=0) - xs.min(axis=0)
    d = xs.shape[1]
    h = np.ones(d)
    spacing = np.full(d, np.nan)
    for j in range(d):
        s = _median_spacing(xs[:, j])
        if s is None:
            continue
        spacing[j] = s
        h[j] = span[j] / max(1.0, float(np.rint(span[j] / s)))
    return _cap_steps(span, h, max_cells), spacing


def _cell_indices(xs: np.ndarray, x0: np.ndarray, h: np.ndarray, shape: np.ndarray) -> np.ndarray:
    """Nearest grid point index per sample and feature, shape (n, d)."""
    idx = np.rint((xs - x0) / h).astype(np.int64)
    np.clip(idx, 0, shape - 1, out=idx)
    return idx


def _on_grid(xs: np.ndarray, x0: np.ndarray, h: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """Per feature: True when every input coincides with its grid point."""
    return np.array(
        [
            not np.any(np.abs(xs[:, j] - (x0[j] + idx[:, j] * h[j])) > _ON_GRID_RTOL * h[j])
            for j in range(xs.shape[1])
        ]
    )


def sigma_bounds(xs: np.ndarray, max_cells: int = 65536) -> list[tuple[float, float]]:
    """Per feature, the range the σ search spans (scaled units): from 2× the typical
    spacing (or the clustered grid step if larger) to 100× the span, and at least a
    decade."""
    h, spacing = _auto_steps(xs, max_cells)
    span = xs.max(axis=0) - xs.min(axis=0)
    bounds = []
    for j in range(xs.shape[1]):
        if span[j] > 0:
            typ = 0.0 if np.isnan(spacing[j]) else float(spacing[j])
            lo, hi = 2.0 * max(typ, float(h[j])), 100.0 * float(span[j])
        else:
            lo, hi = 1.0, 100.0
        bounds.append((lo, max(hi, 10.0 * lo)))
    return bounds


def _product(axes: Sequence[np.ndarray]) -> np.ndarray:
    mesh = np.meshgrid(*axes, indexing="ij")
    return np.stack([m.reshape(-1) for m in mesh], axis=1)


def sigma_grid(xs: np.ndarray, n_sigmas: int = 48, max_cells: int = 65536) -> np.ndarray:
    """The automatic σ grid (n_points, n_features), scaled units: per feature,
    `n_sigmas` log-spaced values over `sigma_bounds`; with several features, the product
    of `_N_SIGMAS_MULTI` values per feature."""
    count = int(n_sigmas) if xs.shape[1] == 1 else _N_SIGMAS_MULTI
    return _product([np.geomspace(lo, hi, count) for lo, hi in sigma_bounds(xs, max_cells)])


#: Points per decade of `sigma_lattice`: one feature (a factor 1.26 between neighbours),
#: and each of several (a factor 3.2).
LATTICE_PER_DECADE = (10, 2)


def sigma_lattice(xs: np.ndarray, max_cells: int = 65536) -> np.ndarray:
    """The σ grid of `sigma_bounds` on a lattice common to every data set: per feature,
    the values 10^(k/m) (m = LATTICE_PER_DECADE) from the last at or below the lower bound
    to the first at or above the upper one. Grids of different training sets (the folds
    of a nested cross-validation) then share their σ values, and one pass over their
    union scores every fold."""
    m = LATTICE_PER_DECADE[0 if xs.shape[1] == 1 else 1]
    axes = []
    for lo, hi in sigma_bounds(xs, max_cells):
        k = np.arange(
            math.floor(math.log10(lo) * m + 1e-9), math.ceil(math.log10(hi) * m - 1e-9) + 1
        )
        axes.append(10.0 ** (k / m))
    return _product(axes)


def cv_steps(xs: np.ndarray, sigma_min: np.ndarray, max_cells: int = 65536) -> np.ndarray:
    """Lattice steps of the σ search (scaled units). A feature whose inputs lie on their
    grid keeps its step (the binning is exact); otherwise a finer step keeps the binning
    error of the σ curve small: h/4, but no finer than σ_min/8 (enough against the
    narrowest kernel). Capped at `max_cells` points (fewer with several features)."""
    h, _ = _auto_steps(xs, max_cells)
    x0 = xs.min(axis=0)
    span = xs.max(axis=0) - x0
    idx = _cell_indices(xs, x0, h, _lattice_shape(span, h))
    on_grid = _on_grid(xs, x0, h, idx)
    fine = np.maximum(h / 4.0, np.asarray(sigma_min, dtype=np.float64) / 8.0)
    steps = np.where(on_grid | (span == 0), h, fine)
    cap = max_cells if xs.shape[1] == 1 else min(max_cells, _MAX_CV_CELLS_MULTI)
    return _cap_steps(span, steps, cap)


def choose_sigma(grid: np.ndarray, fold_errors: np.ndarray, rule: str = "one_se") -> int:
    """Index of the chosen row of `grid` (n_points, n_features) from its fold errors
    (n_points, n_folds; NaN for folds not scored).

    "min": the lowest mean error. "one_se": the flattest σ (largest geometric mean over the
    features) whose mean error is within one standard error (over folds) of the minimum.
    """
    mean = np.nanmean(fold_errors, axis=1)
    best = int(np.nanargmin(mean))
    if rule == "min":
        return best
    scored = fold_errors[best][np.isfinite(fold_errors[best])]
    se = float(np.std(scored, ddof=1) / math.sqrt(scored.size)) if scored.size > 1 else 0.0
    within = np.flatnonzero(mean <= mean[best] + se)
    flatness = np.log(grid[within]).sum(axis=1)
    return int(within[int(np.argmax(flatness))])


# ------------------------------------------------------------------------- CV engine


class LatticeCV:
    """Cross-validated errors of GRNNs on one binned lattice, for any σ and any training
    subset of the groups at once.

    xs (n, d): scaled inputs; y (n,): targets; groups (n,): labels 0 … n_groups − 1;
    steps (d,): lattice steps (scaled units, see `cv_steps`).

    Per group g the lattice holds A_g (Σ y per cell) and B_g (counts). At a σ, the sums of
    the groups' convolutions are the GRNN of any subset evaluated at every cell. With
    `shifts`, group g's targets are taken as y − shifts[g] (each run relative to its own
    turn-on offset): A_g − shifts[g]·B_g, so shifted targets cost nothing more.
    `scored` (n,) bool: the samples a group's fold error is taken over (all by default);
    every sample trains.
    """

    def __init__(
        self,
        xs: np.ndarray,
        y: np.ndarray,
        groups: np.ndarray,
        n_groups: int,
        steps,
        scored: np.ndarray | None = None,
    ) -> None:
        xs = np.asarray(xs, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        groups = np.asarray(groups, dtype=np.int64)
        n, d = xs.shape
        self.d, self.n_groups = d, int(n_groups)
        self.x0 = xs.min(axis=0)
        self.steps = np.broadcast_to(np.asarray(steps, dtype=np.float64), (d,)).copy()
        self.shape = tuple(int(s) for s in _lattice_shape(xs.max(axis=0) - self.x0, self.steps))
        m = int(np.prod(self.shape))
        idx = _cell_indices(xs, self.x0, self.steps, np.asarray(self.shape))
        flat = np.ravel_multi_index(tuple(idx.T), self.shape) if d > 1 else idx[:, 0]
        del idx
        key = groups * m + flat
        self._key = key.astype(np.int32) if self.n_groups * m < 2**31 else key
        self._groups = groups.astype(np.int32)  # small: a job holds millions of samples
        b = np.bincount(key, minlength=self.n_groups * m).reshape(self.n_groups, m)
        del key
        self.b = b.astype(np.float64)
        self.count = np.bincount(groups, minlength=self.n_groups).astype(np.float64)
        self.occ = [np.flatnonzero(self.b[g] > 0) for g in range(self.n_groups)]
        self._scored = None if scored is None else np.asarray(scored, dtype=bool)
        self._take = [slice(None) if o.shape[0] == m else o for o in self.occ]
        self.b_occ = [self.b[g, o] for g, o in enumerate(self.occ)]
        # each sample's position among its group's occupied cells (to map predictions)
        self._sample_cell = np.empty(n, dtype=np.int32)
        self._members = [np.flatnonzero(groups == g).astype(np.int32) for g in range(self.n_groups)]
        for g, rows in enumerate(self._members):
            self._sample_cell[rows] = np.searchsorted(self.occ[g], flat[rows])
        # The FFTs run over the lattice's axes shortest first: the real transform, over
        # the last axis, then runs along the longest (thousands of transforms of length
        # 3 along a short last axis cost more than the data).
        self._fft_order = [int(j) for j in np.argsort(self.shape, kind="stable")]
        self._fft_back = [int(j) for j in np.argsort(self._fft_order)]
        self._fft_shape = tuple(self.shape[j] for j in self._fft_order)
        self._fft_steps = self.steps[self._fft_order]
        self.pad = padded_shape(self._fft_shape)
        self._fb = self._spectra(self.b)
        self._set_targets(y)

    def _set_targets(self, y: np.ndarray) -> None:
        """The per-group Σ y lattices of targets `y` and their spectra."""
        y = np.asarray(y, dtype=np.float64)
        m = self.b.shape[1]
        self.y_mean = float(y.mean())
        yc = y - self.y_mean  # prediction is shift-invariant; centring reduces FFT error
        a = np.bincount(self._key, weights=yc, minlength=self.n_groups * m)
        self.a = a.reshape(self.n_groups, m)
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = np.where(self.b > 0, self.a / self.b, 0.0)
        self.mean_occ = [mean[g, o] for g, o in enumerate(self.occ)]
        if self._scored is not None:
            self._score_sums(yc)
        resid = mean.reshape(-1)[self._key]  # in place: a job holds millions of samples
        np.subtract(yc, resid, out=resid)
        del yc
        resid *= resid
        self.ss_within = np.bincount(self._groups, weights=resid, minlength=self.n_groups)
        if self._scored is None:  # a fold's error is over all its samples
            self.score_count, self.score_ss = self.count, self.ss_within
            self.score_b_occ, self.score_mean_occ = self.b_occ, self.mean_occ
        self._fa = self._spectra(self.a)
        self._cached = None
        self._exact: HeldOutSums | None = None  # built at the first cell that needs it

    def _score_sums(self, yc: np.ndarray) -> None:
        """What `fold_errors` sums over: each group's scored samples per occupied cell
        (their count and mean target) and their spread within the cells."""
        m = self.b.shape[1]
        key, groups, y = self._key[self._scored], self._groups[self._scored], yc[self._scored]
        b = np.bincount(key, minlength=self.n_groups * m).reshape(self.n_groups, m)
        a = np.bincount(key, weights=y, minlength=self.n_groups * m).reshape(self.n_groups, m)
        mean = np.divide(a, b, out=np.zeros_like(a), where=b > 0)
        self.score_count = np.bincount(groups, minlength=self.n_groups).astype(np.float64)
        self.score_ss = np.bincount(
            groups, weights=(y - mean.reshape(-1)[key]) ** 2, minlength=self.n_groups
        )
        self.score_b_occ = [b[g, o].astype(np.float64) for g, o in enumerate(self.occ)]
        self.score_mean_occ = [mean[g, o] for g, o in enumerate(self.occ)]

    def _spectra(self, arrays: np.ndarray) -> np.ndarray:
        """Spectra of per-group lattice arrays (n_groups, cells), axes in FFT order."""
        lattice = arrays.reshape(self.n_groups, *self.shape)
        return spectra(lattice.transpose(0, *(1 + j for j in self._fft_order)), self.pad)

    def _convolve(self, spectra_: np.ndarray, kernel: np.ndarray) -> np.ndarray:
        """Per-group convolutions (n_groups, cells) in the lattice's own axis order."""
        out = convolve(spectra_, kernel, self.pad, self._fft_shape)
        if self.d > 1:
            out = out.transpose(0, *(1 + j for j in self._fft_back))
        return out.reshape(self.n_groups, -1)

    def retarget(self, y: np.ndarray) -> LatticeCV:
        """The same lattice and groups with other targets (one pass over the samples)."""
        other = copy.copy(self)
        other._set_targets(y)
        return other

    # ------------------------------------------------------------- sums

    def _convolved(self, sigma) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Per group, the convolutions of A and B at σ (n_groups, cells), and their sums
        over the groups; cached for the last σ (a pass over the σ grid asks for each σ
        many times in a row)."""
        key = tuple(np.broadcast_to(np.asarray(sigma, dtype=np.float64), (self.d,)))
        if self._cached is None or self._cached[0] != key:
            widths = [key[j] for j in self._fft_order]
            kernel = gaussian_spectrum(self._fft_shape, self.pad, self._fft_steps, widths)
            ca, cb = self._convolve(self._fa, kernel), self._convolve(self._fb, kernel)
            self._cached = (key, ca, cb, ca.sum(axis=0), cb.sum(axis=0))
        return self._cached[1:]

    def _training(self, held_out: int, excluded: Iterable[int]) -> list[int]:
        out = {held_out, *excluded}
        return [g for g in range(self.n_groups) if g not in out]

    def _training_sums(
        self, sigma, excluded: Sequence[int], shifts: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Numerator and denominator at every cell from every group but `excluded` (the
        all-groups sums minus theirs), with the groups' targets shifted by `shifts`."""
        ca, cb, ta, tb = self._convolved(sigma)
        excluded = list(excluded)
        num = ta - ca[excluded].sum(axis=0)
        den = tb - cb[excluded].sum(axis=0)
        if shifts is not None:
            shifted = np.asarray(shifts, dtype=np.float64)
            num -= shifted @ cb - shifted[excluded] @ cb[excluded]
        return num, den

    def _held_out_sums(
        self,
        sigma,
        held_out: int,
        excluded: Sequence[int],
        shifts: np.ndarray | None,
        sums: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> np.ndarray:
        """ŷ (centred, in the shifted target's units) at the held-out group's occupied
        cells, from the groups not held out or excluded. `sums`: `_training_sums` of
        `excluded`, when the caller has them."""
        ca, cb, _, _ = self._convolved(sigma)
        if sums is None:
            sums = self._training_sums(sigma, excluded, shifts)
        num_all, den_all = sums
        occ = self.occ[held_out]
        take = self._take[held_out]  # a slice (no gather) when every cell is occupied
        cb_g = cb[held_out, take]
        # in place: these arrays span the whole lattice, and a fold is scored many times
        num = np.subtract(num_all[take], ca[held_out, take])
        den = np.subtract(den_all[take], cb_g)
        if shifts is not None:
            num += float(shifts[held_out]) * cb_g
        tau = _FFT_DEN_RTOL * float(self.count[self._training(held_out, excluded)].sum())
        bad = den < tau
        if not bad.any():
            return np.divide(num, den, out=num)
        pred = np.empty(occ.shape[0])
        good = ~bad
        pred[good] = num[good] / den[good]
        train = self._training(held_out, excluded)
        pred[bad] = self._direct(sigma, held_out, np.flatnonzero(bad), train, shifts)
        return pred

    def _positions(self, cells: np.ndarray) -> np.ndarray:
        """Scaled positions (k, d) of flat lattice cells."""
        idx = np.stack(np.unravel_index(cells, self.shape), axis=1)
        return self.x0[None, :] + idx * self.steps[None, :]

    def _direct(
        self, sigma, held_out: int, rows: np.ndarray, train: list[int], shifts
    ) -> np.ndarray:
        """Exact held-out predictions at some of the held-out group's occupied cells
        (`rows`: their indices among them), where the FFT's rounding would show."""
        if self.d <= 2:
            if self._exact is None:
                self._exact = HeldOutSums(self.a, self.b, self.shape, self.steps, self.occ)
            convolved = self._convolved(sigma)[:2] if self.d == 1 else None
            return self._exact.predict(sigma, held_out, rows, train, shifts, convolved)
        cells = self.occ[held_out][rows]
        a = self.a[train].copy()
        if shifts is not None:
            a -= shifts[train][:, None] * self.b[train]
        a, b = a.sum(axis=0), self.b[train].sum(axis=0)
        src = np.flatnonzero(b > 0)
        sig = np.broadcast_to(np.asarray(sigma, dtype=np.float64), (self.d,))
        q, c = self._positions(cells), self._positions(src)
        return _nw_near(q / sig, c / sig, a[src], b[src])

    # ------------------------------------------------------------ public

    def fold_errors(
        self, sigma, excluded: Sequence[int] = (), shifts: np.ndarray | None = None
    ) -> np.ndarray:
        """RMS of each group's held-out residuals (n_groups,) over its scored samples,
        each trained on every group but itself and `excluded`; NaN for the excluded
        groups."""
        out = np.full(self.n_groups, np.nan)
        sums = self._training_sums(sigma, excluded, shifts)
        for g in range(self.n_groups):
            if g in excluded:
                continue
            if not self._training(g, excluded):
                raise ValueError("no group left to train on")
            r = self._held_out_sums(sigma, g, excluded, shifts, sums)
            np.subtract(self.score_mean_occ[g], r, out=r)  # residuals, in place
            if shifts is not None:
                r -= shifts[g]
            r *= r
            total = _dot(self.score_b_occ[g], r) + self.score_ss[g]
            out[g] = math.sqrt(total / self.score_count[g])
        return out

    def predict_at(
        self,
        sigma,
        group: int,
        rows: np.ndarray | slice,
        train: Sequence[int],
        shifts: np.ndarray | None = None,
    ) -> np.ndarray:
        """Predictions (y units, of y − shifts[g] with shifts) at samples `rows` (positions
        within `group`'s samples, in input order) from the sums of the groups `train`
        alone; `group` may be one of them (an in-sample prediction, at its cells). Only
        the cells asked for are summed, so a few samples cost little."""
        ca, cb, ta, tb = self._convolved(sigma)
        positions = self._sample_cell[self._members[group][rows]]
        unique, back = np.unique(positions, return_inverse=True)
        cells = self.occ[group][unique]
        train = list(train)
        excluded = [g for g in range(self.n_groups) if g not in set(train)]
        num = ta[cells] - ca[np.ix_(excluded, cells)].sum(axis=0)
        den = tb[cells] - cb[np.ix_(excluded, cells)].sum(axis=0)
        if shifts is not None:
            shifted = np.asarray(shifts, dtype=np.float64)
            num -= shifted[train] @ cb[np.ix_(train, cells)]
        tau = _FFT_DEN_RTOL * float(self.count[train].sum())
        good = den >= tau
        pred = np.empty(cells.shape[0])
        pred[good] = num[good] / den[good]
        if not good.all():
            shifted = None if shifts is None else np.asarray(shifts, dtype=np.float64)
            pred[~good] = self._direct(sigma, group, unique[~good], train, shifted)
        return pred[back] + self.y_mean

    def predict_group(
        self, sigma, held_out: int, excluded: Sequence[int] = (), shifts: np.ndarray | None = None
    ) -> np.ndarray:
        """Predictions (y units, of y − shifts[g] with shifts) at the held-out group's
        samples, in their input order, each at its lattice cell."""
        pred = self._held_out_sums(sigma, held_out, excluded, shifts)
        return pred[self._sample_cell[self._members[held_out]]] + self.y_mean

    def curve(self, grid: np.ndarray, excluded: Sequence[int] = (), shifts=None) -> np.ndarray:
        """fold_errors for every row of `grid`: (n_points, n_groups)."""
        return np.array([self.fold_errors(s, excluded, shifts) for s in grid])


def _dot(u: np.ndarray, v: np.ndarray) -> float:
    """u · v: np.dot, but einsum past OpenBLAS's single-threaded size (10,000), where it
    threads the dot and waking its threads on two busy cores costs more than the sum."""
    return float(np.dot(u, v)) if u.shape[0] <= 10_000 else float(np.einsum("i,i->", u, v))


def _nw_near(q: np.ndarray, c: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Exact NW with σ = 1 (inputs divided by σ) over the centres that matter: those
    within sqrt(d0² + 12²) of each query, d0 the distance to its nearest centre (every
    other weight is below e^-72 of the nearest's)."""
    tree = cKDTree(c)
    k = min(c.shape[0], 256)
    dist, idx = tree.query(q, k=k)
    dist, idx = dist.reshape(q.shape[0], k), idx.reshape(q.shape[0], k)
    d0 = dist[:, :1]
    w = np.exp(-0.5 * (dist - d0) * (dist + d0))
    out = (w * a[idx]).sum(axis=1) / (w * b[idx]).sum(axis=1)
    # queries whose k nearest do not reach past the cut: all centres within it
    short = (dist[:, -1] - d0[:, 0]) * (dist[:, -1] + d0[:, 0]) < _CUTOFF * _CUTOFF
    if k < c.shape[0] and short.any():
        for i in np.flatnonzero(short):
            reach = math.sqrt(d0[i, 0] ** 2 + _CUTOFF * _CUTOFF)
            near = np.asarray(tree.query_ball_point(q[i], reach), dtype=np.intp)
            r2 = np.einsum("ij,ij->i", c[near] - q[i], c[near] - q[i])
            wi = np.exp(np.minimum(-0.5 * (r2 - d0[i, 0] ** 2), 0.0))
            out[i] = np.dot(wi, a[near]) / np.dot(wi, b[near])
    return out


# -------------------------------------------------------------------------- estimator


def _as_step_vector(value: Any, d: int, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64).reshape(-1)
    if arr.shape[0] == 1:
        arr = np.repeat(arr, d)
    if arr.shape[0] != d:
        raise ValueError(f"{name} must be a scalar or have one value per feature ({d}).")
    if not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise ValueError(f"{name} must be finite and > 0, got {value!r}.")
    return arr


def fold_labels(groups: Any, n: int, n_blocks: int) -> tuple[np.ndarray, int, str]:
    """Fold label per sample: the groups when there are at least two, else `n_blocks`
    contiguous blocks in sample order. Returns (labels, n_folds, scheme)."""
    if groups is not None:
        g = np.asarray(groups)
        if g.ndim != 1 or g.shape[0] != n:
            raise ValueError(
                f"groups must be 1-D with one label per sample ({n}), got shape {g.shape}."
            )
        _, codes = np.unique(g, return_inverse=True)
        n_groups = int(codes.max()) + 1 if n else 0
        if n_groups >= 2:
            return codes.astype(np.int64), n_groups, "leave-one-group-out"
    k = int(n_blocks)
    if n < 2 * k:
        raise ValueError(
            f"sigma='auto' needs at least 2 distinct groups, or at least {2 * k} samples "
            f"for {k} contiguous blocks; got {n} samples."
        )
    return (np.arange(n, dtype=np.int64) * k) // n, k, "blocked-k"


class GRNN(RegressorMixin, BaseEstimator):
    """Specht's general regression neural network (Gaussian Nadaraya–Watson).

    Parameters
    ----------
    sigma : float, sequence of float, or "auto"
        Kernel width in scaled units (physical units with the default scales): one value,
        or one per feature; "auto" selects it by cross-validation (module docstring).
    feature_scales : sequence of float or None
        Each feature is divided by its scale before the kernel (None: all 1.0).
    clustered : bool or "auto"
        Use Specht's clustered form (grid centres with A = Σy, B = count). "auto": when
        n_samples > 4096 or when clustering is exact (inputs lie on the grid).
    grid_step : float, sequence of float or None
        Grid step per feature in scaled units; None chooses it automatically (median
        positive spacing of the unique inputs, coarsened to at most ``max_cells``
        lattice points).
    sigma_grid : array-like or None
        Candidate σ values for "auto": (n_points,) with one feature, or (n_points,
        n_features); None: `sigma_grid(xs, n_sigmas)`.
    n_sigmas : int
        Size of the automatic σ grid with one feature.
    sigma_rule : "one_se" or "min"
        How "auto" chooses from the CV curve (`choose_sigma`).
    n_blocks : int
        Number of contiguous folds used when fewer than two groups are given.
    max_cells : int
        Cap on the number of lattice points of the automatic grid.

    Attributes
    ----------
    sigma_ : float, or ndarray (n_features,) with several features
        Kernel width used (scaled units).
    scales_ : ndarray (n_features,)
    n_features_in_ : int
    centres_ : ndarray (n_centres, n_features)
        Scaled pattern positions (sorted for one feature).
    A_, B_ : ndarray (n_centres,)
        Σy and sample count per centre.
    exact_ : bool
        True when the patterns are the training inputs themselves (no approximation).
    grid_step_ : ndarray (n_features,) or None
        Grid step of the clustered form (scaled units), None when not clustered.
    X_min_, X_max_ : ndarray (n_features,)
        Training range per feature, in input (unscaled) units.
    cv_sigmas_ : ndarray
        The σ values scored, (n_points,) with one feature or (n_points, n_features);
        empty for a fixed σ.
    cv_errors_, cv_fold_errors_ : ndarray
        Mean fold error (RMS of held-out residuals) per σ, and each fold's error
        (n_points, n_folds).
    cv_scheme_ : str
        "leave-one-group-out", "blocked-k" or "none".
    """

    def __init__(
        self,
        sigma: float | Sequence[float] | str = "auto",
        feature_scales: Sequence[float] | None = None,
        clustered: bool | str = "auto",
        grid_step: float | Sequence[float] | None = None,
        sigma_grid: Sequence[float] | None = None,
        n_sigmas: int = 48,
        sigma_rule: str = "one_se",
        n_blocks: int = 5,
        max_cells: int = 65536,
    ) -> None:
        self.sigma = sigma
        self.feature_scales = feature_scales
        self.clustered = clustered
        self.grid_step = grid_step
        self.sigma_grid = sigma_grid
        self.n_sigmas = n_sigmas
        self.sigma_rule = sigma_rule
        self.n_blocks = n_blocks
        self.max_cells = max_cells

    # ---------------------------------------------------------------- validation

    def _check_params(self, d: int) -> np.ndarray | None:
        """The fixed σ per feature, or None for "auto"."""
        if isinstance(self.sigma, str):
            if self.sigma != "auto":
                raise ValueError(f"sigma must be a positive float or 'auto', got {self.sigma!r}.")
            fixed = None
        else:
            try:
                fixed = _as_step_vector(self.sigma, d, "sigma")
            except (TypeError, ValueError) as exc:
                raise ValueError(f"sigma must be finite and > 0, got {self.sigma!r}.") from exc
        if self.clustered not in ("auto", True, False):
            raise ValueError(f"clustered must be True, False or 'auto', got {self.clustered!r}.")
        if int(self.n_sigmas) < 2:
            raise ValueError(f"n_sigmas must be >= 2, got {self.n_sigmas!r}.")
        if self.sigma_rule not in ("one_se", "min"):
            raise ValueError(f"sigma_rule must be 'one_se' or 'min', got {self.sigma_rule!r}.")
        if int(self.n_blocks) < 2:
            raise ValueError(f"n_blocks must be >= 2, got {self.n_blocks!r}.")
        if int(self.max_cells) < 2:
            raise ValueError(f"max_cells must be >= 2, got {self.max_cells!r}.")
        return fixed

    # ----------------------------------------------------------------------- fit

    def fit(self, X: Any, y: Any, groups: Any = None) -> GRNN:
        """Fit the patterns (and select σ when ``sigma="auto"``).

        X : array (n_samples, n_features); y : array (n_samples,);
        groups : optional run label per sample for leave-one-group-out σ selection.
        """
        X, y = validate_data(self, X, y, dtype=np.float64, y_numeric=True)
        n, d = X.shape
        fixed = self._check_params(d)
        if self.feature_scales is None:
            scales = np.ones(d)
        else:
            scales = _as_step_vector(self.feature_scales, d, "feature_scales")
        xs = X / scales

        if fixed is None:
            folds, n_folds, scheme = fold_labels(groups, n, int(self.n_blocks))
            grid = self._sigma_candidates(xs)
            cv = LatticeCV(xs, y, folds, n_folds, cv_steps(xs, grid.min(axis=0), self.max_cells))
            fold_errors = cv.curve(grid)
            sig = grid[choose_sigma(grid, fold_errors, self.sigma_rule)]
            cv_s = grid[:, 0] if d == 1 else grid
            cv_e = np.nanmean(fold_errors, axis=1)
        else:
            sig, scheme = fixed, "none"
            cv_s, cv_e, fold_errors = np.empty(0), np.empty(0), np.empty((0, 0))

        x0 = xs.min(axis=0)
        span = xs.max(axis=0) - x0
        if self.grid_step is None:
            h, _ = _auto_steps(xs, int(self.max_cells))
        else:
            h = _as_step_vector(self.grid_step, d, "grid_step")
        shape = _lattice_shape(span, h)
        idx = _cell_indices(xs, x0, h, shape)
        on_grid = bool(_on_grid(xs, x0, h, idx).all())
        if self.clustered == "auto":
            clustered = n > _AUTO_CLUSTER_MIN or on_grid
        else:
            clustered = bool(self.clustered)
        if clustered:
            centres, a, b = self._cluster(xs, y, x0, h, shape, idx, on_grid)
            self.grid_step_ = h
            self.exact_ = bool(on_grid)
        else:
            order = np.argsort(xs[:, 0], kind="stable") if d == 1 else np.arange(n)
            centres, a, b = xs[order], y[order].copy(), np.ones(n)
            self.grid_step_ = None
            self.exact_ = True

        self.sigma_ = float(sig[0]) if d == 1 else np.asarray(sig, dtype=np.float64)
        self.scales_ = scales
        self.centres_ = centres
        self.A_ = a
        self.B_ = b
        self.X_min_ = X.min(axis=0)
        self.X_max_ = X.max(axis=0)
        self.cv_sigmas_ = cv_s
        self.cv_errors_ = cv_e
        self.cv_fold_errors_ = fold_errors
        self.cv_scheme_ = scheme
        return self

    @staticmethod
    def _cluster(
        xs: np.ndarray,
        y: np.ndarray,
        x0: np.ndarray,
        h: np.ndarray,
        shape: np.ndarray,
        idx: np.ndarray,
        on_grid: bool,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Non-empty grid cells: centres (scaled), Σy and counts."""
        d = xs.shape[1]
        total = float(np.prod(shape.astype(np.float64)))
        if total <= 2**26:
            flat = np.ravel_multi_index(tuple(idx.T), tuple(shape)) if d > 1 else idx[:, 0]
            m = int(total)
            b_full = np.bincount(flat, minlength=m)
            occ = np.flatnonzero(b_full)
            a = np.bincount(flat, weights=y, minlength=m)[occ]
            b = b_full[occ].astype(np.float64)
            cells = np.stack(np.unravel_index(occ, tuple(shape)), axis=1) if d > 1 else occ[:, None]
            inverse = np.searchsorted(occ, flat) if on_grid else None
        else:  # huge lattice (user grid step): unique rows instead of a dense bincount
            cells, inverse = np.unique(idx, axis=0, return_inverse=True)
            inverse = inverse.reshape(-1)
            a = np.bincount(inverse, weights=y)
            b = np.bincount(inverse).astype(np.float64)
        if on_grid:
            # Exact: keep the inputs' own coordinates (equal to the grid up to rounding).
            centres = np.stack(
                [np.bincount(inverse, weights=xs[:, j]) / b for j in range(d)], axis=1
            )
        else:
            centres = x0[None, :] + cells * h[None, :]
        return centres, a, b

    def _sigma_candidates(self, xs: np.ndarray) -> np.ndarray:
        """The σ grid (n_points, n_features): ``sigma_grid``, or `sigma_grid(xs)`."""
        d = xs.shape[1]
        if self.sigma_grid is None:
            return sigma_grid(xs, int(self.n_sigmas), int(self.max_cells))
        grid = np.asarray(self.sigma_grid, dtype=np.float64)
        grid = grid.reshape(-1, 1) if grid.ndim <= 1 else grid
        if (
            grid.shape[0] == 0
            or grid.shape[1] != d
            or not np.all(np.isfinite(grid))
            or np.any(grid <= 0)
        ):
            raise ValueError(f"sigma_grid must be finite values > 0, got {self.sigma_grid!r}.")
        if d == 1:
            grid = np.unique(grid[:, 0])[:, None]
        return grid

    # ------------------------------------------------------------------- predict

    def predict(self, X: Any) -> np.ndarray:
        """Predicted y for X (n_queries, n_features)."""
        check_is_fitted(self)
        X = validate_data(self, X, reset=False, dtype=np.float64)
        return nw(X / self.scales_, self.centres_, self.A_, self.B_, self.sigma_)

    def extrapolating(self, X: Any) -> np.ndarray:
        """True where a query lies beyond [X_min_, X_max_] by more than σ (scaled units)
        in any feature."""
        check_is_fitted(self)
        X = validate_data(self, X, reset=False, dtype=np.float64)
        xs = X / self.scales_
        lo = self.X_min_ / self.scales_ - self.sigma_
        hi = self.X_max_ / self.scales_ + self.sigma_
        return np.any((xs < lo) | (xs > hi), axis=1)

    def make_fast_predictor(self, tol: float = 1e-7) -> FastPredictor:
        """A tabulated evaluator of this fitted 1-D GRNN (`models.fast_predictor`)."""
        check_is_fitted(self)
        return FastPredictor(self.centres_, self.A_, self.B_, self.sigma_, self.scales_, tol)
