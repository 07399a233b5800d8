"""Wavelet-packet denoising with Birgé–Massart thresholds (docs/method.md §2–5).

The decomposition follows ``pywt.WaveletPacket(x, wavelet, mode="symmetric", maxlevel=L)``
node for node, but is computed level by level: all nodes of one level have the same length,
so they are stacked as the rows of a 2-D array and transformed with a single ``pywt.dwt``
call. Costs, the Coifman–Wickerhauser best basis, thresholding and the bottom-up
reconstruction are vectorised the same way. This keeps the per-call Python overhead
independent of the number of nodes (127 at level 6), which matters for the short windows
of the streaming compensator.

Public names:

- :func:`bm_threshold`, :func:`noise_sigma` — the Birgé–Massart penalised threshold
  (MATLAB ``wpbmpen``) and the MAD noise estimate.
- :func:`bm_level_thresholds` — the level-dependent variant (MATLAB ``wdcbm``).
- :func:`node_cost`, :func:`best_basis` — additive costs and the best basis of a packet
  tree given as a ``{path: coefficients}`` mapping (the straightforward form).
- :func:`wp_decompose` — all packet nodes as a ``{path: coefficients}`` mapping.
- :func:`wp_denoise` → :class:`WPDenoiseResult` — the whole denoiser.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import lru_cache
from itertools import product

import numpy as np
import pywt

__all__ = [
    "COSTS",
    "MODES",
    "THRESHOLDS",
    "WPDenoiseResult",
    "best_basis",
    "bm_level_thresholds",
    "bm_threshold",
    "node_cost",
    "noise_sigma",
    "wp_decompose",
    "wp_denoise",
]

COSTS = ("shannon", "log_energy", "threshold", "sure", "norm")
"""Names of the additive best-basis costs (§3); ``None`` means the full level-L basis."""
THRESHOLDS = ("bm", "bm_level", "none")
"""Threshold rules accepted by :func:`wp_denoise`."""
MODES = ("soft", "hard")
"""Thresholding modes accepted by :func:`wp_denoise`."""

_EXTENSION = "symmetric"  # MATLAB's default extension "sym" (§2)
_MAD_TO_SIGMA = 0.6745  # median(|N(0, 1)|)
_COSTS_WITH_PARAM = ("threshold", "sure", "norm")
_DEFAULT_ALPHA = {"bm": 2.0, "bm_level": 3.0}
_TINY = np.nextafter(0.0, 1.0)  # smallest positive double (subnormal)
_NEGATED_COSTS = ("shannon",)  # _elementwise_cost sums to −cost for these
_SMALL_TREE = 1 << 16  # buffer size up to which whole levels are processed at once
_BLOCK = 1 << 15  # elements per block when computing costs of a large tree
_ZERO_NOISE_REL = 1e-9  # σ below this fraction of max|x| counts as no noise at all


@dataclass(frozen=True)
class WPDenoiseResult:
    """Result of :func:`wp_denoise`.

    Attributes:
        signal: the denoised signal, exactly ``len(x)`` samples.
        threshold: the threshold used: a float for ``"bm"``, one value per level
            (index 0 = finest level 1) for ``"bm_level"``, 0.0 for ``"none"``.
        sigma: the noise level σ = median(|d|)/0.6745 of the level-1 detail packet.
        level: the decomposition level actually used.
        leaves: the leaf paths of the basis used, in natural (left-to-right) order.
        note: why the result deviates from the request (level reduced for a short signal,
            nothing to threshold), or None.
    """

    signal: np.ndarray
    threshold: float | np.ndarray
    sigma: float
    level: int
    leaves: list[str]
    note: str | None = None


# --------------------------------------------------------------------------------------
# Thresholds and noise level (§4)


def bm_threshold(
    details: np.ndarray | Sequence[float],
    sigma: float,
    alpha: float = 2.0,
    n: int | None = None,
) -> float:
    """Birgé–Massart penalised threshold (MATLAB ``wpbmpen``, docs/method.md §4).

    With c = |details| sorted in decreasing order, minimise over t = 1 … len(c)

        crit(t) = 2σ²·t·(α + ln(n/t)) − Σ_{k≤t} c_k²

    and return c_{t*} for the first minimiser t*.

    Args:
        details: detail coefficients, unsorted, any sign.
        sigma: noise standard deviation, > 0.
        alpha: sparsity parameter, > 1 (larger: sparser, i.e. a higher threshold).
        n: total number of coefficients the details were taken from (approximation
            included); defaults to ``len(details)`` and must not be smaller.

    Raises:
        ValueError: empty or non-finite details, σ ≤ 0, α ≤ 1, or n < len(details).
    """
    c = np.asarray(details, dtype=float).ravel()
    if c.size == 0:
        raise ValueError("details must not be empty")
    if not np.isfinite(c).all():
        raise ValueError("details must be finite (found NaN or inf)")
    sigma = _finite_float(sigma, "sigma")
    if sigma <= 0:
        raise ValueError(f"sigma must be > 0, got {sigma}")
    alpha = _finite_float(alpha, "alpha")
    if alpha <= 1:
        raise ValueError(f"alpha must be > 1, got {alpha}")
    if n is None:
        n = c.size
    n = _finite_float(n, "n")
    if n < c.size:
        raise ValueError(f"n must be >= len(details) = {c.size}, got {n:g}")

    c = np.sort(np.abs(c))[::-1]
    t = np.arange(1, c.size + 1, dtype=float)
    crit = 2.0 * sigma * sigma * t * (alpha + np.log(n / t)) - np.cumsum(c * c)
    return float(c[np.argmin(crit)])  # argmin returns the first minimiser


def noise_sigma(level1_detail: np.ndarray | Sequence[float]) -> float:
    """Noise level σ = median(|d|)/0.6745 of the level-1 detail coefficients d (§4)."""
    d = np.asarray(level1_detail, dtype=float).ravel()
    if d.size == 0:
        raise ValueError("level1_detail must not be empty")
    if not np.isfinite(d).all():
        raise ValueError("level1_detail must be finite (found NaN or inf)")
    return _median_abs(d) / _MAD_TO_SIGMA


def _median_abs(values: np.ndarray) -> float:
    """median(|values|) of a non-empty 1-D array; np.median's result, less overhead."""
    magnitude = np.abs(values)
    k = magnitude.size // 2
    if magnitude.size % 2:
        return float(np.partition(magnitude, k)[k])
    low, high = np.partition(magnitude, (k - 1, k))[k - 1 : k + 1]
    return float((low + high) / 2.0)


def bm_level_thresholds(
    x: np.ndarray | Sequence[float],
    wavelet: str = "sym6",
    level: int = 6,
    alpha: float = 3.0,
    m: float | None = None,
) -> np.ndarray:
    """Level-dependent Birgé–Massart thresholds (MATLAB ``wdcbm``, docs/method.md §4).

    On the J-level DWT of ``x`` (``pywt.wavedec``, symmetric extension), for j = 1 … J
    (1 = finest): n_j = min(round(M / (J + 2 − j)^α), len(d_j)) and thr_j = the
    (n_j + 1)-th largest |d_j| (0 when n_j = len(d_j)). ``round`` rounds halves up, as
    MATLAB does.

    Args:
        x: the signal (1-D, finite).
        wavelet: a discrete wavelet name known to PyWavelets.
        level: J; reduced like in :func:`wp_denoise` when ``x`` is too short.
        alpha: > 1; 3 is MATLAB's default for denoising.
        m: M, defaults to len(a_J), the length of the coarsest approximation.

    Returns:
        One threshold per level actually used; index 0 is the finest level 1.
    """
    signal = _as_signal(x)
    wav = _wavelet(wavelet)
    used, _ = _level_to_use(signal.size, wav, level)
    coeffs = pywt.wavedec(signal, wav, mode=_EXTENSION, level=used)
    return _bm_level_from_details(coeffs[:0:-1], coeffs[0].size, alpha, m)


def _bm_level_from_details(
    details: Sequence[np.ndarray], approx_len: int, alpha: float, m: float | None
) -> np.ndarray:
    """wdcbm thresholds from detail arrays given finest level first."""
    alpha = _finite_float(alpha, "alpha")
    if alpha <= 1:
        raise ValueError(f"alpha must be > 1, got {alpha}")
    m = float(approx_len) if m is None else _finite_float(m, "m")
    if m <= 0:
        raise ValueError(f"m must be > 0, got {m}")
    n_levels = len(details)
    thresholds = np.zeros(n_levels)
    for j in range(1, n_levels + 1):
        d = np.abs(np.asarray(details[j - 1], dtype=float).ravel())
        n_j = min(math.floor(m / (n_levels + 2 - j) ** alpha + 0.5), d.size)
        if n_j < d.size:
            k = d.size - 1 - n_j  # the (n_j + 1)-th largest, in ascending order
            thresholds[j - 1] = np.partition(d, k)[k]
    return thresholds


# --------------------------------------------------------------------------------------
# Costs and best basis (§3)


def node_cost(coeffs: np.ndarray | Sequence[float], cost: str, param: float | None = None) -> float:
    """Additive cost of one packet node's coefficients s (docs/method.md §3; 0·ln 0 = 0).

    - ``shannon``: −Σ s²·ln(s²) over s ≠ 0
    - ``log_energy``: Σ ln(s²) over s ≠ 0
    - ``threshold`` (p ≥ 0): #{|s| > p}
    - ``sure`` (p ≥ 0): n − 2·#{|s| ≤ p} + Σ min(s², p²)
    - ``norm`` (p ≥ 1): Σ |s|^p
    """
    param = _check_cost(cost, param)
    values = np.asarray(coeffs, dtype=float).ravel()
    total = float(_elementwise_cost(values, cost, param).sum())
    return -total if cost in _NEGATED_COSTS else total


def best_basis(
    nodes: Mapping[str, np.ndarray],
    level: int,
    cost: str | None = "shannon",
    param: float | None = None,
) -> list[str]:
    """Coifman–Wickerhauser best basis (MATLAB ``besttree``, docs/method.md §3).

    Bottom-up from depth ``level − 1`` to 0, a node stays split when the (best) costs of
    its two children add up to strictly less than its own cost, and that sum becomes its
    cost; otherwise it becomes a leaf (ties merge). ``cost=None`` returns the full
    level-``level`` basis.

    Args:
        nodes: coefficients of every node of the full tree down to ``level``, keyed by
            pywt path ("" = the signal, "a", "d", "aa", …).
        level: depth of the full tree.
        cost: one of :data:`COSTS`, or None.
        param: the parameter p of ``threshold``, ``sure`` and ``norm``.

    Returns:
        Leaf paths in natural order, e.g. ``["aaa", "aad", "ad", "d"]``.
    """
    level = _check_level(level, minimum=0)
    if cost is None:
        return list(_paths(level))
    param = _check_cost(cost, param)

    def own_cost(path: str) -> float:
        if path not in nodes:
            raise ValueError(f"nodes has no entry for path {path!r}")
        return node_cost(nodes[path], cost, param)

    best = {path: own_cost(path) for path in _paths(level)}
    split: set[str] = set()
    for depth in range(level - 1, -1, -1):
        for path in _paths(depth):
            own = own_cost(path)
            children = best[path + "a"] + best[path + "d"]
            if children < own:
                split.add(path)
                best[path] = children
            else:
                best[path] = own

    def leaves(path: str) -> list[str]:
        return leaves(path + "a") + leaves(path + "d") if path in split else [path]

    return leaves("")


def wp_decompose(
    x: np.ndarray | Sequence[float], wavelet: str = "sym6", level: int = 6
) -> dict[str, np.ndarray]:
    """All nodes of the full wavelet-packet tree of ``x`` down to ``level``.

    Equal to the node data of ``pywt.WaveletPacket(x, wavelet, "symmetric", maxlevel=level)``
    (root "" included); ``level`` is not reduced here.
    """
    signal = _as_signal(x)
    stacks = _decompose(signal, _wavelet(wavelet), _check_level(level))
    return {
        path: stacks[depth][i].copy()
        for depth in range(len(stacks))
        for i, path in enumerate(_paths(depth))
    }


# --------------------------------------------------------------------------------------
# The denoiser (§2–5)


def wp_denoise(
    x: np.ndarray | Sequence[float],
    wavelet: str = "sym6",
    level: int = 6,
    alpha: float | None = None,
    mode: str = "soft",
    best_basis: str | None = "shannon",
    threshold: str = "bm",
    *,
    threshold_value: float | np.ndarray | Sequence[float] | None = None,
    cost_param: float | None = None,
) -> WPDenoiseResult:
    """Wavelet-packet denoising with Birgé–Massart thresholds (docs/method.md §2–5).

    Decompose ``x`` as ``pywt.WaveletPacket(x, wavelet, "symmetric", maxlevel=L)``, choose
    the best basis, threshold every leaf but the approximation (the leftmost, all-"a"
    leaf), and reconstruct exactly ``len(x)`` samples.

    Args:
        x: the signal, 1-D and finite, at least one filter length long.
        wavelet: a discrete wavelet name known to PyWavelets.
        level: requested depth L; reduced to ``pywt.dwt_max_level(N, filter_len)`` (but
            at least 1) for short signals, with a ``note`` in the result.
        alpha: Birgé–Massart α > 1. None uses the method's default: 2 for ``"bm"``, 3 for
            ``"bm_level"`` (MATLAB ``wdcbm``'s denoising default).
        mode: ``"soft"``: sign(s)·max(|s| − thr, 0); ``"hard"``: s·(|s| > thr), strictly
            greater as in MATLAB.
        best_basis: a cost name from :data:`COSTS` (default ``"shannon"``) or None for the
            full level-L basis.
        threshold: ``"bm"`` (one global threshold, MATLAB ``wpbmpen``), ``"bm_level"``
            (per-level thresholds from the DWT, MATLAB ``wdcbm``, applied to each leaf by
            its depth; on the DWT tree this is MATLAB's level-dependent denoising), or
            ``"none"`` (reconstruction only).
        threshold_value: a frozen threshold: a float for ``"bm"``, per-level values
            (finest first, at least the level used; extra coarser entries are ignored)
            for ``"bm_level"``. Skips the σ/threshold estimation, so it also works on a
            window without noise.
        cost_param: the parameter p of the ``threshold``, ``sure`` and ``norm`` costs.

    Raises:
        ValueError: non-1-D, non-finite or too short input; unknown names; σ = 0 when the
            threshold has to be estimated.
    """
    signal = _as_signal(x)
    wav = _wavelet(wavelet)
    if mode not in MODES:
        raise ValueError(f"unknown mode {mode!r}; valid choices: {', '.join(MODES)}")
    if threshold not in THRESHOLDS:
        raise ValueError(f"unknown threshold {threshold!r}; valid choices: {', '.join(THRESHOLDS)}")
    cost = best_basis
    param = None if cost is None else _check_cost(cost, cost_param)
    used, note = _level_to_use(signal.size, wav, level)

    frozen = None
    if threshold_value is not None:
        if threshold == "none":
            raise ValueError("threshold_value is not used with threshold='none'")
        frozen = _check_frozen(threshold_value, threshold, used)
    if threshold != "none" and frozen is None:
        alpha = _DEFAULT_ALPHA[threshold] if alpha is None else alpha
        alpha = _finite_float(alpha, "alpha")
        if alpha <= 1:
            raise ValueError(f"alpha must be > 1, got {alpha}")

    stacks = _decompose(signal, wav, used)
    sigma = _median_abs(stacks[1][1]) / _MAD_TO_SIGMA  # node "d"
    leaf_rows, leaves = _best_tree(stacks, cost, param)
    # Thresholds act on the leaves except the approximation: row 0 at its depth.
    approx_depth = next(d for d, rows in enumerate(leaf_rows) if rows[0])
    has_details = len(leaves) > 1

    if threshold == "none":
        thr_out: float | np.ndarray = 0.0
        per_depth = None
    elif threshold == "bm":
        if frozen is not None:
            thr = float(frozen)
        elif has_details:
            _require_noise(sigma, signal)
            details = np.concatenate(
                [
                    stacks[d][rows].ravel()
                    for d, rows in enumerate(_detail_rows(leaf_rows, approx_depth))
                    if rows.any()
                ]
            )
            n_total = sum(int(rows.sum()) * stacks[d].shape[1] for d, rows in enumerate(leaf_rows))
            thr = bm_threshold(details, sigma, alpha, n=n_total)
        else:
            thr = 0.0
        thr_out = thr
        per_depth = [thr] * (used + 1)
    else:  # bm_level
        if frozen is not None:
            level_thr = np.array(frozen, dtype=float)
        else:
            _require_noise(sigma, signal)
            # The DWT details d_j are the packet nodes "a"*(j-1) + "d": row 1 of depth j.
            dwt_details = [stacks[j][1] for j in range(1, used + 1)]
            level_thr = _bm_level_from_details(dwt_details, stacks[used].shape[1], alpha, None)
        thr_out = level_thr
        per_depth = [0.0, *level_thr.tolist()]  # depth 0 (root) holds no detail leaf

    if not has_details:
        reason = "best basis is the root node: nothing to threshold"
        note = reason if note is None else f"{note}; {reason}"
    out = _reconstruct(stacks, wav, leaf_rows, approx_depth, per_depth, mode)
    return WPDenoiseResult(
        signal=out, threshold=thr_out, sigma=sigma, level=used, leaves=leaves, note=note
    )


# --------------------------------------------------------------------------------------
# Vectorised internals


def _decompose(signal: np.ndarray, wavelet: pywt.Wavelet, level: int) -> list[np.ndarray]:
    """Full packet tree as one 2-D array per depth; rows in natural (path) order.

    The arrays are views into one contiguous buffer, so that element-wise costs can be
    computed for the whole tree in one pass (see :func:`_tree_costs`).
    """
    lengths = [signal.size]
    for _ in range(level):
        lengths.append(pywt.dwt_coeff_len(lengths[-1], wavelet.dec_len, _EXTENSION))
    sizes = [(1 << depth) * n for depth, n in enumerate(lengths)]
    buffer = np.empty(sum(sizes))
    offsets = np.cumsum([0, *sizes])
    stacks = [buffer[offsets[d] : offsets[d + 1]].reshape(1 << d, n) for d, n in enumerate(lengths)]
    stacks[0][0] = signal
    for depth in range(level):
        approx, detail = pywt.dwt(stacks[depth], wavelet, mode=_EXTENSION, axis=-1)
        # Interleave rows so that children p+"a", p+"d" follow each other: natural order.
        pairs = stacks[depth + 1].reshape(-1, 2, lengths[depth + 1])
        pairs[:, 0] = approx
        pairs[:, 1] = detail
    return stacks


def _tree_costs(stacks: list[np.ndarray], cost: str, param: float | None) -> list[np.ndarray]:
    """Cost of every node, one array per depth.

    A small tree is done in one element-wise pass over its buffer (fewest calls); a large
    one in blocks of whole rows, so that temporaries stay in cache. Each row is summed on
    its own either way, so the costs equal :func:`node_cost` of the row.
    """
    base = stacks[0].base
    if base.size > _SMALL_TREE:
        costs = []
        for stack in stacks:
            rows_per_block = max(1, _BLOCK // stack.shape[1])
            level_costs = np.empty(stack.shape[0])
            for i in range(0, stack.shape[0], rows_per_block):
                block = stack[i : i + rows_per_block]
                level_costs[i : i + rows_per_block] = _elementwise_cost(block, cost, param).sum(
                    axis=-1
                )
            costs.append(level_costs)
        return costs
    terms = _elementwise_cost(base, cost, param)
    costs, offset = [], 0
    for stack in stacks:
        costs.append(terms[offset : offset + stack.size].reshape(stack.shape).sum(axis=-1))
        offset += stack.size
    return costs


def _elementwise_cost(values: np.ndarray, cost: str, param: float | None) -> np.ndarray:
    """Per-coefficient terms whose sum over a node is its additive cost (§3).

    For the costs in :data:`_NEGATED_COSTS` the sum is the negated cost.
    """
    if cost == "shannon":
        # s²·ln s²; the sign is applied to the sums (exact, and one pass less).
        s2 = values * values
        # max(s², smallest subnormal) leaves every s² > 0 unchanged and makes 0·ln 0 = 0.
        terms = np.maximum(s2, _TINY)
        np.log(terms, out=terms)
        return np.multiply(terms, s2, out=terms)
    magnitude = np.abs(values)
    if cost == "log_energy":
        # ln(s²) = 2·ln|s|: no underflow of s² for tiny s.
        return 2.0 * np.log(magnitude, out=np.zeros_like(magnitude), where=magnitude > 0)
    if cost == "threshold":
        return (magnitude > param).astype(float)
    if cost == "sure":
        # n − 2·#{|s| ≤ p} + Σ min(s², p²), one term per coefficient.
        return 1.0 - 2.0 * (magnitude <= param) + np.minimum(values * values, param * param)
    if cost == "norm":
        return magnitude**param
    raise ValueError(f"unknown cost {cost!r}; valid choices: {', '.join(COSTS)}, or None")


def _best_tree(
    stacks: list[np.ndarray], cost: str | None, param: float | None
) -> tuple[list[np.ndarray], list[str]]:
    """Best basis (same rule as :func:`best_basis`): leaf masks per depth, leaf paths.

    The comparisons run on Python floats (the same IEEE additions as numpy's): for at most
    127 nodes this is cheaper than a dozen small-array numpy calls per level.
    """
    level = len(stacks) - 1
    masks = [np.zeros(1 << depth, dtype=bool) for depth in range(level + 1)]
    if cost is None:
        masks[level][:] = True
        return masks, list(_paths(level))
    sign = -1.0 if cost in _NEGATED_COSTS else 1.0
    own = [[sign * c for c in costs.tolist()] for costs in _tree_costs(stacks, cost, param)]
    best = own[level]
    split: list[list[bool]] = [[] for _ in range(level)]
    for depth in range(level - 1, -1, -1):
        merged = []
        for i, own_cost in enumerate(own[depth]):
            children = best[2 * i] + best[2 * i + 1]
            keep_split = children < own_cost  # ties merge
            split[depth].append(keep_split)
            merged.append(children if keep_split else own_cost)
        best = merged
    # Top-down from the root: a split node passes its children on, others are leaves.
    frontier = [0]
    leaves = []
    for depth in range(level):
        children = []
        for i in frontier:
            if split[depth][i]:
                children += (2 * i, 2 * i + 1)
            else:
                masks[depth][i] = True
                leaves.append(_paths(depth)[i])
        frontier = children
    masks[level][frontier] = True
    leaves += (_paths(level)[i] for i in frontier)
    # No leaf is a prefix of another, so lexicographic order ("a" < "d") is left to right.
    return masks, sorted(leaves)


def _reconstruct(
    stacks: list[np.ndarray],
    wavelet: pywt.Wavelet,
    leaf_rows: list[np.ndarray],
    approx_depth: int,
    per_depth: Sequence[float] | None,
    mode: str,
) -> np.ndarray:
    """Threshold the detail leaves and rebuild the signal bottom-up, level by level.

    Whole levels are thresholded and transformed at once; rows that are not leaves carry
    values that are never used (cheaper than selecting rows, for short windows).
    """
    if stacks[0].base.size > _SMALL_TREE:
        return _reconstruct_selected(stacks, wavelet, leaf_rows, approx_depth, per_depth, mode)
    depths = [depth for depth, rows in enumerate(leaf_rows) if rows.any()]
    shallowest, deepest = depths[0], depths[-1]
    thresholded = stacks
    if per_depth is not None:
        # One element-wise pass over the buffer span holding every depth with leaves.
        base = stacks[0].base
        sizes = [stack.size for stack in stacks]
        start, stop = sum(sizes[:shallowest]), sum(sizes[: deepest + 1])
        thr = per_depth[shallowest]
        if any(per_depth[d] != thr for d in range(shallowest, deepest + 1)):
            thr = np.repeat(per_depth[shallowest : deepest + 1], sizes[shallowest : deepest + 1])
        span = _apply_threshold(base[start:stop], thr, mode)
        thresholded = list(stacks)
        offset = 0
        for depth in range(shallowest, deepest + 1):
            thresholded[depth] = span[offset : offset + sizes[depth]].reshape(stacks[depth].shape)
            offset += sizes[depth]
        thresholded[approx_depth][0] = stacks[approx_depth][0]  # approximation kept (KEEPAPP)

    current = thresholded[deepest]
    for depth in range(deepest - 1, -1, -1):
        rebuilt = pywt.idwt(current[0::2], current[1::2], wavelet, mode=_EXTENSION, axis=-1)
        # pywt trims a reconstruction to its node's length (WaveletPacket.reconstruct).
        rebuilt = rebuilt[:, : stacks[depth].shape[1]]
        leaves = leaf_rows[depth]
        current = (
            np.where(leaves[:, np.newaxis], thresholded[depth], rebuilt)
            if leaves.any()
            else rebuilt
        )
    return np.array(current[0])


def _reconstruct_selected(
    stacks: list[np.ndarray],
    wavelet: pywt.Wavelet,
    leaf_rows: list[np.ndarray],
    approx_depth: int,
    per_depth: Sequence[float] | None,
    mode: str,
) -> np.ndarray:
    """As :func:`_reconstruct`, touching only the rows in the tree (for long signals)."""
    deepest = max(depth for depth, rows in enumerate(leaf_rows) if rows.any())
    current = None
    needed = np.zeros(0, dtype=bool)  # rows of the depth below that are in the tree
    for depth in range(deepest, -1, -1):
        # Rows left unset are not in the tree and are never read.
        level = np.empty(stacks[depth].shape)
        split = needed[0::2] if current is not None else np.zeros(level.shape[0], dtype=bool)
        if split.any():
            idx = np.flatnonzero(split)
            rebuilt = pywt.idwt(
                current[2 * idx], current[2 * idx + 1], wavelet, mode=_EXTENSION, axis=-1
            )
            # pywt trims a reconstruction to its node's length (WaveletPacket.reconstruct).
            level[idx] = rebuilt[:, : level.shape[1]]
        leaves = leaf_rows[depth]
        if leaves.any():
            idx = np.flatnonzero(leaves)
            values = stacks[depth][idx]
            if per_depth is not None:
                values = _apply_threshold(values, per_depth[depth], mode)
                if depth == approx_depth:
                    values[0] = stacks[depth][0]  # approximation kept (KEEPAPP); idx[0] == 0
            level[idx] = values
        needed = split | leaves
        current = level
    return current[0].copy()


def _detail_rows(leaf_rows: list[np.ndarray], approx_depth: int) -> list[np.ndarray]:
    """Leaf masks without the approximation leaf."""
    rows = [mask.copy() for mask in leaf_rows]
    rows[approx_depth][0] = False
    return rows


def _apply_threshold(values: np.ndarray, thr: float | np.ndarray, mode: str) -> np.ndarray:
    if mode == "soft":
        # sign(v)·max(|v| − thr, 0), computed as v − clip(v, −thr, thr): the same IEEE
        # operation on every kept value (v − thr or v + thr), so bit-identical but for
        # the sign of zeros, in three passes instead of five.
        return values - np.minimum(np.maximum(values, -thr), thr)
    return np.where(np.abs(values) > thr, values, 0.0)  # strictly greater, as MATLAB


@lru_cache(maxsize=32)
def _paths(depth: int) -> tuple[str, ...]:
    """All paths of one depth in natural order ("a" before "d")."""
    return tuple("".join(p) for p in product("ad", repeat=depth))


# --------------------------------------------------------------------------------------
# Validation


def _as_signal(x: np.ndarray | Sequence[float]) -> np.ndarray:
    signal = np.asarray(x, dtype=float)
    if signal.ndim != 1:
        raise ValueError(f"x must be 1-D, got an array of shape {signal.shape}")
    signal = np.ascontiguousarray(signal)
    if not np.isfinite(signal).all():
        bad = int(np.flatnonzero(~np.isfinite(signal))[0])
        raise ValueError(f"x must be finite: sample {bad} is {signal[bad]}")
    return signal


@lru_cache(maxsize=64)
def _wavelet_by_name(name: str) -> pywt.Wavelet:
    if name not in pywt.wavelist(kind="discrete"):
        valid = ", ".join(pywt.wavelist(kind="discrete"))
        raise ValueError(f"unknown wavelet {name!r}; valid choices: {valid}")
    return pywt.Wavelet(name)


def _wavelet(wavelet: str | pywt.Wavelet) -> pywt.Wavelet:
    if isinstance(wavelet, pywt.Wavelet):
        return wavelet
    if not isinstance(wavelet, str):
        raise ValueError(f"wavelet must be a name such as 'sym6', got {wavelet!r}")
    return _wavelet_by_name(wavelet)


def _check_level(level: int, minimum: int = 1) -> int:
    if isinstance(level, bool) or not isinstance(level, numbers.Integral) or level < minimum:
        raise ValueError(f"level must be an integer >= {minimum}, got {level!r}")
    return int(level)


def _level_to_use(n_samples: int, wavelet: pywt.Wavelet, level: int) -> tuple[int, str | None]:
    """Largest level <= requested that fits the signal (at least 1), and a note if reduced."""
    level = _check_level(level)
    filter_len = wavelet.dec_len
    if n_samples < filter_len:
        raise ValueError(
            f"x is too short: {n_samples} samples, need at least {filter_len} "
            f"(one filter length of {wavelet.name})"
        )
    fits = max(1, pywt.dwt_max_level(n_samples, filter_len))
    if level <= fits:
        return level, None
    return fits, f"level reduced from {level} to {fits}: {n_samples} samples"


def _check_cost(cost: str | None, param: float | None) -> float | None:
    if cost not in COSTS:
        raise ValueError(f"unknown cost {cost!r}; valid choices: {', '.join(COSTS)}, or None")
    if cost not in _COSTS_WITH_PARAM:
        return None
    if param is None:
        raise ValueError(f"cost {cost!r} needs a parameter p (cost_param)")
    p = _finite_float(param, "cost parameter")
    minimum = 1.0 if cost == "norm" else 0.0
    if p < minimum:
        raise ValueError(f"cost {cost!r} needs p >= {minimum:g}, got {p}")
    return p


def _check_frozen(
    value: float | np.ndarray | Sequence[float], threshold: str, used: int
) -> float | np.ndarray:
    arr = np.asarray(value, dtype=float)
    if threshold == "bm":
        if arr.ndim != 0:
            raise ValueError("threshold_value for 'bm' must be a single number")
        thr = float(arr)
        if not math.isfinite(thr) or thr < 0:
            raise ValueError(f"threshold_value must be finite and >= 0, got {thr}")
        return thr
    arr = arr.ravel()
    if arr.size < used:
        raise ValueError(
            f"threshold_value for 'bm_level' needs one value per level: {used}, got {arr.size}"
        )
    arr = arr[:used]
    if not np.isfinite(arr).all() or (arr < 0).any():
        raise ValueError("threshold_value entries must be finite and >= 0")
    return arr


def _finite_float(value: float, name: str) -> float:
    try:
        result = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(result):
        raise ValueError(f"{name} must be finite, got {result}")
    return result


def _require_noise(sigma: float, signal: np.ndarray) -> None:
    # Some filters leak a little DC into the details (Σ dec_hi = -2.8e-12 for pywt's
    # sym6), so a constant signal gives σ ≈ 1e-12·|x| rather than 0: compare relatively.
    if sigma <= _ZERO_NOISE_REL * float(np.abs(signal).max()) or sigma <= 0:
        raise ValueError(
            "noise level is zero (constant signal?): the threshold cannot be estimated; "
            "pass threshold_value or threshold='none'"
        )
