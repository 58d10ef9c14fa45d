"""Compiled (numba) kernels of the ``step`` detector (METHOD.md 3.1; :mod:`.step`).

:func:`step_block` runs the per-sequence test on the rows of a CSR block in one compiled
pass, :func:`step_rows_parallel` the same over numba's threads (``prange`` over blocks of
rows: each row's result depends on that row alone, so the result is the same for any
thread count and any split into blocks). :mod:`dsph_post.detector.step`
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
   the break at the first argmax; the step ``mean(e after) - mean(e before)`` (with
   ``huber > 0`` the CUSUM is of the scores ``clip((e - median) / (huber x scale), -1,
   1)`` instead of the residuals themselves; the step stays the residuals');
4. the p-value of ``T`` under the row's own permutation null (the kept residuals in a
   uniformly random order), by sequential Monte Carlo (Besag & Clifford 1991) over a
   fixed list of permutations per number of kept residuals ``m`` (a splitmix64 stream
   seeded by the seed and ``m``, built once per process into a table: :func:`build_tables`),
   independent of the values, so each row's test is exact.

Importing this module compiles nothing; the functions compile on first call and are
cached on disk (``cache=True``).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

# status codes, as in dsph_post.detector (OK, TOO_SHORT, DEGENERATE, ISOLATED)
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
_LOW = np.uint64(0xFFFFFFFF)
_SHIFT = np.uint64(32)


@njit(cache=True, nogil=True)
def _fit(values, disp, fluid, spike, lo, hi, everyone, quadratic, a, coef, mean):
    """Least squares of ``values`` on the centred columns over the row's used entries.

    The used entries: the fluid ones (every one with ``everyone``), less the spikes.
    ``coef`` gets the slopes (0 for a column left out), ``mean`` the column means (index
    0: of the values). One pass of sums in scalars, taken about the row's first value
    (so the large common level of ``s`` does not cancel), then Gaussian elimination with
    partial pivoting on the centred normal equations in the scratch ``a`` (4 x 5).
    """
    p = 4 if quadratic else 3
    shift = values[lo]
    n = 0
    s0 = s1 = s2 = s3 = s4 = 0.0  # sums of the value - shift and of the columns
    x00 = x01 = x02 = x03 = x11 = x12 = x13 = x22 = x23 = x33 = 0.0
    y0 = y1 = y2 = y3 = 0.0  # column times value
    for j in range(lo, hi):
        if not (everyone or fluid[j]) or spike[j]:
            continue
        n += 1
        r0 = disp[j, 0]
        r1 = disp[j, 1]
        r2 = disp[j, 2]
        y = values[j] - shift
        s0 += y
        s1 += r0
        x00 += r0 * r0
        x01 += r0 * r1
        x02 += r0 * r2
        y0 += r0 * y
        s2 += r1
        x11 += r1 * r1
        x12 += r1 * r2
        y1 += r1 * y
        s3 += r2
        x22 += r2 * r2
        y2 += r2 * y
        if quadratic:
            r3 = r0 * r0 + r1 * r1 + r2 * r2
            x03 += r0 * r3
            x13 += r1 * r3
            x23 += r2 * r3
            s4 += r3
            x33 += r3 * r3
            y3 += r3 * y
    mean[0] = s0 / n + shift
    mean[1] = s1 / n
    mean[2] = s2 / n
    mean[3] = s3 / n
    mean[4] = s4 / n
    a[0, 0] = x00 - n * mean[1] * mean[1]
    a[0, 1] = x01 - n * mean[1] * mean[2]
    a[0, 2] = x02 - n * mean[1] * mean[3]
    a[1, 1] = x11 - n * mean[2] * mean[2]
    a[1, 2] = x12 - n * mean[2] * mean[3]
    a[2, 2] = x22 - n * mean[3] * mean[3]
    ybar = s0 / n
    a[0, p] = y0 - s1 * ybar
    a[1, p] = y1 - s2 * ybar
    a[2, p] = y2 - s3 * ybar
    if quadratic:
        a[0, 3] = x03 - n * mean[1] * mean[4]
        a[1, 3] = x13 - n * mean[2] * mean[4]
        a[2, 3] = x23 - n * mean[3] * mean[4]
        a[3, 3] = x33 - n * mean[4] * mean[4]
        a[3, p] = y3 - s4 * ybar
    for r in range(p):
        for c in range(r + 1, p):
            a[c, r] = a[r, c]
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
def _select(w, h, m):
    """The ``h``-th smallest of ``w[:m]``, moved so that ``w[:h] <= w[h] <= w[h + 1:m]``.

    Quickselect with a median-of-3 pivot and a branch-free Lomuto partition (the swap and
    the count are done whatever the comparison gives: no mispredicted branch per entry;
    2.2 against 4.0 us for a median of 149 by the Hoare loop it replaces, measured),
    then the entries equal to the pivot set apart, so ties end it.
    """
    lo = 0
    hi = m - 1
    while hi > lo:
        mid = (lo + hi) >> 1
        x, y, z = w[lo], w[mid], w[hi]
        if x > y:
            x, y = y, x
        if y > z:
            y = z
            if x > y:
                y = x
        pivot = y
        s = lo
        for i in range(lo, hi + 1):  # w[lo:s] < pivot <= w[s:i + 1]
            t = w[i]
            w[i] = w[s]
            w[s] = t
            s += t < pivot
        if h < s:
            hi = s - 1
            continue
        e = s
        for i in range(s, hi + 1):  # w[s:e] == pivot < w[e:i + 1]
            t = w[i]
            w[i] = w[e]
            w[e] = t
            e += t == pivot
        if h < e:
            return pivot
        lo = e
    return w[h]


@njit(cache=True, nogil=True)
def _median(a, m, w):
    """Median of ``a[:m]`` (unchanged), by selection in the scratch ``w`` (:func:`_select`)."""
    for i in range(m):
        w[i] = a[i]
    h = m // 2
    upper = _select(w, h, m)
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
def _cusum(d, m, kmin, root):
    """``(T, k)``: ``max_k |sum_(j<k) d_j| / root[k]`` over ``k in [kmin, m - kmin]``, first argmax.

    ``root[k] = sqrt(k (m - k) / m)``; the statistic is ``|C_k|`` times ``1 / root[k]``.
    """
    best = -1.0
    arg = 0
    cum = 0.0
    for k in range(1, m - kmin + 1):
        cum += d[k - 1]
        if k < kmin:
            continue
        t = abs(cum) * (1.0 / root[k])
        if t > best:
            best = t
            arg = k
    return best, arg


#: The first permutations of a row are tried one at a time, each stopped as soon as it
#: reaches ``T`` (on the 3D part at 0.4 s and the dp 0.002 tank at 0.3 s 85% and 77% of the
#: rows stop within 19); the rest in lanes of :data:`LANES` permutations side by side over
#: the ranks (:func:`_permutation_test`). 19 + 5 x 16 = 99; 3 measured slower, 35 no faster.
FIRST = 19
LANES = 16
#: Rows of more kept entries than this get their permutations generated per row instead of
#: from a table (the same permutations, so the same result: a table of ``m`` holds
#: ``permutations x (m - kmin)`` uint16, and one per ``m``).
TABLE_MAX_M = 512


@njit(cache=True, nogil=True)
def _half(state0, h):
    """32-bit draw number ``h`` of the generator started at ``state0``.

    splitmix64 is a counter: call ``c`` (0-based) mixes ``state0 + (c + 1) x`` its
    increment, so any draw is reached directly. Each call gives two draws, its high half
    (even ``h``) and its low half (odd ``h``).
    """
    _, z = _splitmix(state0 + np.uint64(h >> 1) * np.uint64(0x9E3779B97F4A7C15))
    if h & 1:
        return z & _LOW
    return z >> _SHIFT


@njit(cache=True, nogil=True)
def _permutation(state0, m, n, p, scratch):
    """The first ``n`` entries of permutation ``p`` of ``m`` elements, in ``scratch[:n]``.

    A forward Fisher-Yates shuffle of ``0 .. m - 1`` whose step ``i`` takes draw ``p n + i``
    of the row's generator (:func:`_half`): ``j = i + (draw x (m - i)) >> 32``, swap.
    """
    for i in range(m):
        scratch[i] = i
    h = p * n
    for i in range(n):
        j = i + np.int64((_half(state0, h + i) * np.uint64(m - i)) >> _SHIFT)
        t = scratch[j]
        scratch[j] = scratch[i]
        scratch[i] = t


@njit(cache=True, nogil=True)
def table_width(draws):
    """Columns of a permutation table: ``draws`` padded to FIRST + whole lanes of LANES."""
    rest = max(draws - FIRST, 0)
    return FIRST + LANES * ((rest + LANES - 1) // LANES)


@njit(cache=True, nogil=True)
def build_tables(ms, kmin, draws, seed, tab_off, tab):
    """The permutation table of each kept length in ``ms`` into ``tab``.

    Table of ``m`` (``n = m - kmin`` ranks, ``n x`` :func:`table_width` entries from
    ``tab_off[m]``): entry ``i`` of permutation ``p`` (:func:`_permutation`: the draws taken
    in order, two per generator call) at ``p n + i`` for the first :data:`FIRST` (one after
    the other, as they are tried), at ``FIRST n + i x lanes + (p - FIRST)`` for the others
    (transposed, as the lanes read them; ``lanes`` the width less ``FIRST``; the columns
    from ``draws`` on are padding, 0). Fixed by :data:`SEED` and ``m`` alone, so
    independent of the values.
    """
    lanes = table_width(draws) - FIRST
    longest = 1
    for m in ms:
        longest = max(longest, m)
    scratch = np.empty(longest, dtype=np.int64)
    for m in ms:
        n = m - kmin
        base = tab_off[m]
        state = _row_seed(m, seed)
        z = np.uint64(0)
        h = 0
        for p in range(draws):
            for i in range(m):
                scratch[i] = i
            for i in range(n):
                if h & 1:
                    rnd = z & _LOW
                else:
                    state, z = _splitmix(state)
                    rnd = z >> _SHIFT
                h += 1
                j = i + np.int64((rnd * np.uint64(m - i)) >> _SHIFT)
                t = scratch[j]
                scratch[j] = scratch[i]
                scratch[i] = t
                if p < FIRST:
                    tab[base + p * n + i] = t
                else:
                    tab[base + FIRST * n + i * lanes + (p - FIRST)] = t
        for p in range(draws, FIRST + lanes):
            for i in range(n):
                if p < FIRST:
                    tab[base + p * n + i] = 0
                else:
                    tab[base + FIRST * n + i * lanes + (p - FIRST)] = 0


@njit(cache=True, nogil=True)
def _permutation_test(d, m, kmin, lim, draws, stop, tab, base, seed, cum, top, scratch):
    """Sequential Monte-Carlo permutation test (Besag & Clifford 1991): (p, permutations).

    Permutation ``p`` of the row (``p = 0 .. draws - 1``, the same for every row of ``m``
    kept entries: the table ``tab`` from ``base``, or generated here when ``base < 0``)
    *reaches* ``T`` when its CUSUM ``sum_(i<k) d[pi_p(i)]`` has ``|C_k| >= lim[k]`` at some
    ``k`` (``lim[k] = thr root[k]`` for ``k >= kmin``, ``+inf`` below). The p-value is
    ``stop / (index + 1)`` of the ``stop``-th reaching permutation, else ``(1 + reaching) /
    (draws + 1)``; the second number is ``index + 1``, else ``draws``. The first
    :data:`FIRST` permutations go one at a time, each stopped where it reaches ``T``; the
    rest in lanes of :data:`LANES` side by side over the ranks (each lane's sum taken in
    the same order, so the same bits; a lane reaches when ``max_k (|C_k| - lim[k]) >= 0``,
    which for finite numbers is ``|C_k| >= lim[k]`` at some ``k``): a row that got that
    far (most are significant) draws them all anyway.
    """
    n = m - kmin
    lanes = table_width(draws) - FIRST
    g = 0
    state0 = _row_seed(m, seed)
    first = min(FIRST, draws) if base >= 0 else draws
    for p in range(first):
        if base < 0:
            _permutation(state0, m, n, p, scratch)
        c = 0.0
        for i in range(n):
            if base >= 0:
                c += d[tab[base + p * n + i]]
            else:
                c += d[scratch[i]]
            if abs(c) >= lim[i + 1]:
                g += 1
                break
        if g >= stop:
            return stop / (p + 1.0), p + 1
    p0 = first
    while p0 < draws:
        for q in range(LANES):
            cum[q] = 0.0
            top[q] = -np.inf
        for i in range(n):
            row = base + FIRST * n + i * lanes + (p0 - FIRST)
            x = lim[i + 1]
            for q in range(LANES):
                c = cum[q] + d[tab[row + q]]
                cum[q] = c
                top[q] = max(top[q], abs(c) - x)
        for q in range(min(LANES, draws - p0)):
            if top[q] >= 0.0:
                g += 1
                if g >= stop:
                    return stop / (p0 + q + 1.0), p0 + q + 1
        p0 += LANES
    return (g + 1.0) / (draws + 1.0), draws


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
    order,
    kept,
    buf,
    work,
    root,
    a,
    coef,
    mean,
    spike,
    huber,
    tab_off,
    tab,
    cum,
    hit,
    scratch,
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
        nf += fluid[j]
    everyone = nf < p + 3  # too few fluid neighbours: the fit uses them all
    # the fit, its residuals and their robust scale; once more without the spikes, if any
    # (one call site each: the kernel compiles in less time)
    n_spikes = 0
    m = L
    for again in range(2):
        _fit(values, disp, fluid, spike, lo, hi, everyone, quadratic, a, coef, mean)
        _residuals(values, disp, lo, hi, quadratic, coef, mean, e)
        m = L - L  # int64, not the literal 0 (which compiles _median a second time)
        for j in range(L):
            if not spike[lo + j]:
                order[m] = j  # original rank of kept entry m
                kept[m] = e[j]
                m += 1
        med = _median(kept, m, work)
        for j in range(m):
            buf[j] = abs(kept[j] - med)
        scale = MAD_SCALE * _median(buf, m, work)
        if again:
            break
        # spikes: the few entries far off the others (their values only, not their order)
        limit = spike_k * scale
        n_out = 0
        for j in range(L):
            n_out += buf[j] > limit
        if not (1 <= n_out <= max_spikes and scale > 0.0):
            break
        for j in range(L):
            if buf[j] > limit:
                spike[lo + j] = True
                n_spikes += 1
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
    # the values tested: the kept residuals, or with ``huber`` their Huber-clipped scores
    # clip((e - median) / (huber x scale), -1, 1) (a function of the values alone: the
    # permutation null stays exact)
    if huber > 0.0 and scale > 0.0:
        cs = huber * scale
        for j in range(m):
            work[j] = min(max((kept[j] - med) / cs, -1.0), 1.0)
    else:
        for j in range(m):
            work[j] = kept[j]
    total = 0.0
    for j in range(m):
        total += work[j]
    centre = total / m
    ss = 0.0
    for j in range(m):
        buf[j] = work[j] - centre
        ss += buf[j] * buf[j]
    if not ss > 0.0:
        return _DEGENERATE, np.nan, 0, 0, scale, np.nan, n_spikes, grad, np.nan, 0
    for k in range(kmin, m - kmin + 1):
        root[k] = np.sqrt(k * (m - k) / m)
    best, k = _cusum(buf, m, kmin, root)
    before = 0.0
    for t in range(k):
        before += kept[t]
    after = 0.0
    for t in range(k, m):
        after += kept[t]
    step = after / (m - k) - before / k
    thr = best * (1.0 - TIE_RTOL)
    for t in range(1, kmin):
        root[t] = np.inf  # now the limits of |C_t|: none below kmin
    for t in range(kmin, m - kmin + 1):
        root[t] = thr * root[t]
    base = tab_off[m] if m < tab_off.size else -1
    pval, made = _permutation_test(
        buf, m, kmin, root, draws, stop, tab, base, seed, cum, hit, scratch
    )
    stat = best / np.sqrt(ss / (m - 1.0))
    return _OK, stat, k, order[k], scale, step, n_spikes, grad, pval, made


#: Rows per block of the threaded driver (and per allocation of the scratch arrays).
BLOCK = 256


@njit(cache=True, nogil=True)
def step_block(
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
    huber,
    longest,
    tab_off,
    tab,
    c0,
    c1,
    out_i,
    out_f,
    spike,
):
    """The test on the rows ``c0 .. c1 - 1`` of a CSR block, on one thread, in place.

    ``huber``: 0 tests the kept residuals, else their Huber-clipped scores (module
    docstring). ``longest``: at least the longest row. Writes ``out_i[:, c]`` (int64): status, kept
    (L' the tested length), first (the number of neighbours before the first kept entry
    after the break; 0 untested), n_spikes, made (permutations drawn); ``out_f[:, c]``
    (float64): stat (T, NaN untested), sigma (robust scale of the kept residuals), step,
    grad (|b| of the fit), pvalue; ``spike`` (bool per entry, False on entry) of the
    rows' entries. The serial kernel (``c0 = 0``, ``c1 = n``) and the threaded one's block.
    """
    e = np.empty(longest)
    order = np.empty(longest, dtype=np.int64)
    kept = np.empty(longest)
    buf = np.empty(longest)
    work = np.empty(longest)
    root = np.empty(longest + 1)
    a = np.empty((4, 5))
    coef = np.zeros(4)
    mean = np.zeros(5)
    cum = np.empty(LANES)
    hit = np.empty(LANES)
    scratch = np.empty(longest, dtype=np.int64)
    for c in range(c0, c1):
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
            order,
            kept,
            buf,
            work,
            root,
            a,
            coef,
            mean,
            spike,
            huber,
            tab_off,
            tab,
            cum,
            hit,
            scratch,
        )
        out_i[0, c] = st
        out_i[1, c] = (hi - lo) - ns
        out_i[2, c] = f
        out_i[3, c] = ns
        out_i[4, c] = md
        out_f[0, c] = t
        out_f[1, c] = sg
        out_f[2, c] = sp
        out_f[3, c] = g
        out_f[4, c] = pv


@njit(cache=True, nogil=True, parallel=True)
def step_rows_parallel(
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
    huber,
    longest,
    tab_off,
    tab,
    out_i,
    out_f,
    spike,
):
    """:func:`step_block` on every row, over numba's threads.

    ``prange`` over blocks of :data:`BLOCK` rows; each row's result depends on that row
    alone: the same result for any thread count.
    """
    n = offsets.size - 1
    nblocks = (n + BLOCK - 1) // BLOCK
    for blk in prange(nblocks):
        step_block(
            values, disp, fluid, offsets, quadratic, spike_k, max_spikes, kmin, min_length,
            draws, stop, seed, huber, longest, tab_off, tab, blk * BLOCK,
            min(n, (blk + 1) * BLOCK), out_i, out_f, spike,
        )  # fmt: skip
