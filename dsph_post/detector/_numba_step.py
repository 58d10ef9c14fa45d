"""Compiled (numba) kernels of the ``step`` detector (METHOD.md 3.1; :mod:`.step`).

:func:`step_rows` runs the per-sequence test on every row of a CSR block in one compiled
pass (``prange`` over rows: each row's result depends on that row alone, so the result is
the same for any thread count); :func:`null_samples` draws the permutation null of the
statistic for one sequence length. :mod:`dsph_post.detector.step` holds the plain
per-particle reference (:func:`~dsph_post.detector.step.detect_reference`) the tests
compare this kernel with, number for number.

Per row (``L`` entries in rank order, values ``s``, displacements ``r``, a fluid mask):

1. the least-squares fit ``s ~ a + b . r`` (``+ c |r|^2`` with ``quadratic``) over the
   fluid entries (all entries when fewer than the columns + 3 are fluid), on centred
   columns; a column without variance (y in 2D) is left out;
2. residuals ``e_j`` of every entry; robust scale ``1.4826 MAD``; the entries with
   ``|e - median| > spike_k x scale`` are *spikes* when there are at most ``max_spikes``
   of them: they leave the fit (refitted without them) and the test;
3. mid-ranks ``R`` of the kept residuals, ``U_k = 2 sum_(j<=k) R_j - k (L' + 1)``, the
   statistic ``T = max_k |U_k| / sqrt(k (L' - k) (L' + 1) / 3)`` over
   ``k in [kmin, L' - kmin]`` (``standardised``; else the Pettitt form ``max |U_k| /
   L'^1.5``), the break at the first argmax;
4. the step ``mean(e after) - mean(e before)`` of the kept residuals at the break.

Importing this module compiles nothing; the functions compile on first call and are
cached on disk (``cache=True``).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

# status codes, as in dsph_post.wavelets.fdr (OK, TOO_SHORT, DEGENERATE, ISOLATED)
_OK, _TOO_SHORT, _DEGENERATE, _ISOLATED = 0, 1, 2, 3
#: 1 / Phi^-1(3/4): MAD -> standard deviation of a normal variable.
MAD_SCALE = 1.4826
#: A column whose variance is at most this times the largest displacement variance is
#: left out of the fit (the constant y of a 2D run).
COLUMN_RTOL = 1e-12
#: ``max |e - median| <= DEGENERATE_RTOL x median |s|``: the row is ``degenerate``.
DEGENERATE_RTOL = 1e-12


@njit(cache=True, nogil=True)
def _fit(values, disp, use, lo, hi, quadratic, coef, mean):
    """Least squares of ``values`` on the centred columns over the entries ``use[j - lo]``.

    ``coef`` gets the slopes (0 for a column left out), ``mean`` the column means (index
    0: of the values). One pass of sums, taken about the row's first value (so the large
    common level of ``s`` does not cancel), then Gaussian elimination with partial
    pivoting on the centred normal equations.
    """
    p = 4 if quadratic else 3
    shift = values[lo]
    sx = np.zeros(5)  # sums of the columns (0: value - shift)
    sxx = np.zeros((4, 5))  # column r times column c (c = 4: the value)
    x = np.empty(4)
    n = 0
    for j in range(lo, hi):
        if not use[j - lo]:
            continue
        n += 1
        x[0] = disp[j, 0]
        x[1] = disp[j, 1]
        x[2] = disp[j, 2]
        if quadratic:
            x[3] = x[0] * x[0] + x[1] * x[1] + x[2] * x[2]
        y = values[j] - shift
        sx[0] += y
        for r in range(p):
            sx[r + 1] += x[r]
            for c in range(r, p):
                sxx[r, c] += x[r] * x[c]
            sxx[r, 4] += x[r] * y
    mean[0] = sx[0] / n + shift
    for r in range(p):
        mean[r + 1] = sx[r + 1] / n
    a = np.zeros((p, p + 1))
    for r in range(p):
        for c in range(r, p):
            a[r, c] = sxx[r, c] - n * mean[r + 1] * mean[c + 1]
            a[c, r] = a[r, c]
        a[r, p] = sxx[r, 4] - sx[r + 1] * (sx[0] / n)
    big = max(a[0, 0], a[1, 1], a[2, 2])
    for c in range(p):
        coef[c] = 0.0
        if not a[c, c] > COLUMN_RTOL * big:
            for k in range(p + 1):
                a[c, k] = 0.0
                if k < p:
                    a[k, c] = 0.0
            a[c, c] = 1.0
    for col in range(p):  # forward elimination, partial pivoting
        piv = col
        for r in range(col + 1, p):
            if abs(a[r, col]) > abs(a[piv, col]):
                piv = r
        if piv != col:
            for k in range(p + 1):
                t = a[col, k]
                a[col, k] = a[piv, k]
                a[piv, k] = t
        d = a[col, col]
        for r in range(col + 1, p):
            f = a[r, col] / d
            for k in range(col, p + 1):
                a[r, k] -= f * a[col, k]
    for r in range(p - 1, -1, -1):
        t = a[r, p]
        for k in range(r + 1, p):
            t -= a[r, k] * coef[k]
        coef[r] = t / a[r, r]


@njit(cache=True, nogil=True)
def _argsort(keys, m, idx, tmp):
    """``idx[:m]`` = a stable ascending order of ``keys[:m]`` (insertion runs + merges)."""
    run = 16
    for i in range(m):
        idx[i] = i
    for start in range(0, m, run):
        stop = min(start + run, m)
        for i in range(start + 1, stop):
            v = idx[i]
            kv = keys[v]
            j = i - 1
            while j >= start and keys[idx[j]] > kv:
                idx[j + 1] = idx[j]
                j -= 1
            idx[j + 1] = v
    width = run
    src, dst = idx, tmp
    swapped = False
    while width < m:
        for lo in range(0, m, 2 * width):
            mid = min(lo + width, m)
            hi = min(lo + 2 * width, m)
            i, j, t = lo, mid, lo
            while i < mid and j < hi:
                if keys[src[j]] < keys[src[i]]:
                    dst[t] = src[j]
                    j += 1
                else:
                    dst[t] = src[i]
                    i += 1
                t += 1
            while i < mid:
                dst[t] = src[i]
                i += 1
                t += 1
            while j < hi:
                dst[t] = src[j]
                j += 1
                t += 1
        src, dst = dst, src
        swapped = not swapped
        width *= 2
    if swapped:
        for i in range(m):
            idx[i] = src[i]


@njit(cache=True, nogil=True)
def _residuals(values, disp, lo, hi, quadratic, coef, mean, e):
    """``e[j - lo]`` = value minus the fit, for every entry of the row."""
    for j in range(lo, hi):
        t = values[j] - mean[0]
        t -= coef[0] * (disp[j, 0] - mean[1])
        t -= coef[1] * (disp[j, 1] - mean[2])
        t -= coef[2] * (disp[j, 2] - mean[3])
        if quadratic:
            t -= coef[3] * (disp[j, 0] ** 2 + disp[j, 1] ** 2 + disp[j, 2] ** 2 - mean[4])
        e[j - lo] = t


@njit(cache=True, nogil=True)
def _median_sorted(s, m):
    """Median of the sorted ``s[:m]``."""
    h = m // 2
    if m % 2:
        return s[h]
    return 0.5 * (s[h - 1] + s[h])


@njit(cache=True, nogil=True)
def _mad_sorted(s, m, med):
    """``median |s - med|`` of the sorted ``s[:m]``: a merge walk out from the middle.

    The deviations of ``s[:h]`` (``h = m // 2``) grow downwards, those of ``s[h:]``
    upwards; the ``(m - 1) // 2``-th and ``m // 2``-th smallest of the merged walk are the
    two middle ones (the same values, hence the same median, as a sort of ``|s - med|``).
    """
    h = m // 2
    i = h - 1
    j = h
    lo_mid = 0.0
    hi_mid = 0.0
    for t in range(h + 1):
        di = med - s[i] if i >= 0 else np.inf
        dj = s[j] - med if j < m else np.inf
        if di <= dj:
            v = di
            i -= 1
        else:
            v = dj
            j += 1
        if t == (m - 1) // 2:
            lo_mid = v
        if t == h:
            hi_mid = v
    return 0.5 * (lo_mid + hi_mid)


@njit(cache=True, nogil=True)
def _statistic(ranks, m, kmin, standardised):
    """``(T, k)``: the largest normalised ``|U_k|`` over ``k in [kmin, m - kmin]``, its k."""
    best = -1.0
    arg = 0
    cum = 0.0
    for k in range(1, m - kmin + 1):
        cum += ranks[k - 1]
        if k < kmin:
            continue
        u = abs(2.0 * cum - k * (m + 1.0))
        if standardised:
            t = u / np.sqrt(k * (m - k) * (m + 1.0) / 3.0)
        else:
            t = u / m**1.5
        if t > best:
            best = t
            arg = k
    return best, arg


@njit(cache=True, nogil=True)
def _ranked(e, m, idx, tmp, srt):
    """Sort ``e[:m]`` (order ``idx``, values ``srt``); return (median, 1.4826 MAD)."""
    _argsort(e, m, idx, tmp)
    for t in range(m):
        srt[t] = e[idx[t]]
    med = _median_sorted(srt, m)
    return med, MAD_SCALE * _mad_sorted(srt, m, med)


@njit(cache=True, nogil=True)
def _one_row(
    values,
    disp,
    fluid,
    lo,
    hi,
    quadratic,
    spike_k,
    max_spikes,
    kmin,
    standardised,
    min_length,
    e,
    keep,
    order,
    ranks,
    kept,
    idx,
    tmp,
    srt,
    coef,
    mean,
    spike,
):
    """The test on one row; returns (status, T, k, first, sigma, step, n_spikes, |b|)."""
    L = hi - lo
    if L == 0:
        return _ISOLATED, np.nan, 0, 0, np.nan, np.nan, 0, np.nan
    if L < min_length:
        return _TOO_SHORT, np.nan, 0, 0, np.nan, np.nan, 0, np.nan
    p = 4 if quadratic else 3
    nf = 0
    for j in range(lo, hi):
        if fluid[j]:
            nf += 1
    for j in range(lo, hi):
        keep[j - lo] = fluid[j] if nf >= p + 3 else True
    _fit(values, disp, keep, lo, hi, quadratic, coef, mean)
    _residuals(values, disp, lo, hi, quadratic, coef, mean, e)
    med, scale = _ranked(e, L, idx, tmp, srt)
    # spikes: the few entries far off the others (order-free: the ends of the sorted values)
    limit = spike_k * scale
    n_out = 0
    a = 0
    while a < L and med - srt[a] > limit:
        n_out += 1
        a += 1
    b = L - 1
    while b >= 0 and srt[b] - med > limit:
        n_out += 1
        b -= 1
    n_spikes = 0
    m = L
    if 1 <= n_out <= max_spikes and scale > 0.0:
        for j in range(L):
            if abs(e[j] - med) > limit:
                spike[lo + j] = True
                n_spikes += 1
                keep[j] = False
        _fit(values, disp, keep, lo, hi, quadratic, coef, mean)
        _residuals(values, disp, lo, hi, quadratic, coef, mean, e)
        m = 0
        for j in range(L):
            if not spike[lo + j]:
                order[m] = j  # original rank of kept entry m
                kept[m] = e[j]
                m += 1
        med, scale = _ranked(kept, m, idx, tmp, srt)
    else:
        for j in range(L):
            order[j] = j
            kept[j] = e[j]
    grad = np.sqrt(coef[0] ** 2 + coef[1] ** 2 + coef[2] ** 2)
    # degenerate: every kept residual at round-off of the sequence's scale median |s|
    spread = max(med - srt[0], srt[m - 1] - med)
    smax = 0.0
    for j in range(lo, hi):
        smax = max(smax, abs(values[j]))
    if not spread > DEGENERATE_RTOL * smax:  # else it passes against the median too
        sabs = np.empty(L)
        for j in range(L):
            sabs[j] = abs(values[lo + j])
        sabs.sort()
        sscale = _median_sorted(sabs, L)
        if not spread > DEGENERATE_RTOL * sscale:
            return _DEGENERATE, np.nan, 0, 0, scale, np.nan, n_spikes, grad
    if m < 2 * kmin:
        return _DEGENERATE, np.nan, 0, 0, scale, np.nan, n_spikes, grad
    # mid-ranks of the kept residuals (idx: their sorted order, srt: the sorted values)
    i = 0
    while i < m:
        j = i
        while j + 1 < m and srt[j + 1] == srt[i]:
            j += 1
        r = 0.5 * (i + j) + 1.0
        for t in range(i, j + 1):
            ranks[idx[t]] = r
        i = j + 1
    stat, k = _statistic(ranks, m, kmin, standardised)
    before = 0.0
    for t in range(k):
        before += kept[t]
    after = 0.0
    for t in range(k, m):
        after += kept[t]
    step = after / (m - k) - before / k
    return _OK, stat, k, order[k], scale, step, n_spikes, grad


@njit(cache=True, nogil=True, parallel=True)
def step_rows(
    values, disp, fluid, offsets, quadratic, spike_k, max_spikes, kmin, standardised, min_length
):
    """The test on every row of a CSR block (see the module docstring).

    Returns
    -------
    status (int8), stat (T, NaN untested), kept (L' the tested length), first (the
    number of neighbours before the first kept entry after the break; 0 untested),
    sigma (robust scale of the kept residuals), step, n_spikes, grad (|b| of the fit),
    spike (bool per entry).
    """
    n = offsets.size - 1
    status = np.empty(n, dtype=np.int8)
    stat = np.empty(n)
    kept_len = np.zeros(n, dtype=np.int64)
    first = np.zeros(n, dtype=np.int64)
    sigma = np.empty(n)
    step = np.empty(n)
    n_spikes = np.zeros(n, dtype=np.int64)
    grad = np.empty(n)
    spike = np.zeros(values.size, dtype=np.bool_)
    longest = 1
    for c in range(n):
        longest = max(longest, offsets[c + 1] - offsets[c])
    nblocks = (n + 255) // 256
    for blk in prange(nblocks):
        e = np.empty(longest)
        keep = np.empty(longest, dtype=np.bool_)
        order = np.empty(longest, dtype=np.int64)
        ranks = np.empty(longest)
        kept = np.empty(longest)
        idx = np.empty(longest, dtype=np.int64)
        tmp = np.empty(longest, dtype=np.int64)
        srt = np.empty(longest)
        coef = np.zeros(4)
        mean = np.zeros(5)
        for c in range(blk * 256, min(n, (blk + 1) * 256)):
            lo, hi = offsets[c], offsets[c + 1]
            st, t, k, f, sg, sp, ns, g = _one_row(
                values,
                disp,
                fluid,
                lo,
                hi,
                quadratic,
                spike_k,
                max_spikes,
                kmin,
                standardised,
                min_length,
                e,
                keep,
                order,
                ranks,
                kept,
                idx,
                tmp,
                srt,
                coef,
                mean,
                spike,
            )
            status[c] = st
            stat[c] = t
            kept_len[c] = (hi - lo) - ns
            first[c] = f
            sigma[c] = sg
            step[c] = sp
            n_spikes[c] = ns
            grad[c] = g
    return status, stat, kept_len, first, sigma, step, n_spikes, grad, spike


@njit(cache=True, nogil=True)
def _splitmix(state):
    """One step of splitmix64: (new state, 64 random bits)."""
    state = (state + np.uint64(0x9E3779B97F4A7C15)) & np.uint64(0xFFFFFFFFFFFFFFFF)
    z = state
    z = ((z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)) & np.uint64(0xFFFFFFFFFFFFFFFF)
    z = ((z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)) & np.uint64(0xFFFFFFFFFFFFFFFF)
    return state, z ^ (z >> np.uint64(31))


@njit(cache=True, nogil=True)
def null_samples(length, n, kmin, standardised, seed):
    """``n`` draws of the statistic on random permutations of ``1..length``, sorted.

    A fixed generator (splitmix64 seeded by ``seed`` and ``length``) and Fisher-Yates
    shuffles: the same numbers on every machine and whatever else the frame holds.
    """
    state = np.uint64(seed) * np.uint64(1000003) + np.uint64(length)
    ranks = np.empty(length)
    for i in range(length):
        ranks[i] = i + 1.0
    out = np.empty(n)
    for s in range(n):
        for i in range(length - 1, 0, -1):
            state, z = _splitmix(state)
            j = np.int64((z >> np.uint64(11)) % np.uint64(i + 1))
            t = ranks[i]
            ranks[i] = ranks[j]
            ranks[j] = t
        out[s], _ = _statistic(ranks, length, kmin, standardised)
    out.sort()
    return out


@njit(cache=True, nogil=True, parallel=True)
def null_tables(lengths, n, kmin, standardised, seed):
    """:func:`null_samples` of several lengths (rows of the result), over threads."""
    out = np.empty((lengths.size, n))
    for i in prange(lengths.size):
        out[i] = null_samples(lengths[i], n, kmin, standardised, seed)
    return out
