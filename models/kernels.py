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

__all__ = ["convolve", "gaussian_spectrum", "nw", "nw_1d"]

# Elements of a kernel matrix held at once (8 bytes each → 16 MB per temporary).
_CHUNK_ELEMENTS = 2_000_000
# Centres whose weight relative to the nearest one is below exp(-_CUTOFF**2 / 2) are
# dropped by the 1-D windowed evaluation (e^-72 ≈ 5e-32: far below double rounding).
_CUTOFF = 12.0
# Elements per temporary of `nw_beyond`: small enough to stay in a core's cache.
_CACHE_ELEMENTS = 1 << 15
# Beyond this distance the exponent's factors are clipped (no inf·0); far below overflow.
_FAR = 1e300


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
    n_q, n_c = q.shape[0], c.shape[0]
    y = np.empty(n_q)
    dy = np.empty(n_q) if deriv else None
    if n_q == 0:
        return (y, dy) if deriv else y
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
        num = np.add.reduceat(wa, starts)
        den = np.add.reduceat(wb, starts)
        yy = num / den
        y[pos:end] = yy
        if deriv:
            # ŷ' = (Σ A(c−q)w / Σ Bw − ŷ Σ B(c−q)w / Σ Bw) / σ²
            diff = (delta + ss)[valid]
            dn = np.add.reduceat(wa * diff, starts)
            dd = np.add.reduceat(wb * diff, starts)
            dy[pos:end] = (dn / den - yy * dd / den) / (sigma * sigma)
        pos = end
    return (y, dy) if deriv else y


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


def lattice_beyond(
    q: np.ndarray,
    c: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    h: float,
    sigma: float,
    deriv: bool = False,
) -> tuple[np.ndarray, np.ndarray | None]:
    """Exact NW (and dŷ/dq) at lattice points q ≥ c[-1] from centres on the same lattice.

    q, c: integer lattice indices (c sorted, distinct), spacing h; a, b: the centres' sums.
    Far beyond the data a plain FFT convolution cannot resolve the sums (they fall below
    its rounding, a fraction ~1e-16 of the largest), and the direct sum costs every centre
    per query. Here the queries are taken in bands [S, S + Δ) of distance S from the end,
    and each band is one FFT correlation with the kernel divided by its value at S: within
    the band the largest terms are then of order one, so the FFT's rounding stays relative
    (Δ keeps them above e^-3 of it). Centres beyond the e^-72 reach of the band's nearest
    query are left out, as `nw_1d` does. Bands too narrow to pay for an FFT (very far out,
    where only a few centres count) take `nw_beyond`.
    """
    q = np.asarray(q, dtype=np.int64)
    c = np.asarray(c, dtype=np.int64)
    y = np.empty(q.shape[0])
    dy = np.empty(q.shape[0]) if deriv else None
    if q.shape[0] == 0:
        return y, dy
    end = int(c[-1])
    dist = q - end
    order = np.argsort(dist, kind="stable")
    sorted_dist = dist[order]
    span = end - int(c[0]) + 1
    r_a = np.zeros(span)  # by distance from the end: r[i] at lattice index end − i
    r_b = np.zeros(span)
    r_a[end - c] = a
    r_b[end - c] = b
    width2 = (sigma / h) ** 2  # σ² in cells²
    pos = 0
    while pos < order.shape[0]:
        s0 = int(sorted_dist[pos])
        band = max(1, int(math.floor(-s0 + math.sqrt(s0 * s0 + 6.0 * width2))))
        reach = min(span, int(math.ceil(-s0 + math.sqrt(s0 * s0 + 144.0 * width2))) + 1)
        if band < 128 and reach < 4096:  # far out: a few centres each, summed directly
            rest = order[pos:]
            y[rest], d_rest = nw_beyond(q[rest] * h, c * h, a, b, sigma, side=1)
            if deriv:
                dy[rest] = d_rest
            break
        stop = int(np.searchsorted(sorted_dist, s0 + band, side="left"))
        t = np.arange(reach + band - 1, dtype=np.float64)
        kernel = np.exp(-t * (t + 2.0 * s0) / (2.0 * width2))  # g(s0 + t) / g(s0)
        n_fft = int(sfft.next_fast_len(reach + band - 1, real=True))
        fr = sfft.rfft(np.stack([r_a[:reach], r_b[:reach]]), n_fft).conj()
        kernels = [kernel]
        if deriv:  # (c − q)/σ² = −(s0 + t)·h/σ² for centre distance i and query p, t = p + i
            kernels.append(kernel * (-(s0 + t) * h / (sigma * sigma)))
        fk = sfft.rfft(np.stack(kernels), n_fft)
        rows = order[pos:stop]
        p = sorted_dist[pos:stop] - s0
        corr = sfft.irfft(fr[None, :, :] * fk[:, None, :], n_fft)[:, :, :band]
        num, den = corr[0, 0, p], corr[0, 1, p]
        yy = num / den
        y[rows] = yy
        if deriv:
            dy[rows] = (corr[1, 0, p] - yy * corr[1, 1, p]) / den
        pos = stop
    return y, dy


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
