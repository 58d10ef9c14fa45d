"""Compiled kernels of :func:`dsph_post.io.atomic.csv_text` (numba; imported on use).

A table's text is built from texts and codes: each column is a list of distinct texts
(one byte buffer ``blob`` with their ``starts``) and, per row, the number of its text;
:func:`assemble` joins them into the CSV's bytes. Integers get their decimal texts here
(:func:`int_texts`, as Python's ``str``); float and string texts are made in Python,
once per distinct value. The reference is pandas' own writer (``DataFrame.to_csv``),
which tests/test_io_atomic.py compares the text with.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def int_texts(magnitude, negative):
    """The decimal text of each integer (``str(int)``): ``(blob, starts)``.

    ``magnitude``: the absolute values as uint64 (so int64's minimum fits), ``negative``:
    where a ``-`` goes before it. Text ``i`` is ``blob[starts[i]:starts[i + 1]]``.
    """
    n = magnitude.size
    starts = np.empty(n + 1, np.int64)
    blob = np.empty(n * 21, np.uint8)  # at most 20 digits and a sign
    digits = np.empty(20, np.uint8)
    ten = np.uint64(10)
    pos = 0
    for i in range(n):
        starts[i] = pos
        if negative[i]:
            blob[pos] = 45  # "-"
            pos += 1
        m = magnitude[i]
        k = 0
        while True:
            digits[k] = np.uint8(48 + m % ten)
            m //= ten
            k += 1
            if m == 0:
                break
        for j in range(k):
            blob[pos + j] = digits[k - 1 - j]
        pos += k
    starts[n] = pos
    return blob[:pos].copy(), starts


@njit(cache=True, nogil=True)
def assemble(blob, starts, codes, eol):
    """The rows' bytes: row ``r`` is the texts ``codes[:, r]`` joined by commas, then ``eol``."""
    ncols, n = codes.shape
    total = n * (ncols - 1 + eol.size)
    for r in range(n):
        for c in range(ncols):
            t = codes[c, r]
            total += starts[t + 1] - starts[t]
    out = np.empty(total, np.uint8)
    pos = 0
    for r in range(n):
        for c in range(ncols):
            t = codes[c, r]
            for j in range(starts[t], starts[t + 1]):
                out[pos] = blob[j]
                pos += 1
            if c < ncols - 1:
                out[pos] = 44  # ","
                pos += 1
        for j in range(eol.size):
            out[pos] = eol[j]
            pos += 1
    return out
