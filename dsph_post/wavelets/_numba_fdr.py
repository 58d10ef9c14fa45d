"""Compiled (numba) kernel of the discontinuity detector: one pass per sequence.

:func:`detect_rows` runs METHOD.md section 3 on each sequence on its own, for per-particle
sigma and a fixed quantile table (``fdr_quantile`` ``"normal"`` or ``"t"``), with either
choice of coefficients: pad, one periodization DWT level, the MAD median, the degenerate
test, the FDR step and the location of the breaks. It writes the same numbers as the
vectorised numpy path (:func:`dsph_post.wavelets.fdr.detect_numpy`) bit for bit:

- the detail ``d_k`` is pywt's ``downsampling_convolution_periodization``
  (``pywt/_extensions/c/convolution.template.c``) with step 2 on an even length ``n >= F``:
  ``sum = 0; for j in 0..F-1: sum += x[(F/2 + 2k - j) mod n] * dec_hi[j]``. The C code
  splits the first and last outputs into wrap-around loops; for the last one
  (``i = n + 1``) it adds the ``j = 1`` term before the ``j = 0`` one, which gives the same
  double because the first two additions onto 0 commute. No fastmath: LLVM neither
  reassociates nor contracts to FMA, as pywt's C build does not.
- the median, ``sigma``, the degenerate test and the thresholds are the numpy path's
  expressions in the same order (``(lo + hi) / 2 / MAD``, ``sig <= rtol * scale``,
  ``sig * z_k``); the two middle order statistics come from a selection
  (:func:`_median`), which gives the same values as a sort.
- the robust scale ``median |s|`` is found only when ``sig <= rtol * max |s|``: the
  median is at most the max, so any other sequence passes the degenerate test without it.
- for the FDR step only the ``|d| >= sigma min_k z_k`` are sorted (descending, ties by
  coefficient index: a stable insertion sort, a stable merge sort beyond
  :data:`INSERTION_MAX`): every threshold is at least ``sigma min_k z_k``, so no other
  coefficient can pass, and those are the top of the numpy path's stable argsort.

What each choice saves: docs/performance.md, "Why the compiled kernels are written as they
are".

Each sequence's result depends on that sequence alone, so the rows can be split over
threads (:func:`detect_rows_parallel`, ``prange`` over blocks of :data:`BLOCK` rows) with
results identical for any thread count.

Importing this module compiles nothing; the functions are compiled on first call and
cached on disk (``cache=True``).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

#: Rows of one block of :func:`detect_rows_parallel` (one scratch allocation each).
BLOCK = 1024
#: Longest array whose median is found by an insertion sort; longer ones by selection.
SELECT_MIN = 16
#: Longest list of candidate coefficients sorted by insertion; longer ones by numba's
#: stable merge sort.
INSERTION_MAX = 48

# status codes, as in fdr.py (OK, TOO_SHORT, DEGENERATE, ISOLATED)
_OK, _TOO_SHORT, _DEGENERATE, _ISOLATED = 0, 1, 2, 3


@njit(cache=True, nogil=True)
def _median(a, m):
    """The two middle order statistics ``(lo, hi)`` of ``a[:m]`` (``a`` is reordered).

    Wirth's selection (O(m)), an insertion sort up to :data:`SELECT_MIN` values: exact
    values, so the same as the numpy path's sort or partition (equal for odd ``m``).
    """
    k = (m - 1) // 2
    if m <= SELECT_MIN:  # a short array: sorted by insertion
        for i in range(1, m):
            v = a[i]
            j = i - 1
            while j >= 0 and a[j] > v:
                a[j + 1] = a[j]
                j -= 1
            a[j + 1] = v
        return a[k], a[m // 2]
    left, right = 0, m - 1
    while left < right:
        pivot = a[k]
        i, j = left, right
        while i <= j:
            while a[i] < pivot:
                i += 1
            while pivot < a[j]:
                j -= 1
            if i <= j:
                a[i], a[j] = a[j], a[i]
                i += 1
                j -= 1
        if j < k:
            left = i
        if k < i:
            right = j
    lo = a[k]  # a[:k] <= lo <= a[k + 1 : m]
    hi = lo
    if m % 2 == 0:
        hi = a[k + 1]
        for i in range(k + 2, m):
            hi = min(hi, a[i])
    return lo, hi


@njit(cache=True, nogil=True)
def _order_descending(absd, idx, n_idx):
    """Sort ``idx[:n_idx]`` (increasing indices) by decreasing ``absd``, ties by index."""
    if n_idx > INSERTION_MAX:
        keys = np.empty(n_idx)
        for r in range(n_idx):
            keys[r] = -absd[idx[r]]
        idx[:n_idx] = idx[:n_idx][np.argsort(keys, kind="mergesort")]
        return
    for i in range(1, n_idx):
        cur = idx[i]
        v = absd[cur]
        j = i - 1
        while j >= 0 and absd[idx[j]] < v:
            idx[j + 1] = idx[j]
            j -= 1
        idx[j + 1] = cur


@njit(cache=True, nogil=True)
def _rows(
    lo,
    hi,
    values,
    offsets,
    filt,
    inside,
    min_length,
    mad,
    rtol,
    z_flat,
    z_start,
    z_low,
    status,
    sig_out,
    thr_out,
    m_out,
    count,
    first,
    scratch,
):
    """Detect on rows ``lo .. hi - 1``; see :func:`detect_rows` for the arguments."""
    flen = filt.shape[0]
    half_f = flen // 2
    k_lo_inside = flen // 4
    longest = 0
    for c in range(lo, hi):
        longest = max(longest, offsets[c + 1] - offsets[c])
    n_max = 1
    while n_max < longest:
        n_max *= 2
    x = np.empty(max(n_max, 1))
    absv = np.empty(max(longest, 1))
    absd = np.empty(max(n_max // 2, 1))
    order = np.empty(max(n_max // 2, 1), dtype=np.int64)
    work = np.empty(max(n_max // 2, 1))
    for c in range(lo, hi):
        start = offsets[c]
        length = offsets[c + 1] - start
        sig_out[c] = np.nan
        thr_out[c] = np.nan
        m_out[c] = 0
        count[c] = 0
        first[c] = 0
        if length == 0:
            status[c] = _ISOLATED
            continue
        if length < min_length:
            status[c] = _TOO_SHORT
            continue
        status[c] = _OK
        n = 1
        while n < length:
            n *= 2
        mask = n - 1  # n is a power of two: (i & mask) is i modulo n, also for i < 0
        for a in range(length):
            x[a] = values[start + a]
        for a in range(length, n):
            x[a] = values[start + length - 1]
        if inside:
            k_lo = k_lo_inside
            k_hi = max((length - 1 - half_f) // 2 + 1, k_lo)
        else:
            k_lo = 0
            k_hi = n // 2
        m = k_hi - k_lo
        m_out[c] = m
        # one periodization DWT level, pywt's summation order
        for k in range(k_lo, k_hi):
            i = half_f + 2 * k
            acc = 0.0
            for j in range(flen):
                idx = i - j
                if idx < 0:
                    idx += n
                elif idx >= n:
                    idx -= n
                acc += x[idx] * filt[j]
            absd[k - k_lo] = abs(acc)
            work[k - k_lo] = abs(acc)
        # MAD sigma: the two middle order statistics of |d|
        lo_v, hi_v = _median(work, m)
        sig = (lo_v + hi_v) / 2 / mad
        sig_out[c] = sig
        # degenerate test against the robust scale median |s| over the L real values
        # (fdr.sequence_scale); scale <= max |s|, so sig > rtol * max |s| passes without it
        top = 0.0
        for a in range(length):
            top = max(top, abs(x[a]))
        if sig <= rtol * top:
            for a in range(length):
                absv[a] = abs(x[a])
            s_lo, s_hi = _median(absv, length)
            scale = s_lo if s_lo == s_hi else (s_lo + s_hi) / 2
            if sig <= rtol * scale:
                status[c] = _DEGENERATE
                continue
        # FDR step: the largest k with |d|_(k) >= sigma z_k. Every t_k >= sigma min(z), so
        # only the |d| >= sigma min(z) can pass; they are the top of the descending order,
        # and only they are sorted (ties by index, as the numpy path's stable argsort)
        z0 = z_start[m]
        t_min = sig * z_low[m]
        n_big = 0
        for r in range(m):
            if absd[r] >= t_min:
                order[n_big] = r
                n_big += 1
        _order_descending(absd, order, n_big)
        k_f = 0
        for r in range(n_big):
            if absd[order[r]] >= sig * z_flat[z0 + r]:
                k_f = r + 1
        if k_f == 0:
            continue
        thr_out[c] = sig * z_flat[z0 + k_f - 1]
        # location: the largest |x_(b+1) - x_b| of each significant support window; the
        # distinct breaks are kept sorted in the row's scratch (at most L - 1 of them)
        nb = 0
        for r in range(k_f):
            s0 = 2 * (k_lo + order[r]) + 1 - half_f
            best = -1.0
            b0 = 0
            for j in range(flen - 1):
                cand = (s0 + j) & mask
                jump = abs(x[(cand + 1) & mask] - x[cand])
                if jump > best:
                    best = jump
                    b0 = cand
            if b0 > length - 2:  # a break into the padding or the wrap is dropped
                continue
            b = b0 + 1
            pos = nb
            while pos > 0 and scratch[start + pos - 1] > b:
                pos -= 1
            if pos > 0 and scratch[start + pos - 1] == b:
                continue
            for a in range(nb, pos, -1):
                scratch[start + a] = scratch[start + a - 1]
            scratch[start + pos] = b
            nb += 1
        count[c] = nb
        if nb:
            first[c] = scratch[start]


@njit(cache=True, nogil=True)
def detect_rows(values, offsets, filt, inside, min_length, mad, rtol, z_flat, z_start, z_low):
    """Detect on every sequence, serially.

    Parameters
    ----------
    values, offsets : ndarray
        The sequences in CSR order (checked by the caller).
    filt : ndarray of float64
        pywt's ``dec_hi`` of the wavelet (even length ``F``).
    inside : bool
        ``coefficients="inside"`` (else all ``n/2`` details).
    min_length : int
        Shorter sequences are ``too_short``.
    mad, rtol : float
        ``MAD_NORMAL`` and ``DEGENERATE_RTOL``.
    z_flat, z_start, z_low : ndarray
        The quantiles ``z(q k / 2m)`` of ``m`` coefficients are
        ``z_flat[z_start[m] : z_start[m] + m]``; ``z_low[m]`` is their minimum.

    Returns
    -------
    status, sigma, threshold, n_coeffs, count, first, break_offsets, breaks
    """
    n_seq = offsets.shape[0] - 1
    out = _outputs(n_seq, values.shape[0])
    _rows(
        0, n_seq, values, offsets, filt, inside, min_length, mad, rtol, z_flat, z_start, z_low, *out
    )
    return _compress(offsets, out)


@njit(cache=True, nogil=True, parallel=True)
def detect_rows_parallel(
    values, offsets, filt, inside, min_length, mad, rtol, z_flat, z_start, z_low
):
    """:func:`detect_rows` with blocks of :data:`BLOCK` rows over numba's threads."""
    n_seq = offsets.shape[0] - 1
    out = _outputs(n_seq, values.shape[0])
    status, sig_out, thr_out, m_out, count, first, scratch = out
    n_blocks = (n_seq + BLOCK - 1) // BLOCK
    for blk in prange(n_blocks):
        lo = blk * BLOCK
        hi = min(lo + BLOCK, n_seq)
        _rows(
            lo,
            hi,
            values,
            offsets,
            filt,
            inside,
            min_length,
            mad,
            rtol,
            z_flat,
            z_start,
            z_low,
            status,
            sig_out,
            thr_out,
            m_out,
            count,
            first,
            scratch,
        )
    return _compress(offsets, out)


@njit(cache=True, nogil=True)
def _outputs(n_seq, nnz):
    return (
        np.empty(n_seq, dtype=np.uint8),
        np.empty(n_seq),
        np.empty(n_seq),
        np.empty(n_seq, dtype=np.int64),
        np.empty(n_seq, dtype=np.int64),
        np.empty(n_seq, dtype=np.int64),
        np.empty(nnz, dtype=np.int64),
    )


@njit(cache=True, nogil=True)
def _compress(offsets, out):
    """The breaks of every row, out of its scratch slot, as CSR."""
    status, sig_out, thr_out, m_out, count, first, scratch = out
    n_seq = count.shape[0]
    boff = np.zeros(n_seq + 1, dtype=np.int64)
    for c in range(n_seq):
        boff[c + 1] = boff[c] + count[c]
    breaks = np.empty(boff[n_seq], dtype=np.int64)
    for c in range(n_seq):
        for a in range(count[c]):
            breaks[boff[c] + a] = scratch[offsets[c] + a]
    return status, sig_out, thr_out, m_out, count, first, boff, breaks
