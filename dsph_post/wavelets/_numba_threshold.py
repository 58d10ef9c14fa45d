"""Compiled (numba) iterations of the coherent threshold (:func:`threshold.iterative_threshold`).

:func:`threshold_iterations` runs the re-estimations of ``sigma^2`` of paper eqn 5 in one
pass over the coefficients an iteration: the coefficients below the cut are gathered in
order (as numpy's ``d2[inc]``), summed by :func:`pairwise_sum`, and the next cut's set is
compared with the last while the next gather is made. The numpy loop it replaced made four
passes an iteration (the mask, its count, the gather and sum, ``array_equal``), and the
tank's developed flow takes 45-50 iterations (docs/performance.md).

:func:`pairwise_sum` is numpy's summation of a contiguous float64 array (``np.add.reduce``:
blocks of at most 128 summed with eight accumulators, halves split at a multiple of 8 and
added), so every ``sigma^2``, and so every cut, is the numpy loop's bit for bit
(``tests/test_wavelets_threshold.py`` compares int64 views with ``np.sum`` and with that
loop, kept in the test). No fastmath: the additions stay in this order.

Compiled on first call and cached on disk (``cache=True``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

#: numpy's ``PW_BLOCKSIZE``: blocks up to this long are summed without a split.
BLOCK = 128

#: :func:`threshold_iterations`' outcome codes.
CAPPED, CONVERGED, COLLAPSED = 0, 1, 2


@njit(cache=True, nogil=True)
def _block_sum(a, lo, n):
    """The sum numpy makes of ``a[lo:lo + n]``, ``n <= BLOCK``: eight accumulators, the rest."""
    if n < 8:
        res = 0.0
        for i in range(n):
            res += a[lo + i]
        return res
    r0 = a[lo]
    r1 = a[lo + 1]
    r2 = a[lo + 2]
    r3 = a[lo + 3]
    r4 = a[lo + 4]
    r5 = a[lo + 5]
    r6 = a[lo + 6]
    r7 = a[lo + 7]
    stop = n - n % 8
    i = 8
    while i < stop:
        r0 += a[lo + i]
        r1 += a[lo + i + 1]
        r2 += a[lo + i + 2]
        r3 += a[lo + i + 3]
        r4 += a[lo + i + 4]
        r5 += a[lo + i + 5]
        r6 += a[lo + i + 6]
        r7 += a[lo + i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[lo + i]
        i += 1
    return res


@njit(cache=True, nogil=True)
def pairwise_sum(a, n):
    """``np.sum(a[:n])`` of a contiguous float64 array, bit for bit (numpy's pairwise sum).

    numpy recurses: a range over :data:`BLOCK` splits at ``n/2`` less ``(n/2) % 8`` and
    returns ``left + right``; the reduction starts from add's identity, ``0.0 +``. Here the
    same tree from a stack of ranges (a recursive kernel crashes when numba loads it from
    its cache): each split pushes its two halves and a join, which adds the two sums on
    top of the value stack (a sum's bits do not depend on the order of its two terms).
    """
    if n <= BLOCK:
        return 0.0 + _block_sum(a, 0, n)
    size = 3 * 64  # the tree is at most log2(n) deep
    lo_s = np.empty(size, dtype=np.int64)
    n_s = np.empty(size, dtype=np.int64)  # -1: a join
    values = np.empty(size)
    top = 0
    nv = 0
    lo_s[0] = 0
    n_s[0] = n
    while top >= 0:
        lo = lo_s[top]
        m = n_s[top]
        top -= 1
        if m < 0:
            nv -= 1
            values[nv - 1] = values[nv - 1] + values[nv]
        elif m <= BLOCK:
            values[nv] = _block_sum(a, lo, m)
            nv += 1
        else:
            half = m // 2
            half -= half % 8
            n_s[top + 1] = -1
            lo_s[top + 2] = lo + half
            n_s[top + 2] = m - half
            lo_s[top + 3] = lo
            n_s[top + 3] = half
            top += 3
    return 0.0 + values[0]


@njit(cache=True, nogil=True)
def threshold_iterations(d2, s2, eps, lnn, c, subset, tol, max_iter, floor):
    """The re-estimations of ``sigma^2`` after ``sigma_0^2 = s2`` (cut ``eps``), paper eqn 5.

    ``sigma_(k+1)^2`` is the sum of ``d2`` below ``eps_k^2`` over their number
    (``subset``) or over ``N``; ``eps = sqrt(c sigma^2 lnn)``. Stops when ``sigma^2 <=
    floor`` (collapse), when its relative change is below ``tol`` or the set below the cut
    does not change (converged), or after ``max_iter``.

    Returns ``(outcome, iterations, last eps, the sigma^2 of each iteration)``, outcome
    :data:`CAPPED`, :data:`CONVERGED` or :data:`COLLAPSED` (then the low cut is 0).
    """
    n = d2.shape[0]
    below = np.empty(n)
    hist = np.empty(max_iter)
    e2 = eps * eps
    m = 0
    for i in range(n):  # branch-free: about half the coefficients are below, at random
        v = d2[i]
        below[m] = v
        m += v < e2
    for it in range(1, max_iter + 1):
        div = m if subset else n
        s2_new = pairwise_sum(below, m) / div if div else 0.0
        hist[it - 1] = s2_new
        if s2_new <= floor:
            return COLLAPSED, it, 0.0, hist[:it]
        eps = math.sqrt(c * s2_new * lnn)
        e2_old = e2
        e2 = eps * eps
        changed = False
        m = 0
        for i in range(n):
            v = d2[i]
            now = v < e2
            changed |= now != (v < e2_old)
            below[m] = v
            m += now
        if abs(s2_new - s2) < tol * s2 or not changed:
            return CONVERGED, it, eps, hist[:it]
        s2 = s2_new
    return CAPPED, max_iter, eps, hist[:max_iter]
