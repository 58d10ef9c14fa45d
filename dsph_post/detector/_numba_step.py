"""Compiled (numba) kernels of the ``step`` detector (METHOD.md 3.1; :mod:`.step`).

:func:`step_rows` runs the per-sequence test on every row of a CSR block in one compiled
pass (``prange`` over rows: each row's result depends on that row alone, so the result is
the same for any thread count and any split into blocks). :mod:`dsph_post.detector.step`
holds the plain per-particle reference (:func:`~dsph_post.detector.step.detect_reference`)
the tests compare this kernel with, number for number.

Per row (``L`` entries in rank order, values ``s``, displacements ``r``, a fluid mask):

1. the least-squares fit ``s ~ a + b . r`` (``+ c |r|^2`` with ``quadratic``) over the
   fluid entries (all entries when fewer than the columns + 3 are fluid), on centred
   columns; a column without variance (y in 2D) is left out;
2. residuals ``e_j`` of every entry; robust scale ``1.4826 MAD``; the entries with
   ``|e - median| > spike_k x scale`` are *spikes* when there are at most ``max_spikes``
   of them: they leave the fit (refitted without them) and the test;
3. the kept residuals centred, ``d_j = e_j - mean``; the standardised CUSUM
   ``T = max_k |sum_(j<=k) d_j| / sqrt(k (L' - k) / L')`` over ``k in [kmin, L' - kmin]``,
   the break at the first argmax; the step ``mean(e after) - mean(e before)``;
4. the p-value of ``T`` under the row's own permutation null (the kept residuals in a
   uniformly random order), by sequential Monte Carlo (Besag & Clifford 1991) with a
   splitmix64 generator seeded by the number of kept residuals.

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
#: A permutation's statistic within this relative distance below the observed one counts as
#: reaching it (ties of a quantised sequence: conservative, and proof against round-off).
TIE_RTOL = 1e-9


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
def _median(a, m, w):
    """Median of ``a[:m]`` (unchanged), by selection in the scratch ``w`` (Hoare, median of 3)."""
    for i in range(m):
        w[i] = a[i]
    h = m // 2
    lo = 0
    hi = m - 1
    while hi > lo:
        mid = (lo + hi) // 2
        x, y, z = w[lo], w[mid], w[hi]
        if x > y:
            x, y = y, x
        if y > z:
            y = z
            if x > y:
                y = x
        pivot = y
        i = lo
        j = hi
        while i <= j:
            while w[i] < pivot:
                i += 1
            while w[j] > pivot:
                j -= 1
            if i <= j:
                t = w[i]
                w[i] = w[j]
                w[j] = t
                i += 1
                j -= 1
        if h <= j:
            hi = j
        elif h >= i:
            lo = i
        else:
            break
    upper = w[h]
    if m % 2:
        return upper
    lower = w[0]
    for i in range(1, h):  # the largest of w[:h], all <= w[h]
        if w[i] > lower:
            lower = w[i]
    return 0.5 * (lower + upper)


@njit(cache=True, nogil=True)
def _splitmix(state):
    """One step of splitmix64: (new state, 64 random bits)."""
    state = (state + np.uint64(0x9E3779B97F4A7C15)) & np.uint64(0xFFFFFFFFFFFFFFFF)
    z = state
    z = ((z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)) & np.uint64(0xFFFFFFFFFFFFFFFF)
    z = ((z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)) & np.uint64(0xFFFFFFFFFFFFFFFF)
    return state, z ^ (z >> np.uint64(31))


@njit(cache=True, nogil=True)
def _row_seed(length, seed):
    """The generator's start for a row of ``length`` kept entries: the seed and the length.

    Not the values: the flags are then the same for any split of a part into blocks, and
    for the same sequences at another scale (``tests/test_stress.py``'s lattices at h =
    1414 m and 1.4 um). Each particle's test stays exact (its permutations are independent
    of its values); particles of one length share them.
    """
    state = np.uint64(seed) * np.uint64(0x9E3779B97F4A7C15) + np.uint64(length)
    state, z = _splitmix(state)
    return state ^ z


@njit(cache=True, nogil=True)
def _cusum(d, m, kmin, wts):
    """``(T, k)``: ``max_k |sum_(j<k) d_j| wts[k]`` over ``k in [kmin, m - kmin]``, first argmax."""
    best = -1.0
    arg = 0
    cum = 0.0
    for k in range(1, m - kmin + 1):
        cum += d[k - 1]
        if k < kmin:
            continue
        t = abs(cum) * wts[k]
        if t > best:
            best = t
            arg = k
    return best, arg


@njit(cache=True, nogil=True)
def _permutation_test(d, m, kmin, lim, draws, stop, state):
    """Sequential Monte-Carlo permutation test (Besag & Clifford 1991): (p, draws made).

    Each draw is a forward Fisher-Yates shuffle of ``d`` in place, its CUSUM accumulated as
    the prefix is drawn; the draw exceeds as soon as a ``|C_k| >= lim[k]`` (the rest of
    the permutation cannot undo that, so it is not drawn); ``lim[k] = thr / wts[k]``.
    Drawing stops at ``stop`` exceedances (p = stop / draws made) or after ``draws``
    (p = (1 + exceedances) / (draws + 1)).
    """
    g = 0
    made = 0
    z = np.uint64(0)
    spare = False  # each 64 random bits give two 32-bit draws
    while made < draws:
        made += 1
        cum = 0.0
        for i in range(m - kmin):
            if spare:
                r = z & np.uint64(0xFFFFFFFF)
            else:
                state, z = _splitmix(state)
                r = z >> np.uint64(32)
            spare = not spare
            j = i + np.int64((r * np.uint64(m - i)) >> np.uint64(32))
            t = d[i]
            d[i] = d[j]
            d[j] = t
            cum += d[i]
            if i + 1 >= kmin and abs(cum) >= lim[i + 1]:
                g += 1
                break
        if g >= stop:
            return stop / made, made
    return (g + 1.0) / (draws + 1.0), made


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
    min_length,
    draws,
    stop,
    seed,
    e,
    keep,
    order,
    kept,
    buf,
    work,
    wts,
    coef,
    mean,
    spike,
):
    """The test on one row: (status, T, k, first, sigma, step, n_spikes, |b|, p, draws)."""
    L = hi - lo
    if L == 0:
        return _ISOLATED, np.nan, 0, 0, np.nan, np.nan, 0, np.nan, np.nan, 0
    if L < min_length:
        return _TOO_SHORT, np.nan, 0, 0, np.nan, np.nan, 0, np.nan, np.nan, 0
    p = 4 if quadratic else 3
    nf = 0
    for j in range(lo, hi):
        if fluid[j]:
            nf += 1
    for j in range(lo, hi):
        keep[j - lo] = fluid[j] if nf >= p + 3 else True
    _fit(values, disp, keep, lo, hi, quadratic, coef, mean)
    _residuals(values, disp, lo, hi, quadratic, coef, mean, e)
    med = _median(e, L, work)
    for j in range(L):
        buf[j] = abs(e[j] - med)
    scale = MAD_SCALE * _median(buf, L, work)
    # spikes: the few entries far off the others (their values only, not their order)
    limit = spike_k * scale
    n_out = 0
    for j in range(L):
        if buf[j] > limit:
            n_out += 1
    n_spikes = 0
    m = L
    if 1 <= n_out <= max_spikes and scale > 0.0:
        for j in range(L):
            if buf[j] > limit:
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
    else:
        for j in range(L):
            order[j] = j
            kept[j] = e[j]
    if n_spikes:
        med = _median(kept, m, work)
        for j in range(m):
            buf[j] = abs(kept[j] - med)
        scale = MAD_SCALE * _median(buf, m, work)
    spread = 0.0
    for j in range(m):
        spread = max(spread, buf[j])
    grad = np.sqrt(coef[0] ** 2 + coef[1] ** 2 + coef[2] ** 2)
    # degenerate: every kept residual at round-off of the sequence's scale median |s|
    smax = 0.0
    for j in range(lo, hi):
        smax = max(smax, abs(values[j]))
    if not spread > DEGENERATE_RTOL * smax:  # else it passes against the median too
        for j in range(L):
            buf[j] = abs(values[lo + j])
        if not spread > DEGENERATE_RTOL * _median(buf, L, work):
            return _DEGENERATE, np.nan, 0, 0, scale, np.nan, n_spikes, grad, np.nan, 0
    if m < 2 * kmin:
        return _DEGENERATE, np.nan, 0, 0, scale, np.nan, n_spikes, grad, np.nan, 0
    # the standardised CUSUM of the centred kept residuals
    total = 0.0
    for j in range(m):
        total += kept[j]
    centre = total / m
    ss = 0.0
    for j in range(m):
        buf[j] = kept[j] - centre
        ss += buf[j] * buf[j]
    if not ss > 0.0:
        return _DEGENERATE, np.nan, 0, 0, scale, np.nan, n_spikes, grad, np.nan, 0
    for k in range(kmin, m - kmin + 1):
        wts[k] = 1.0 / np.sqrt(k * (m - k) / m)
    best, k = _cusum(buf, m, kmin, wts)
    before = 0.0
    for t in range(k):
        before += kept[t]
    after = 0.0
    for t in range(k, m):
        after += kept[t]
    step = after / (m - k) - before / k
    state = _row_seed(m, seed)
    thr = best * (1.0 - TIE_RTOL)
    for t in range(kmin, m - kmin + 1):
        wts[t] = thr * np.sqrt(t * (m - t) / m)  # now the limits of |C_t|
    pval, made = _permutation_test(buf, m, kmin, wts, draws, stop, state)
    stat = best / np.sqrt(ss / (m - 1.0))
    return _OK, stat, k, order[k], scale, step, n_spikes, grad, pval, made


@njit(cache=True, nogil=True, parallel=True)
def step_rows(
    values,
    disp,
    fluid,
    offsets,
    quadratic,
    spike_k,
    max_spikes,
    kmin,
    min_length,
    draws,
    stop,
    seed,
):
    """The test on every row of a CSR block (see the module docstring).

    Returns
    -------
    status (int8), stat (T, NaN untested), kept (L' the tested length), first (the
    number of neighbours before the first kept entry after the break; 0 untested),
    sigma (robust scale of the kept residuals), step, n_spikes, grad (|b| of the fit),
    spike (bool per entry), pvalue, made (permutations drawn).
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
    pvalue = np.empty(n)
    made = np.zeros(n, dtype=np.int64)
    spike = np.zeros(values.size, dtype=np.bool_)
    longest = 1
    for c in range(n):
        longest = max(longest, offsets[c + 1] - offsets[c])
    nblocks = (n + 255) // 256
    for blk in prange(nblocks):
        e = np.empty(longest)
        keep = np.empty(longest, dtype=np.bool_)
        order = np.empty(longest, dtype=np.int64)
        kept = np.empty(longest)
        buf = np.empty(longest)
        work = np.empty(longest)
        wts = np.empty(longest + 1)
        coef = np.zeros(4)
        mean = np.zeros(5)
        for c in range(blk * 256, min(n, (blk + 1) * 256)):
            lo, hi = offsets[c], offsets[c + 1]
            st, t, k, f, sg, sp, ns, g, pv, md = _one_row(
                values,
                disp,
                fluid,
                lo,
                hi,
                quadratic,
                spike_k,
                max_spikes,
                kmin,
                min_length,
                draws,
                stop,
                seed,
                e,
                keep,
                order,
                kept,
                buf,
                work,
                wts,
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
            pvalue[c] = pv
            made[c] = md
    return status, stat, kept_len, first, sigma, step, n_spikes, grad, spike, pvalue, made
