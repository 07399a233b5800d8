"""Gaussian kernel sums: the exact Nadaraya–Watson evaluation and FFT convolutions.

The GRNN of Specht's clustered form predicts, at a query x,

    ŷ(x) = Σᵢ Aᵢ kᵢ(x) / Σᵢ Bᵢ kᵢ(x),   kᵢ(x) = exp(−‖x − cᵢ‖² / 2σ²)

(centres cᵢ in scaled units). `nw` evaluates it exactly; `gaussian_spectrum` gives the
DFT of the sampled kernel, with which the sums at every point of a regular lattice are
one FFT convolution (`convolve`): the σ search and the streaming table use it.

Every exponent is shifted by its maximum, so the nearest centre has weight 1 and the
denominator is at least its count: never 0/0, even 1e300 away from the data.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.fft as sfft

__all__ = ["convolve", "gaussian_spectrum", "lattice_sums", "nw", "nw_1d"]

# Elements of a kernel matrix held at once (8 bytes each → 16 MB per temporary).
_CHUNK_ELEMENTS = 2_000_000
# Centres whose weight relative to the nearest one is below exp(-_CUTOFF**2 / 2) are
# dropped by the 1-D windowed evaluation (e^-72 ≈ 5e-32: far below double rounding).
_CUTOFF = 12.0
# Elements per temporary of `nw_beyond`: small enough to stay in a core's cache.
_CACHE_ELEMENTS = 1 << 15
# Beyond this distance the exponent's factors are clipped (no inf·0); far below overflow.
_FAR = 1e300
# `lattice_sums`: queries whose window holds more centres than this take the FFT bands.
_DIRECT_WINDOW = 8
# A band's sum must reach this fraction of its tilted total to count as resolved (the
# FFT's rounding is ~1e-16 of that total: ~1e-11 relative).
_BAND_RTOL = 1e-5
# The widest band of `lattice_sums`, in σ (the FFT's length grows with it).
_MAX_BAND_SIGMAS = 4.0
# Elements of a batch of band transforms (complex: 16 bytes each).
_BAND_ELEMENTS = 1 << 20


def nw(q: np.ndarray, c: np.ndarray, a: np.ndarray, b: np.ndarray, sigma) -> np.ndarray:
    """Exact clustered NW at scaled queries q (m, d) from centres c (p, d).

    sigma: one width, or one per feature. One feature takes the windowed 1-D sum.
    """
    sig = np.broadcast_to(np.asarray(sigma, dtype=np.float64), (c.shape[1],))
    if c.shape[1] == 1:
        cc = c[:, 0]
        if cc.shape[0] > 1 and np.any(cc[1:] < cc[:-1]):
            order = np.argsort(cc, kind="stable")
            cc, a, b = cc[order], a[order], b[order]
        return nw_1d(q[:, 0], cc, a, b, float(sig[0]))
    return _nw_dense(q / sig, c / sig, a, b)


def _nw_dense(q: np.ndarray, c: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Exact NW with σ = 1 (inputs already divided by their σ), chunked over queries."""
    m = q.shape[0]
    out = np.empty(m)
    rows = max(1, _CHUNK_ELEMENTS // max(1, c.shape[0]))
    for start in range(0, m, rows):
        qq = q[start : start + rows]
        d2 = np.zeros((qq.shape[0], c.shape[0]))
        with np.errstate(over="ignore"):
            for j in range(q.shape[1]):  # per feature: no cancellation of ‖q‖²+‖c‖²−2q·c
                diff = qq[:, j, None] - c[None, :, j]
                d2 += diff * diff
        e = d2 * -0.5
        top = e.max(axis=1, keepdims=True)
        far = ~np.isfinite(top[:, 0])
        top[far] = 0.0
        e -= top
        np.exp(e, out=e)
        # Row-wise sums (not BLAS gemv or einsum, whose rounding depends on the batch's
        # shape): a stream cut into frames must get bit-identical values to the batch.
        with np.errstate(invalid="ignore", divide="ignore"):
            res = (e * a).sum(axis=1) / (e * b).sum(axis=1)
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


def nw_1d(
    q: np.ndarray,
    c: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    sigma: float,
    deriv: bool = False,
) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """Exact 1-D clustered NW (and optionally dŷ/dq) with sorted centres c.

    With n the nearest centre, s = c_n − q and δⱼ = cⱼ − c_n, the shifted exponent is
    −(‖cⱼ − q‖² − s²)/2σ² = −δⱼ(δⱼ + 2s)/2σ²: s is rounded once for all centres, so the
    weights stay exact to the last bits however far q lies from the data. Only centres
    within R = sqrt(s² + (12σ)²) of q are summed: every dropped centre has a weight below
    e^-72 times the nearest one's, and the cost is O(σ/h) per query, not O(n_centres).
    """
    q = np.asarray(q, dtype=np.float64)
    n_q = q.shape[0]
    if n_q == 0:
        return (np.empty(0), np.empty(0)) if deriv else np.empty(0)
    near, s, lo, hi = _windows(q, c, sigma)
    num, den, dn, dd = _window_sums(c, a, b, sigma, near, s, lo, hi, deriv)
    y = num / den
    if not deriv:
        return y
    # ŷ' = (Σ A(c−q)w / Σ Bw − ŷ Σ B(c−q)w / Σ Bw) / σ²
    return y, (dn / den - y * dd / den) / (sigma * sigma)


def _windows(
    q: np.ndarray, c: np.ndarray, sigma: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per query: its nearest centre, s = c_near − q, and the window [lo, hi) of the
    centres within sqrt(s² + (12σ)²) of it (`nw_1d`'s cut)."""
    n_c = c.shape[0]
    j = np.searchsorted(c, q)
    left, right = np.clip(j - 1, 0, n_c - 1), np.clip(j, 0, n_c - 1)
    near = np.where(np.abs(q - c[left]) <= np.abs(c[right] - q), left, right)
    s = np.clip(c[near] - q, -_FAR, _FAR)
    d0 = np.abs(s)
    # reach = sqrt(d0² + (12σ)²), written so that it cannot overflow
    cut = _CUTOFF * sigma
    reach = d0 + cut * (cut / (np.hypot(d0, cut) + d0))
    lo = np.minimum(np.searchsorted(c, q - reach, side="left"), near)
    hi = np.maximum(np.searchsorted(c, q + reach, side="right"), near + 1)
    return near, s, lo, hi


def _window_sums(c, a, b, sigma, near, s, lo, hi, deriv: bool):
    """Σ A w, Σ B w over each query's window (and with deriv Σ A(c−q)w, Σ B(c−q)w),
    w = exp(−δ(δ + 2s)/2σ²): the sums scaled by the nearest centre's weight."""
    n_q, n_c = near.shape[0], c.shape[0]
    num, den = np.empty(n_q), np.empty(n_q)
    dn, dd = (np.empty(n_q), np.empty(n_q)) if deriv else (None, None)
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
        delta = c[idx] - c[near[pos:end], None]
        ss = s[pos:end, None]
        with np.errstate(over="ignore"):
            e = delta * (delta + 2.0 * ss) * -inv
        # Each query's own window only, summed on its own (reduceat over the flattened
        # valid entries): a query's bits must not depend on the other queries of the call
        # (a stream's frame against the whole batch), as a padded row's sum would.
        w = np.exp(e[valid])
        rows = idx[valid]
        starts = np.concatenate([[0], np.cumsum(counts[pos : end - 1])])
        wa = w * a[rows]
        wb = w * b[rows]
        num[pos:end] = np.add.reduceat(wa, starts)
        den[pos:end] = np.add.reduceat(wb, starts)
        if deriv:
            diff = (delta + ss)[valid]
            dn[pos:end] = np.add.reduceat(wa * diff, starts)
            dd[pos:end] = np.add.reduceat(wb * diff, starts)
        pos = end
    return num, den, dn, dd


def nw_beyond(
    q: np.ndarray, c: np.ndarray, a: np.ndarray, b: np.ndarray, sigma: float, side: int
) -> tuple[np.ndarray, np.ndarray]:
    """`nw_1d(..., deriv=True)` for queries all beyond one end of the sorted centres
    (side 0: q ≤ c[0]; side 1: q ≥ c[-1]), where the nearest centre is that end's.

    The same exponent, −δⱼ(δⱼ + 2s)/2σ², over one contiguous slice of centres per chunk of
    queries (the reach of the chunk's nearest query), without per-query gathers: the
    tables' tails need thousands of such points, each weighing every centre within reach.
    """
    q = np.asarray(q, dtype=np.float64)
    y, dy = np.empty(q.shape[0]), np.empty(q.shape[0])
    if q.shape[0] == 0:
        return y, dy
    end = c[-1] if side else c[0]
    order = np.argsort(np.abs(q - end), kind="stable")  # nearest first: widest reach
    s_all = np.clip(end - q[order], -_FAR, _FAR)
    inv = 1.0 / (2.0 * sigma * sigma)
    cut = _CUTOFF * sigma
    pos = 0
    while pos < order.shape[0]:
        d0 = abs(float(s_all[pos]))
        reach = d0 + cut * (cut / (np.hypot(d0, cut) + d0))
        if side:
            first = int(np.searchsorted(c, float(q[order[pos]]) - reach, side="left"))
            cs, ca, cb = c[first:], a[first:], b[first:]
        else:
            last = int(np.searchsorted(c, float(q[order[pos]]) + reach, side="right"))
            cs, ca, cb = c[:last], a[:last], b[:last]
        rows = max(1, _CACHE_ELEMENTS // max(1, cs.shape[0]))
        stop = min(order.shape[0], pos + rows)
        s = s_all[pos:stop, None]
        delta = (cs - end)[None, :]
        with np.errstate(over="ignore"):
            w = np.exp(delta * (delta + 2.0 * s) * -inv)
        wa, wb = w * ca, w * cb
        den = wb.sum(axis=1)
        yy = wa.sum(axis=1) / den
        diff = delta + s
        rows_out = order[pos:stop]
        y[rows_out] = yy
        dy[rows_out] = ((wa * diff).sum(axis=1) / den - yy * (wb * diff).sum(axis=1) / den) / (
            sigma * sigma
        )
        pos = stop
    return y, dy


def lattice_sums(
    q: np.ndarray, c: np.ndarray, a: np.ndarray, b: np.ndarray, width: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact Gaussian sums at lattice points q from centres on the same lattice, scaled
    by the nearest centre's weight: (num, den, log_scale) with

        Σⱼ aⱼ exp(−(q − cⱼ)²/2w²) = num·e^log_scale   (den likewise with b),

    log_scale = −d0²/2w², d0 the distance from q to its nearest centre. q, c: integer
    lattice indices (c sorted and distinct); b > 0; width w: σ in lattice steps. Centres
    below e^-72 of the nearest one's weight are dropped, as `nw_1d` drops them, so that
    sums from several sets of centres (the columns of a 2-D lattice, the runs of a
    training set) combine exactly in log space.

    A query whose window of centres is small takes `nw_1d`'s windowed sum. The others lie
    in gaps of the centres wider than several σ (a held-out block of a single run, a run
    longer than the others); per gap and side, the sum over that side's centres at
    distance i from its end e is, for a query at distance s from e,

        Σᵢ rᵢ exp(−(i² + 2is)/2w²)   (the scale exp(−s²/2w²) taken out).

    The queries are taken in bands [s₀, s₀ + Δ): with the centres tilted by exp(−i·s₀/w²),
    a band is one FFT correlation of the tilted centres with the plain Gaussian,
    exp(−(i + p)²/2w²) at p = s − s₀, times exp(p²/2w²). The tilt keeps every term of
    the band's sums of order of its nearest query's, so the FFT's rounding (about 1e-16
    of the tilted total) stays relative; Δ keeps the band's last sum above 1e-4 of that
    total, and any sum that still falls below 1e-5 of it is summed directly. All bands of
    a gap share one FFT length and the plain kernel: one batched transform.
    """
    q = np.asarray(q, dtype=np.int64)
    c = np.asarray(c, dtype=np.int64)
    width = float(width)
    n_q = q.shape[0]
    num, den = np.empty(n_q), np.empty(n_q)
    if n_q == 0:
        return num, den, np.empty(0)
    n_c = c.shape[0]
    gap = np.searchsorted(c, q, side="right")  # the centres ≤ q are c[:gap]
    far = float(2 * (np.abs(q).max() + np.abs(c).max()) + 1)
    d_left = np.where(gap > 0, q - c[np.maximum(gap - 1, 0)], far)
    d_right = np.where(gap < n_c, c[np.minimum(gap, n_c - 1)] - q, far)
    d0 = np.minimum(d_left, d_right)
    log_scale = -0.5 * (d0 / width) ** 2
    # at most one centre per cell: a bound on the window of the direct sum
    reach = np.sqrt(d0 * d0 + (_CUTOFF * width) ** 2)
    window = np.maximum(0.0, np.floor(reach - d_left) + 1) + np.maximum(
        0.0, np.floor(reach - d_right) + 1
    )
    direct = window > 1  # a window of one: the nearest centre alone (weight 1)
    alone = np.flatnonzero(~direct)
    nearest = np.where(d_left[alone] <= d_right[alone], gap[alone] - 1, gap[alone])
    num[alone], den[alone] = a[nearest], b[nearest]
    wide = np.flatnonzero(window > _DIRECT_WINDOW)
    if wide.size:
        order = wide[np.argsort(gap[wide], kind="stable")]
        bounds = np.flatnonzero(np.diff(gap[order])) + 1
        for rows in np.split(order, bounds):
            n_g, d_g, ok = _gap_sums(q[rows], int(gap[rows[0]]), c, a, b, width, log_scale[rows])
            num[rows[ok]], den[rows[ok]] = n_g[ok], d_g[ok]
            direct[rows[ok]] = False
    if direct.any():
        sel = np.flatnonzero(direct)
        cf = c.astype(np.float64)
        near, s, lo, hi = _windows(q[sel].astype(np.float64), cf, width)
        num[sel], den[sel], _, _ = _window_sums(cf, a, b, width, near, s, lo, hi, False)
    return num, den, log_scale


def _gap_sums(q, k, c, a, b, width, log_scale):
    """`lattice_sums` of queries q that all lie in the gap between centres c[k − 1] and
    c[k] (either may be missing), from the tilted FFT bands of each side; ok is False
    where a sum was not resolved (left to the direct sum)."""
    num, den = np.zeros(q.shape[0]), np.zeros(q.shape[0])
    ok = np.ones(q.shape[0], dtype=bool)
    sides = []
    if k > 0:  # centres ≤ q, by distance from c[k − 1]
        sides.append((q - c[k - 1], c[k - 1] - c[k - 1 :: -1], a[k - 1 :: -1], b[k - 1 :: -1]))
    if k < c.shape[0]:  # centres > q, by distance from c[k]
        sides.append((c[k] - q, c[k:] - c[k], a[k:], b[k:]))
    for dist, offsets, sa, sb in sides:
        t_a, t_b, side_ok = _tilted_bands(dist, offsets, sa, sb, width)
        # each side's scale exp(−dist²/2w²) against the nearest centre's
        rel = np.exp(np.minimum(-0.5 * (dist / width) ** 2 - log_scale, 0.0))
        num += t_a * rel
        den += t_b * rel
        ok &= side_ok
    return num, den, ok


def _tilted_bands(dist, offsets, ra, rb, width):
    """Σᵢ rᵢ exp(−(i² + 2is)/2w²) for the query distances s = dist (≥ 0) from one side's
    end, over that side's centres at offsets i (sorted, offsets[0] = 0), and a mask of
    the sums the FFT resolved (`lattice_sums`)."""
    w2 = width * width
    n_q = dist.shape[0]
    t_a, t_b = np.zeros(n_q), np.zeros(n_q)
    ok = np.zeros(n_q, dtype=bool)
    s_min = int(dist.min())
    reach = int(math.ceil(math.sqrt(s_min * s_min + (_CUTOFF * width) ** 2) - s_min)) + 1
    keep = offsets <= reach
    length = int(offsets[keep][-1]) + 1
    r = np.zeros((2, length))
    r[0, offsets[keep]] = ra[keep]
    r[1, offsets[keep]] = rb[keep]
    i = np.arange(length, dtype=np.float64)
    # One band width for all: the tilted total only falls as the bands move out, so the
    # nearest band's keeps every band's last sum above 10·_BAND_RTOL of its total.
    total = float(np.einsum("i,i->", r[1], np.exp(-i * (s_min / w2))))  # no BLAS threads
    ratio = float(rb[0]) / (10.0 * _BAND_RTOL * total)
    if ratio <= 1.0:  # too close to too many centres for a band: left to the direct sum
        return t_a, t_b, ok
    band = max(1, int(min(_MAX_BAND_SIGMAS * width, width * math.sqrt(2.0 * math.log(ratio)))))
    index = (dist - s_min) // band
    present = np.zeros(int(index.max()) + 1, dtype=bool)
    present[index] = True
    bands = np.flatnonzero(present)  # the bands holding queries, and each query's
    which = (np.cumsum(present) - 1)[index]
    starts = (s_min + bands * band).astype(np.float64)
    p = dist - (s_min + index * band)  # position within its band, 0 … band − 1
    n_fft = int(sfft.next_fast_len(length + band, real=True))
    t = np.arange(n_fft, dtype=np.float64)
    f_kernel = sfft.rfft(np.exp(-(t * t) / (2.0 * w2)))
    back = np.exp(0.5 * (p * p) / w2)  # the plain kernel's exp(−p²/2w²), undone
    per_chunk = max(1, _BAND_ELEMENTS // n_fft)
    for first in range(0, bands.shape[0], per_chunk):
        stop = min(bands.shape[0], first + per_chunk)
        tilted = r[None, :, :] * np.exp(-np.outer(starts[first:stop], i) / w2)[:, None, :]
        totals = tilted[:, 1, :].sum(axis=1)
        corr = sfft.irfft(np.conj(sfft.rfft(tilted, n_fft, axis=-1)) * f_kernel, n_fft, axis=-1)
        rows = np.flatnonzero((which >= first) & (which < stop))
        b_row, pos = which[rows] - first, p[rows]
        t_a[rows] = corr[b_row, 0, pos] * back[rows]
        t_b[rows] = corr[b_row, 1, pos] * back[rows]
        ok[rows] = corr[b_row, 1, pos] >= _BAND_RTOL * totals[b_row]
    return t_a, t_b, ok


def gaussian_spectrum(
    shape: tuple[int, ...],
    pad: tuple[int, ...],
    steps,
    sigma,
    deriv_axis: int | None = None,
) -> np.ndarray:
    """DFT of the separable sampled Gaussian on a lattice (per axis: `shape` points of
    spacing `steps`, zero-padded to `pad`), for `convolve`; the last axis is real.

    sigma: one width, or one per axis. With `deriv_axis`, that axis's factor is the
    kernel of d/dx Σ A k(x − c), namely (c − x)/σ² · k: odd, so its DFT is imaginary.
    """
    d = len(shape)
    steps = np.broadcast_to(np.asarray(steps, dtype=np.float64), (d,))
    sig = np.broadcast_to(np.asarray(sigma, dtype=np.float64), (d,))
    spec = None
    for j in range(d):
        n_j, p_j = int(shape[j]), int(pad[j])
        k = np.arange(n_j)
        u = k * steps[j]
        g = np.exp(-(u * u) / (2.0 * sig[j] * sig[j]))
        kernel = np.zeros(p_j)
        if j == deriv_axis:
            g = g * (-u / (sig[j] * sig[j]))  # at offset x − c = u: (c − x)/σ² = −u/σ²
            kernel[:n_j] = g
            if n_j > 1:
                kernel[p_j - k[1:]] = -g[1:]
        else:
            kernel[:n_j] = g
            if n_j > 1:
                kernel[p_j - k[1:]] = g[1:]
        f = sfft.rfft(kernel) if j == d - 1 else sfft.fft(kernel)
        if j != deriv_axis:
            f = f.real  # an even kernel: real spectrum
        view = [1] * d
        view[j] = f.shape[0]
        f = f.reshape(view)
        spec = f if spec is None else spec * f
    return spec


def padded_shape(shape: tuple[int, ...]) -> tuple[int, ...]:
    """FFT sizes per axis for a linear (not circular) convolution over `shape`."""
    return tuple(int(sfft.next_fast_len(int(2 * s - 1), real=True)) if s > 1 else 1 for s in shape)


def convolve(spectra: np.ndarray, kernel: np.ndarray, pad: tuple[int, ...], shape) -> np.ndarray:
    """Inverse DFT of spectra × kernel over the last len(pad) axes, cropped to `shape`.

    spectra: `sfft.rfftn(arrays, s=pad, axes=last axes)` of one or more lattice arrays.
    """
    d = len(pad)
    axes = tuple(range(spectra.ndim - d, spectra.ndim))
    out = sfft.irfftn(spectra * kernel, s=pad, axes=axes)
    crop = (Ellipsis, *(slice(0, int(s)) for s in shape))
    return out[crop]


def spectra(arrays: np.ndarray, pad: tuple[int, ...]) -> np.ndarray:
    """rfftn of lattice arrays over their last len(pad) axes, zero-padded to `pad`."""
    d = len(pad)
    axes = tuple(range(arrays.ndim - d, arrays.ndim))
    return sfft.rfftn(arrays, s=pad, axes=axes)
