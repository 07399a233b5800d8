"""General regression neural network (Specht 1991), ALGORITHM.md §6.

``GRNN`` is the Nadaraya–Watson estimator with a Gaussian kernel::

    ŷ(x) = Σᵢ Aᵢ kᵢ(x) / Σᵢ Bᵢ kᵢ(x),   kᵢ(x) = exp(−‖(x − xᵢ)/s‖² / 2σ²)

with s the per-feature scales fixed at fit time.  In the plain form every training
sample is a pattern (Aᵢ = yᵢ, Bᵢ = 1); in Specht's clustered form the patterns are the
non-empty cells of a regular grid (step h per feature, in scaled units, aligned at the
per-feature minimum), Aᵢ = Σ y and Bᵢ = count of the samples in cell i.

Clustered-form error bound
--------------------------
Moving every pattern xᵢ to its cell centre cᵢ moves it by at most δ = ½‖h‖ (Euclidean
norm over the features, scaled units).  The log-weight of pattern i at a query x changes
by εᵢ = (‖x − cᵢ‖² − ‖x − xᵢ‖²) / 2σ², and |εᵢ| ≤ δ(2rᵢ + δ)/2σ² with
rᵢ = ‖x − xᵢ‖.  A weighted mean of values spread over a range R_y whose weights are all
multiplied by factors in [e^−ε, e^ε] moves by at most R_y·tanh(ε/2) (the worst case
is two values with equal weight, one scaled up and one down).  Hence, for every query x,

    |ŷ_clustered(x) − ŷ_exact(x)| ≤ R_y · tanh(δ(2D + δ) / 4σ²)

where R_y = max y − min y and D = maxᵢ ‖x − xᵢ‖ (for queries inside the data's bounding
box, the diagonal of that box).  To first order this is R_y·(h/σ)·(D/σ)/4 in 1-D, so
it vanishes linearly in h.  When every input already lies on a grid point (several
1 Hz runs on t = 0, 1, 2, …) the clustered form is exact (``exact_ = True``).

σ selection
-----------
``sigma="auto"`` minimises the cross-validated mean squared error (leave-one-group-out,
or contiguous blocks when there are fewer than two groups; never leave-one-sample-out)
over a log-spaced grid, then refines it with a bounded golden-section search on log σ.
The inputs are binned once on a dense lattice; for each σ the kernel sums at every cell
are a separable convolution of the per-fold A and B arrays with the sampled Gaussian,
evaluated with FFTs whose spectra are computed once.  Cells where the held-out
denominator is too small for the FFT's rounding are recomputed directly.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import scipy.fft as sfft
from scipy.optimize import minimize_scalar
from sklearn.base import BaseEstimator, RegressorMixin
from sklearn.utils.validation import check_is_fitted, validate_data

__all__ = ["GRNN", "FastPredictor"]

# Elements of a kernel matrix held at once (8 bytes each → 16 MB per temporary).
_CHUNK_ELEMENTS = 2_000_000
# Patterns whose weight relative to the nearest one is below exp(-_CUTOFF**2 / 2) are
# dropped by the 1-D windowed evaluation (e^-72 ≈ 5e-32: far below double rounding).
_CUTOFF = 12.0
# Above this many samples clustered="auto" always uses the clustered form.
_AUTO_CLUSTER_MIN = 4096
# Relative tolerance (in grid steps) under which an input counts as lying on the grid.
_ON_GRID_RTOL = 1e-7
# A held-out denominator below this fraction of the other folds' count is recomputed
# directly rather than trusted from the FFT (whose error is ~1e-16 of the total).
_FFT_DEN_RTOL = 1e-5


# --------------------------------------------------------------------------- kernels


def _nw_dense(
    q: np.ndarray, c: np.ndarray, a: np.ndarray, b: np.ndarray, sigma: float
) -> np.ndarray:
    """Exact clustered NW at queries q (m, d) from centres c (p, d), chunked.

    Exponents are shifted by their per-query maximum, so the nearest centre has weight
    1 and the denominator is at least its count: never 0/0.
    """
    m = q.shape[0]
    out = np.empty(m)
    rows = max(1, _CHUNK_ELEMENTS // max(1, c.shape[0]))
    inv = 1.0 / (2.0 * sigma * sigma)
    for start in range(0, m, rows):
        qq = q[start : start + rows]
        d2 = np.zeros((qq.shape[0], c.shape[0]))
        with np.errstate(over="ignore"):
            for j in range(q.shape[1]):  # per feature: no cancellation of ‖q‖²+‖c‖²−2q·c
                diff = qq[:, j, None] - c[None, :, j]
                d2 += diff * diff
        e = d2 * -inv
        top = e.max(axis=1, keepdims=True)
        far = ~np.isfinite(top[:, 0])
        top[far] = 0.0
        e -= top
        np.exp(e, out=e)
        # Row-wise sums (not BLAS gemv, whose rounding depends on the batch's shape): a
        # stream cut into frames must get bit-identical values to the whole batch.
        with np.errstate(invalid="ignore", divide="ignore"):
            res = np.einsum("ij,j->i", e, a) / np.einsum("ij,j->i", e, b)
        if far.any():  # squared distances overflowed (~1e154 away): nearest centres
            res[far] = _nearest_mean(qq[far], c, a, b)
        out[start : start + rows] = res
    return out


def _nearest_mean(q: np.ndarray, c: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """ΣA / ΣB over the nearest centres (the limit of NW far from the data)."""
    out = np.empty(q.shape[0])
    for i in range(q.shape[0]):
        diff = (c - q[i]) * 1e-200  # rescaled: no overflow of the squares
        d2 = np.einsum("ij,ij->i", diff, diff)
        near = d2 <= d2.min()
        out[i] = a[near].sum() / b[near].sum()
    return out


def _nw_1d(
    q: np.ndarray,
    c: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    sigma: float,
    deriv: bool = False,
) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """Exact 1-D clustered NW (and optionally dŷ/dq) with sorted centres c.

    Only centres within R = sqrt(d0² + (12σ)²) of a query are summed, d0 being the
    distance to its nearest centre: every dropped centre has a weight below e^-72 times
    the nearest one's.  The cost is O(σ/h) per query instead of O(n_centres).
    """
    q = np.asarray(q, dtype=np.float64)
    n_q, n_c = q.shape[0], c.shape[0]
    y = np.empty(n_q)
    dy = np.empty(n_q) if deriv else None
    if n_q == 0:
        return (y, dy) if deriv else y
    j = np.searchsorted(c, q)
    d_left = np.abs(q - c[np.clip(j - 1, 0, n_c - 1)])
    d_right = np.abs(c[np.clip(j, 0, n_c - 1)] - q)
    d0 = np.minimum(d_left, d_right)
    # reach = sqrt(d0² + (12σ)²), written so that it cannot overflow
    cut = _CUTOFF * sigma
    reach = d0 + cut * (cut / (np.hypot(d0, cut) + d0))
    lo = np.searchsorted(c, q - reach, side="left")
    hi = np.searchsorted(c, q + reach, side="right")
    counts = hi - lo
    inv = 1.0 / (2.0 * sigma * sigma)
    pos = 0
    while pos < n_q:
        end = min(n_q, pos + 4096)
        width = int(counts[pos:end].max())
        end = pos + max(1, min(end - pos, _CHUNK_ELEMENTS // max(1, width)))
        width = int(counts[pos:end].max())
        idx = lo[pos:end, None] + np.arange(width)[None, :]
        valid = idx < hi[pos:end, None]
        np.minimum(idx, n_c - 1, out=idx)
        diff = c[idx] - q[pos:end, None]
        # −(r² − d0²)/2σ² factored as (r − d0)(r + d0): 0 at the nearest centre and no
        # overflow even 1e300 away from the data.
        r = np.abs(diff)
        dd = d0[pos:end, None]
        e = (r - dd) * (r + dd) * -inv
        e[~valid] = -np.inf
        e -= e.max(axis=1, keepdims=True)
        np.exp(e, out=e)
        wa = e * a[idx]
        wb = e * b[idx]
        num = wa.sum(axis=1)
        den = wb.sum(axis=1)
        yy = num / den
        y[pos:end] = yy
        if deriv:
            # ŷ' = (Σ A(c−q)w / Σ Bw − ŷ Σ B(c−q)w / Σ Bw) / σ²
            dn = (wa * diff).sum(axis=1)
            dd = (wb * diff).sum(axis=1)
            dy[pos:end] = (dn / den - yy * dd / den) / (sigma * sigma)
        pos = end
    return (y, dy) if deriv else y


def _nw(q: np.ndarray, c: np.ndarray, a: np.ndarray, b: np.ndarray, sigma: float) -> np.ndarray:
    """Exact clustered NW at scaled queries q (m, d); picks the 1-D windowed path."""
    if c.shape[1] == 1:
        cc = c[:, 0]
        if cc.shape[0] > 1 and np.any(cc[1:] < cc[:-1]):
            order = np.argsort(cc, kind="stable")
            cc, a, b = cc[order], a[order], b[order]
        return _nw_1d(q[:, 0], cc, a, b, sigma)
    return _nw_dense(q, c, a, b, sigma)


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


# ------------------------------------------------------------------------ CV (fast)


class _LatticeCV:
    """Cross-validated MSE of a GRNN as a function of σ, on a binned lattice.

    Fold f's error is the mean over its samples of (y − ŷ₋f(cell))², where ŷ₋f is the
    clustered GRNN of the other folds evaluated at the sample's cell.  Per cell this is
    B_f(c)·(ȳ_f(c) − ŷ₋f(c))² plus the within-cell sum of squares (independent of σ).
    """

    def __init__(
        self,
        xs: np.ndarray,
        y: np.ndarray,
        folds: np.ndarray,
        n_folds: int,
        x0: np.ndarray,
        h: np.ndarray,
    ) -> None:
        n, d = xs.shape
        span = xs.max(axis=0) - x0
        self.shape = _lattice_shape(span, h)
        self.h = h
        self.x0 = x0
        self.d = d
        self.n_folds = n_folds
        m = int(np.prod(self.shape))
        idx = _cell_indices(xs, x0, h, self.shape)
        flat = np.ravel_multi_index(tuple(idx.T), tuple(self.shape)) if d > 1 else idx[:, 0]
        del idx
        yc = y - y.mean()  # prediction is shift-invariant; centring reduces FFT error
        key = folds.astype(np.int64) * m + flat
        del flat
        a = np.bincount(key, weights=yc, minlength=n_folds * m).reshape(n_folds, m)
        b = np.bincount(key, minlength=n_folds * m).astype(np.float64).reshape(n_folds, m)
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = np.where(b > 0, a / b, 0.0)
        resid = yc - mean.ravel()[key]
        del key
        ss_within = np.bincount(folds, weights=resid * resid, minlength=n_folds)
        del resid
        self.n_fold = np.bincount(folds, minlength=n_folds).astype(np.float64)
        self.ss_within = ss_within
        self.occ = [np.flatnonzero(b[f] > 0) for f in range(n_folds)]
        self.b_occ = [b[f, o] for f, o in zip(range(n_folds), self.occ, strict=True)]
        self.mean_occ = [mean[f, o] for f, o in zip(range(n_folds), self.occ, strict=True)]
        a_tot, b_tot = a.sum(axis=0), b.sum(axis=0)
        self.a_oth = a_tot[None, :] - a
        self.b_oth = b_tot[None, :] - b
        self.tau = _FFT_DEN_RTOL * (n - self.n_fold)
        # Circular convolution without wrap-around needs N ≥ 2n − 1 per axis.
        self.pad = tuple(
            int(sfft.next_fast_len(int(2 * s - 1), real=True)) if s > 1 else 1 for s in self.shape
        )
        axes = tuple(range(1, d + 1))
        self.axes = axes
        grid_shape = (n_folds, *tuple(int(s) for s in self.shape))
        self.fa = sfft.rfftn(self.a_oth.reshape(grid_shape), s=self.pad, axes=axes)
        self.fb = sfft.rfftn(self.b_oth.reshape(grid_shape), s=self.pad, axes=axes)
        self._positions = None

    def _kernel_spectrum(self, sigma: float) -> np.ndarray:
        """DFT of the separable sampled Gaussian (real: the kernel is symmetric)."""
        spec = None
        for j in range(self.d):
            n_j, p_j = int(self.shape[j]), self.pad[j]
            k = np.arange(n_j)
            g = np.exp(-((k * self.h[j]) ** 2) / (2.0 * sigma * sigma))
            kc = np.zeros(p_j)
            kc[:n_j] = g
            if n_j > 1:
                kc[p_j - k[1:]] = g[1:]
            f = (sfft.rfft(kc) if j == self.d - 1 else sfft.fft(kc)).real
            shape = [1] * self.d
            shape[j] = f.shape[0]
            f = f.reshape(shape)
            spec = f if spec is None else spec * f
        return spec

    def _cell_positions(self, cells: np.ndarray) -> np.ndarray:
        """Scaled positions (k, d) of flat lattice cells."""
        if self.d == 1:
            return (self.x0[0] + cells * self.h[0])[:, None]
        idx = np.stack(np.unravel_index(cells, tuple(self.shape)), axis=1)
        return self.x0[None, :] + idx * self.h[None, :]

    def _direct(self, f: int, cells: np.ndarray, sigma: float) -> np.ndarray:
        """Exact held-out prediction at some of fold f's cells (FFT fallback)."""
        src = np.flatnonzero(self.b_oth[f] > 0)
        q = self._cell_positions(cells)
        c = self._cell_positions(src)
        return _nw(q, c, self.a_oth[f, src], self.b_oth[f, src], sigma)

    def error(self, sigma: float) -> float:
        """Mean over folds of the fold's MSE at bandwidth σ (scaled units)."""
        spec = self._kernel_spectrum(sigma)
        crop = (slice(None), *(slice(0, int(s)) for s in self.shape))
        num = sfft.irfftn(self.fa * spec, s=self.pad, axes=self.axes)[crop]
        den = sfft.irfftn(self.fb * spec, s=self.pad, axes=self.axes)[crop]
        num = num.reshape(self.n_folds, -1)
        den = den.reshape(self.n_folds, -1)
        total = 0.0
        for f in range(self.n_folds):
            occ = self.occ[f]
            nu, de = num[f, occ], den[f, occ]
            bad = de < self.tau[f]
            pred = np.empty_like(nu)
            good = ~bad
            pred[good] = nu[good] / de[good]
            if bad.any():
                pred[bad] = self._direct(f, occ[bad], sigma)
            r = self.mean_occ[f] - pred
            total += (float(np.dot(self.b_occ[f], r * r)) + self.ss_within[f]) / self.n_fold[f]
        return total / self.n_folds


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


class GRNN(RegressorMixin, BaseEstimator):
    """Specht's general regression neural network (Gaussian Nadaraya–Watson).

    Parameters
    ----------
    sigma : float or "auto"
        Kernel width in scaled units (physical units with the default scales), or
        "auto" to select it by cross-validation (see module docstring).
    feature_scales : sequence of float or None
        Each feature is divided by its scale before the kernel (None: all 1.0).
    clustered : bool or "auto"
        Use Specht's clustered form (grid centres with A = Σy, B = count).  "auto":
        when n_samples > 4096 or when clustering is exact (inputs lie on the grid).
    grid_step : float, sequence of float or None
        Grid step per feature in scaled units; None chooses it automatically (median
        positive spacing of the unique inputs, coarsened to at most ``max_cells``
        lattice points).
    sigma_grid : sequence of float or None
        Candidate σ values (scaled units) for "auto"; None: ``n_sigmas`` log-spaced
        values from 2× the typical spacing (or grid step) to 100× the largest span.
    n_sigmas : int
        Size of the automatic σ grid.
    refine : bool
        Refine the best grid point with a bounded golden-section search on log σ.
    n_blocks : int
        Number of contiguous folds used when fewer than two groups are given.
    max_cells : int
        Cap on the number of lattice points of the automatic grid.

    Attributes
    ----------
    sigma_ : float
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
    cv_sigmas_, cv_errors_ : ndarray
        The σ-search curve (CV mean squared error against σ, sorted by σ); empty for a
        fixed σ.
    cv_scheme_ : str
        "leave-one-group-out", "blocked-k" or "none".
    """

    def __init__(
        self,
        sigma: float | str = "auto",
        feature_scales: Sequence[float] | None = None,
        clustered: bool | str = "auto",
        grid_step: float | Sequence[float] | None = None,
        sigma_grid: Sequence[float] | None = None,
        n_sigmas: int = 32,
        refine: bool = True,
        n_blocks: int = 5,
        max_cells: int = 65536,
    ) -> None:
        self.sigma = sigma
        self.feature_scales = feature_scales
        self.clustered = clustered
        self.grid_step = grid_step
        self.sigma_grid = sigma_grid
        self.n_sigmas = n_sigmas
        self.refine = refine
        self.n_blocks = n_blocks
        self.max_cells = max_cells

    # ---------------------------------------------------------------- validation

    def _check_params(self) -> None:
        if isinstance(self.sigma, str):
            if self.sigma != "auto":
                raise ValueError(f"sigma must be a positive float or 'auto', got {self.sigma!r}.")
        else:
            s = float(self.sigma)
            if not math.isfinite(s) or s <= 0:
                raise ValueError(f"sigma must be finite and > 0, got {self.sigma!r}.")
        if self.clustered not in ("auto", True, False):
            raise ValueError(f"clustered must be True, False or 'auto', got {self.clustered!r}.")
        if int(self.n_sigmas) < 2:
            raise ValueError(f"n_sigmas must be >= 2, got {self.n_sigmas!r}.")
        if int(self.n_blocks) < 2:
            raise ValueError(f"n_blocks must be >= 2, got {self.n_blocks!r}.")
        if int(self.max_cells) < 2:
            raise ValueError(f"max_cells must be >= 2, got {self.max_cells!r}.")

    def _folds(self, groups: Any, n: int) -> tuple[np.ndarray | None, int, str]:
        """Fold label per sample for the σ search, the number of folds and the scheme."""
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
        k = int(self.n_blocks)
        if n < 2 * k:
            raise ValueError(
                f"sigma='auto' needs at least 2 distinct groups, or at least {2 * k} samples "
                f"for {k} contiguous blocks; got {n} samples."
            )
        return (np.arange(n, dtype=np.int64) * k) // n, k, "blocked-k"

    # ----------------------------------------------------------------------- fit

    def fit(self, X: Any, y: Any, groups: Any = None) -> GRNN:
        """Fit the patterns (and select σ when ``sigma="auto"``).

        X : array (n_samples, n_features); y : array (n_samples,);
        groups : optional run label per sample for leave-one-group-out σ selection.
        """
        self._check_params()
        X, y = validate_data(self, X, y, dtype=np.float64, y_numeric=True)
        n, d = X.shape
        if self.feature_scales is None:
            scales = np.ones(d)
        else:
            scales = _as_step_vector(self.feature_scales, d, "feature_scales")
        xs = X / scales
        auto = isinstance(self.sigma, str)
        folds, n_folds, scheme = self._folds(groups, n) if auto else (None, 0, "none")

        x0 = xs.min(axis=0)
        span = xs.max(axis=0) - x0
        if self.grid_step is None:
            h, spacing = _auto_steps(xs, int(self.max_cells))
        else:
            h = _as_step_vector(self.grid_step, d, "grid_step")
            spacing = np.full(d, np.nan)
        shape = _lattice_shape(span, h)
        idx = _cell_indices(xs, x0, h, shape)
        on_grid_j = _on_grid(xs, x0, h, idx)
        on_grid = bool(on_grid_j.all())
        if self.clustered == "auto":
            clustered = n > _AUTO_CLUSTER_MIN or on_grid
        else:
            clustered = bool(self.clustered)

        if auto:
            grid = self._sigma_candidates(h, span, spacing)
            # The CV lattice is dense and capped.  A feature on its grid keeps its step
            # (exact); otherwise a finer step keeps the binning error of the σ curve
            # small: h/4, but no finer than σ_min/8 (enough against the kernel width).
            fine = np.maximum(h / 4.0, grid.min() / 8.0)
            h_cv = np.where(on_grid_j | (span == 0), h, fine)
            h_cv = _cap_steps(span, h_cv, int(self.max_cells))
            sig, cv_s, cv_e = self._select_sigma(xs, y, folds, n_folds, x0, h_cv, grid)
        else:
            sig, cv_s, cv_e = float(self.sigma), np.empty(0), np.empty(0)

        if clustered:
            centres, a, b = self._cluster(xs, y, x0, h, shape, idx, on_grid)
            self.grid_step_ = h
            self.exact_ = bool(on_grid)
        else:
            order = np.argsort(xs[:, 0], kind="stable") if d == 1 else np.arange(n)
            centres, a, b = xs[order], y[order].copy(), np.ones(n)
            self.grid_step_ = None
            self.exact_ = True

        self.sigma_ = float(sig)
        self.scales_ = scales
        self.centres_ = centres
        self.A_ = a
        self.B_ = b
        self.X_min_ = X.min(axis=0)
        self.X_max_ = X.max(axis=0)
        self.cv_sigmas_ = cv_s
        self.cv_errors_ = cv_e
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

    def _sigma_candidates(self, h: np.ndarray, span: np.ndarray, spacing: np.ndarray) -> np.ndarray:
        """The σ grid: ``sigma_grid``, or log-spaced from 2× the typical spacing (or the
        grid step if larger) to 100× the largest span."""
        if self.sigma_grid is not None:
            grid = np.unique(np.asarray(self.sigma_grid, dtype=np.float64).reshape(-1))
            if grid.shape[0] == 0 or not np.all(np.isfinite(grid)) or np.any(grid <= 0):
                raise ValueError(f"sigma_grid must be finite values > 0, got {self.sigma_grid!r}.")
            return grid
        active = span > 0
        if active.any():
            typ = np.where(np.isnan(spacing), 0.0, spacing)
            lo = 2.0 * float(np.max(np.maximum(typ, h)[active]))
            hi = 100.0 * float(span.max())
        else:
            lo, hi = 1.0, 100.0
        return np.geomspace(lo, max(hi, 10.0 * lo), int(self.n_sigmas))

    def _select_sigma(
        self,
        xs: np.ndarray,
        y: np.ndarray,
        folds: np.ndarray,
        n_folds: int,
        x0: np.ndarray,
        h_cv: np.ndarray,
        grid: np.ndarray,
    ) -> tuple[float, np.ndarray, np.ndarray]:
        """Grid search + bounded golden section on log σ of the CV error."""
        cv = _LatticeCV(xs, y, folds, n_folds, x0, h_cv)
        evaluated: dict[float, float] = {}

        def err(s: float) -> float:
            if s not in evaluated:
                evaluated[s] = cv.error(s)
            return evaluated[s]

        errors = np.array([err(float(s)) for s in grid])
        i = int(np.argmin(errors))
        if self.refine and grid.shape[0] >= 2:
            lo_i, hi_i = max(0, i - 1), min(grid.shape[0] - 1, i + 1)
            res = minimize_scalar(
                lambda ls: err(float(np.exp(ls))),
                bounds=(math.log(grid[lo_i]), math.log(grid[hi_i])),
                method="bounded",
                options={"xatol": 1e-3, "maxiter": 40},
            )
            err(float(np.exp(res.x)))
        s_all = np.array(sorted(evaluated))
        e_all = np.array([evaluated[s] for s in s_all])
        return float(s_all[int(np.argmin(e_all))]), s_all, e_all

    # ------------------------------------------------------------------- predict

    def predict(self, X: Any) -> np.ndarray:
        """Predicted y for X (n_queries, n_features)."""
        check_is_fitted(self)
        X = validate_data(self, X, reset=False, dtype=np.float64)
        return _nw(X / self.scales_, self.centres_, self.A_, self.B_, self.sigma_)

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
        """A tabulated evaluator of this fitted 1-D GRNN (see ``FastPredictor``)."""
        check_is_fitted(self)
        return FastPredictor(self.centres_, self.A_, self.B_, self.sigma_, self.scales_, tol)


# --------------------------------------------------------------------- fast predictor


#: Array calls with at most this many inputs take FastPredictor's plain-Python path.
_SMALL_CALL = 16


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


class _TailTable:
    """A Hermite table beyond one end of FastPredictor's main table (_tail_table)."""

    def __init__(self, origin, direction, inv_dz, n_int, coef, bad) -> None:
        self.origin, self.direction, self.inv_dz = float(origin), float(direction), inv_dz
        self.n_int, self.coef, self.bad = int(n_int), coef, bad
        self.cols = tuple(np.ascontiguousarray(coef[:, j]) for j in range(4))

    @property
    def flat(self) -> memoryview:
        """The coefficients as one flat sequence of Python floats (row i at 4i … 4i + 3)."""
        return memoryview(self.coef).cast("B").cast("d")


class FastPredictor:
    """Fast evaluation of a fitted 1-D GRNN by cubic Hermite interpolation.

    ŷ and its analytic derivative are tabulated on a uniform grid (step ≤ σ/16, halved
    until the interpolant at every interval midpoint is within tol/2 of the exact value)
    over [first centre − L, last centre + L].  L is where the prediction provably stays
    within tol/10 of the end centre's mean:  |ŷ − ȳ_end| ≤ R·(ΣB − B_end)/B_end ·
    exp(−g·u/σ²) at a distance u beyond the end centre (g: gap to the next centre), so
    beyond L the end value is returned.  When L would need more than 4096 intervals the
    main table stops there and a tail table takes over, uniform in an exact octave
    coordinate of the distance past it (about log2), so a stream hours after the training
    runs stays on the fast path; queries in any interval that failed its midpoint check
    use the exact (windowed) computation.  Built only from the fitted arrays, so a model
    reloaded from them gives the identical predictor.

    Call it with a 1-D array of inputs in the model's input units, or `predict_list` with
    a few Python floats (the same bits, without numpy's per-call cost).
    """

    _MAX_NODES = 2**21
    _MAX_TAIL = 4096

    def __init__(
        self,
        centres: np.ndarray,
        a: np.ndarray,
        b: np.ndarray,
        sigma: float,
        scales: np.ndarray,
        tol: float = 1e-7,
    ) -> None:
        centres = np.asarray(centres, dtype=np.float64)
        if centres.ndim != 2 or centres.shape[1] != 1:
            raise ValueError("FastPredictor needs a GRNN fitted on exactly one feature.")
        if not (tol > 0 and math.isfinite(tol)):
            raise ValueError(f"tol must be finite and > 0, got {tol!r}.")
        c = centres[:, 0]
        order = np.argsort(c, kind="stable")
        c = c[order]
        a = np.asarray(a, dtype=np.float64)[order]
        b = np.asarray(b, dtype=np.float64)[order]
        self._c, self._a, self._b = c, a, b
        self.sigma = float(sigma)
        self.scale = float(np.asarray(scales, dtype=np.float64).reshape(-1)[0])
        self.tol = float(tol)
        means = a / b
        spread = float(means.max() - means.min())
        self._end_values = (float(means[0]), float(means[-1]))

        def tail(end: int, nxt: int) -> float:
            gap = abs(c[end] - c[nxt])
            if c.shape[0] == 1 or spread == 0.0 or gap == 0.0:
                return 0.0
            ratio = spread * (b.sum() - b[end]) / b[end] / (0.1 * self.tol)
            return self.sigma**2 / gap * math.log(max(ratio, 1.0))

        n_c = c.shape[0]
        tails = (tail(0, min(1, n_c - 1)), tail(n_c - 1, max(0, n_c - 2)))
        step = self.sigma / 16.0
        span = float(c[-1] - c[0])
        while True:
            m_left = min(tails[0], self._MAX_TAIL * step)
            m_right = min(tails[1], self._MAX_TAIL * step)
            n_int = max(1, math.ceil((span + m_left + m_right) / step))
            if n_int + 1 > self._MAX_NODES:  # too fine: coarsen the step to fit
                step = (span + m_left + m_right) / (self._MAX_NODES - 1)
                n_int = self._MAX_NODES - 1
            x0 = float(c[0]) - m_left
            nodes = x0 + np.arange(n_int + 1) * step
            y, dy = _nw_1d(nodes, c, a, b, self.sigma, deriv=True)
            coef = self._hermite(y, dy, step)
            mid_exact = _nw_1d(nodes[:-1] + 0.5 * step, c, a, b, self.sigma)
            mid_approx = coef[:, 0] + 0.5 * (coef[:, 1] + 0.5 * (coef[:, 2] + 0.5 * coef[:, 3]))
            bad = np.abs(mid_approx - mid_exact) > 0.5 * self.tol
            # A few failing intervals (a sharp transition across a wide gap) are left
            # to the exact computation rather than refining the whole table.
            if bad.mean() <= 1e-3 or 2 * n_int + 1 > self._MAX_NODES:
                break
            step *= 0.5
        self._x0 = x0
        self._step = step
        self._inv_step = 1.0 / step
        self._n_int = n_int
        self._coef = coef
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
        # table's end, so that a stream hours past the training runs stays on the fast
        # path.
        self._clamp = (tails[0] <= m_left, tails[1] <= m_right)
        self._tails = (
            None if self._clamp[0] else self._tail_table(x0, -1.0, tails[0] - m_left),
            None if self._clamp[1] else self._tail_table(nodes[-1], 1.0, tails[1] - m_right),
        )

    def _tail_table(self, origin: float, direction: float, length: float) -> tuple | None:
        """Hermite table of ŷ at origin + direction·step·w for 0 ≤ w·step ≤ length,
        uniform in z = _octave(w); beyond `length` the tail bound guarantees the end value.

        Returns (origin, direction, 1/dz, n_intervals, coef, bad) or None when the table
        cannot meet tol (those queries stay exact).
        """
        c, a, b, step = self._c, self._a, self._b, self._step
        z_max = _octave(min(length, 1e300) / step)
        # The refinement stops at dz = 1/256: very far out (q ~ 1e10 s) the exact sum is
        # itself only accurate to ~ulp(q)/σ², and intervals still failing stay exact.
        dz = 1.0 / 32.0  # a power of two dividing 1: every interval lies in one octave
        while True:
            n_int = max(1, math.ceil(z_max / dz))
            if n_int + 1 > self._MAX_NODES:
                return None
            z = np.arange(n_int + 1) * dz
            y, dy = _nw_1d(
                origin + direction * step * _octave_inverse(z), c, a, b, self.sigma, deriv=True
            )
            # dw/dz = 2^k on octave k = floor(z): per interval, from its left node
            coef = self._hermite(y, dy * direction * step, dz * np.exp2(np.floor(z[:-1])))
            zm = z[:-1] + 0.5 * dz
            mid_exact = _nw_1d(origin + direction * step * _octave_inverse(zm), c, a, b, self.sigma)
            mid_approx = coef[:, 0] + 0.5 * (coef[:, 1] + 0.5 * (coef[:, 2] + 0.5 * coef[:, 3]))
            bad = np.abs(mid_approx - mid_exact) > 0.5 * self.tol
            if bad.mean() <= 1e-3 or dz <= 1.0 / 256.0:
                if bad.any():
                    bad = bad | np.r_[False, bad[:-1]] | np.r_[bad[1:], False]
                return _TailTable(
                    origin, direction, 1.0 / dz, n_int, coef, bad if bad.any() else None
                )
            dz *= 0.5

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
        if beyond.any():
            out[beyond] = self._end_values[side]  # past the proven tail length
        slow = None if table.bad is None else table.bad[i] & ~beyond
        return out, slow

    def _tail_position(self, side: int, q: float) -> float:
        """Where scaled input q falls in the tail table of `side`, in intervals: the
        steps of _eval_tail for one number."""
        table = self._tails[side]
        m, e = math.frexp(1.0 + max((q - table.origin) * table.direction, 0.0) / self._step)
        return (e + (2.0 * m - 2.0)) * table.inv_dz

    @staticmethod
    def _hermite(y: np.ndarray, dy: np.ndarray, step) -> np.ndarray:
        """Per-interval cubic coefficients in s ∈ [0, 1): c0 + c1 s + c2 s² + c3 s³.
        `step`: d(input)/ds, one number or one per interval."""
        y0, y1 = y[:-1], y[1:]
        m0, m1 = dy[:-1] * step, dy[1:] * step
        return np.stack(
            [y0, m0, 3.0 * (y1 - y0) - 2.0 * m0 - m1, 2.0 * (y0 - y1) + m0 + m1], axis=1
        )

    @property
    def n_nodes(self) -> int:
        """Number of table nodes."""
        return self._n_int + 1

    def exact(self, t: np.ndarray) -> np.ndarray:
        """The exact GRNN prediction at inputs t (input units)."""
        q = np.asarray(t, dtype=np.float64) / self.scale
        return _nw_1d(q, self._c, self._a, self._b, self.sigma)

    def __call__(self, t: Any, increasing: bool = False) -> np.ndarray:
        """ŷ(t) for a 1-D array of inputs in the model's input units. `increasing`: the
        caller guarantees the inputs finite and strictly increasing (a validated stream
        frame), so the range check reads the two ends instead of reducing the array."""
        t = np.asarray(t, dtype=np.float64)
        if t.ndim != 1:
            raise ValueError(f"expected a 1-D array of inputs, got shape {t.shape}.")
        n = t.shape[0]
        if n == 0:
            return np.empty(0)
        if n <= _SMALL_CALL:
            small = self.predict_list(t.tolist())
            if small is not None:
                return np.array(small, dtype=np.float64)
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
            if self._tails[side] is not None:
                # the input nearest the table past the proven tail: all of them are
                near = float(np.minimum.reduce(t) if side else np.maximum.reduce(t))
                if self._tail_position(side, near / self.scale) >= self._tails[side].n_int:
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
        input needs more than the table or an end value (a tail table, an interval left
        exact, a non-finite input): then call the predictor with an array."""
        mul, off, n_int, bad = self._mul, self._off, self._n_int, self._bad
        coef = memoryview(self._coef).cast("B").cast("d")  # flat: row i at 4i … 4i + 3
        tail_coef: dict[int, memoryview] = {}
        out = []
        # A frame's inputs mostly share an interval (the table's step is at most σ/16):
        # its four coefficients are read once per interval, not once per input.
        row = -1  # the main-table interval whose coefficients c0 … c3 hold (-1: none)
        for q in t:
            u = q * mul - off
            if not math.isfinite(u):
                return None
            if 0.0 <= u < n_int:
                i = int(u)
                if i != row:
                    if bad is not None and bad[i]:
                        return None
                    j = 4 * i
                    c0, c1, c2, c3 = coef[j], coef[j + 1], coef[j + 2], coef[j + 3]
                    row = i
                s = u - i
                out.append(c0 + s * (c1 + s * (c2 + s * c3)))
            else:
                side = 0 if u < 0.0 else 1
                if self._clamp[side]:
                    out.append(self._end_values[side])
                    continue
                table = self._tails[side]
                if table is None:
                    return None
                # _eval_tail for one input: the same steps (the clips are comparisons),
                # so the same bits
                p = self._tail_position(side, q / self.scale)
                if p >= table.n_int:
                    out.append(self._end_values[side])
                    continue
                i = int(p) if p < table.n_int - 1 else table.n_int - 1
                if table.bad is not None and table.bad[i]:
                    return None
                s = p - i
                s = 0.0 if s < 0.0 else (1.0 if s > 1.0 else s)
                c = tail_coef.get(side)
                if c is None:
                    c = tail_coef[side] = table.flat
                j = 4 * i
                out.append(c[j] + s * (c[j + 1] + s * (c[j + 2] + s * c[j + 3])))
        return out
