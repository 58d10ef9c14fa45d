"""Compiled (numba) kernels of the neighbour search: a cell-linked list, as DualSPHysics uses.

:func:`cell_sort` bins the particles into cells of side at least ``support / per`` with
a stable counting sort (O(N + cells)) and copies the sorted coordinates into one contiguous
array a coordinate (``per``: :data:`~dsph_post.sph.neighbours.CELLS_PER_SUPPORT`, cells of
``h`` in 3D, of ``2h`` in 2D). The exact test ``r_ij <= support`` and the distance
``sqrt(sum_k (q_k - p_k)^2)`` (components summed in coordinate order, no fastmath) are the
same floating-point expressions as in :func:`dsph_post.sph.neighbours.find_neighbours_kdtree`,
so the lists agree bit for bit.

Cells
-----
A centre scans the rows of cells along x (contiguous runs of the sorted arrays) whose y
(and z) cells lie within the support, visited in cell order (neighbouring centres read
the same cells, which stay in cache). In 3D a row is skipped when its y and z slabs alone
are farther than the support, and cut along x to the cells within
``sqrt(support^2 - g_y^2 - g_z^2)`` (:func:`_run`): with cells of h the candidates are
about 2.3 times the neighbours (318 for 140 on the 3D dam break, against 660 in the 27
cells of 2h). Every gap is taken less a pad of :data:`PAD` cells and every reach grown by
it, far above the rounding that can put a particle in the cell beside its own, so no
particle within the support is missed. Period images are searched by scanning around
``pos_i - shift`` for every shift.

One pass, :func:`_search_rows` (compiled once a dimension: :data:`search_rows_2d`,
:data:`search_rows_3d`), the one kernel that writes lists. Each row, in centre order,
gathers its runs of cells, then its candidates with ``r^2 <= support^2 (1 + RSQ_MARGIN)``
(a branch-free append), keeps those with ``sqrt(r^2) <= support`` while it puts each in a bucket by
``r^D`` (branch-free too), and is written once, right after the row before, into lists
of a guessed size that the caller grows when a row does not fit: each hit at its place
in the buckets' order, then an insertion sort by ``(r, Idp)`` of the written row (rows of
at most :data:`RANK_MAX` hits: each hit at its rank). No count pass: the distances are
computed once. Rows with hits through several period images (rare) are ordered by
:func:`_order_row` and deduped within the row.

Threads: the caller (:func:`dsph_post.sph.neighbours.find_neighbours_numba`) cuts the
centre rows into runs of consecutive rows and calls the one kernel on each from its own
Python thread (``nogil=True``), each into its own lists, then joins them. A row depends on
the inputs alone, so the lists are the same bits for any number of runs; no kernel is
compiled with ``parallel=True``. Importing this module still asks numba for its fork-safe
threading layer (:func:`~dsph_post.sph._compiled.forksafe_layer`) for the kernels that
have threads (the detector's): its default here, GNU OpenMP, kills a forked ``--jobs``
worker that enters parallel code.

:data:`count_pairs` counts the entries of every row without building them (O(N) memory:
the memory budget's exact count, and :func:`~dsph_post.sph.neighbours.count_neighbours`).
It decides on ``r^2`` alone, which is exact away from the support (:data:`RSQ_MARGIN`), in
a branch-free loop that the compiler vectorises; only a row with a candidate in the thin
band around ``support^2`` is recounted with the exact ``sqrt(r^2) <= support``.

The run loops index the sorted arrays with unsigned integers: with signed ones numba adds a
negative-index wrap-around to every load, which turned the vectorised loads into gathers
and made the count pass three times slower (measured).

Importing this module compiles nothing; the functions are compiled on first call and
cached on disk (``cache=True``), so later processes load them.
"""

from __future__ import annotations

import types

import numpy as np
from numba import njit

from ._compiled import forksafe_layer

forksafe_layer()  # before anything starts numba's threads (its docstring)

#: The cell side is the support times ``1 + CELL_MARGIN``: a pair at r <= support is then
#: always in adjacent cells, whatever the rounding of ``(x - lo) / cell``.
CELL_MARGIN = 1e-6

#: Relative band around ``support^2`` in which a pair is decided by the exact
#: ``sqrt(r^2) <= support``; outside it ``r^2`` alone decides. The band is 1e7 times the
#: relative rounding of ``r^2``, ``support^2`` and the square root (about 1e-16 each), so a
#: pair decided on ``r^2`` is decided the same way by the exact test.
RSQ_MARGIN = 1e-9

#: Pad of the cell bounds, as a fraction of the cell side: a row of cells is skipped, or
#: cut short along x, only when every particle it holds is farther than the support by
#: more than the rounding of a cell index (module docstring, "Cells").
PAD = 1e-6

#: Rows up to this length without period images are ordered by counting each hit's place
#: (O(nk^2), branch-free, vectorised: faster on the 2D tank's rows of 19 than the
#: buckets' scatter), longer ones by buckets (:func:`_order_row`).
RANK_MAX = 32


@njit(cache=True, nogil=True)
def cell_sort(p, support, centres, per, box):
    """Bin the particles by cell (stable counting sort) and prepare the arrays of both passes.

    The grid covers ``box`` (``box[0]`` its lower corner, ``box[1]`` its upper; the
    particles' bounding box, or their bulk when a far particle would make that one huge:
    :func:`dsph_post.sph.neighbours.grid_box`); a particle outside it goes to the border
    cell it is beyond (the border cells are clipped, infinite: :func:`_span`, :func:`_gap`).
    The cell side is ``support (1 + CELL_MARGIN) / per`` (``per`` cells a support), grown
    by 1.5 while the box would hold more than ``8 N + 64`` cells (a tiny h in a big
    domain): larger cells cost time, never correctness.

    The coordinates must be finite (checked by the caller, ``neighbours._check``).

    Returns
    -------
    lo : (d,) float64
        The grid's lower corner (``box[0]``).
    ext : (2, d) float64
        The particles' extent along each axis: ``ext[0]`` the minimum, ``ext[1]`` the
        maximum (the border cells reach to it).
    cell : float
        The cell side.
    ncell : (3,) int64
        Cells per axis (the unused third is 1 in 2D).
    order : (N,) int64
        Particle at each sorted position (sorted by linear cell id, stable).
    start : (cells + 1,) int64
        First sorted position of every cell.
    ps : (d, N) float64
        Coordinate ``k`` of the particle at sorted position ``a`` is ``ps[k, a]``.
    csort : (n_centres,) int64
        Sorted position of every centre, in cell order (the order both passes visit them).
    crow : (n_centres,) int64
        Row of each of them (its place in ``centres``).
    """
    n, d = p.shape
    lo = np.empty(d)
    hi = np.empty(d)
    ext = np.empty((2, d))
    for k in range(d):
        lo[k] = box[0, k]
        hi[k] = max(box[1, k], box[0, k])
        ext[0, k] = p[0, k]
        ext[1, k] = p[0, k]
    for a in range(n):
        for k in range(d):
            x = p[a, k]
            ext[0, k] = min(ext[0, k], x)
            ext[1, k] = max(ext[1, k], x)
    # loops, not np.ones / np.full / a slice copy: each array function cost about a
    # second of this kernel's first compile (docs/performance.md, "First run")
    ncell = np.empty(3, dtype=np.int64)
    for k in range(3):
        ncell[k] = 1
    order = np.empty(n, dtype=np.int64)  # every position is written below
    ps = np.empty((d, n))
    row_of = np.empty(n, dtype=np.int64)
    for a in range(n):
        row_of[a] = -1
    cell = support * (1 + CELL_MARGIN) / per
    while True:
        total = 1.0
        for k in range(d):
            ncell[k] = int(np.floor(max(hi[k] - lo[k], 0.0) / cell)) + 1
            total *= ncell[k]
        if total <= 8 * n + 64:
            break
        cell *= 1.5
    cid = np.empty(n, dtype=np.int64)
    cells = ncell[0] * ncell[1] * ncell[2]
    start = np.empty(cells + 1, dtype=np.int64)
    for c in range(cells + 1):
        start[c] = 0
    for a in range(n):
        lin = 0
        mult = 1
        for k in range(d):
            v = (p[a, k] - lo[k]) / cell  # clipped before it is an integer (a far particle)
            top = ncell[k] - 1
            c = 0 if not v > 0.0 else (top if v >= top else int(np.floor(v)))
            lin += c * mult
            mult *= ncell[k]
        cid[a] = lin
        start[lin + 1] += 1
    for c in range(cells):
        start[c + 1] += start[c]
    fill = np.empty(cells, dtype=np.int64)
    for c in range(cells):
        fill[c] = start[c]
    for a in range(n):
        t = fill[cid[a]]
        fill[cid[a]] = t + 1
        order[t] = a
        for k in range(d):
            ps[k, t] = p[a, k]
    for c in range(centres.shape[0]):
        row_of[centres[c]] = c
    m = centres.shape[0]
    csort = np.empty(m, dtype=np.int64)
    crow = np.empty(m, dtype=np.int64)
    k = 0
    for a in range(n):
        c = row_of[order[a]]
        if c >= 0:
            csort[k] = a
            crow[k] = c
            k += 1
    return lo, ext, cell, ncell, order, start, ps, csort, crow


@njit(cache=True, nogil=True)
def _span(x, reach, lo, cell, nc, xmin, xmax):
    """First and last cell index (clipped to the grid) of ``[x - reach, x + reach]``.

    ``(1, 0)`` (empty) when the interval misses the particles' extent ``[xmin, xmax]``
    along the axis: an image far outside the box. The border cells reach to the extent
    (the grid may cover the bulk of the particles alone, :func:`cell_sort`), so the index
    is clipped, in floating point before it becomes an integer (no overflow for a far
    particle).
    """
    if x + reach < xmin or x - reach > xmax:
        return 1, 0
    v0 = (x - reach - lo) / cell
    v1 = (x + reach - lo) / cell
    top = nc - 1
    c0 = 0 if not v0 > 0.0 else (top if v0 >= top else int(np.floor(v0)))
    c1 = 0 if not v1 > 0.0 else (top if v1 >= top else int(np.floor(v1)))
    return c0, c1


@njit(cache=True, nogil=True)
def _gap(x, lo, cell, c, nc, xmin, xmax, pad):
    """Distance from ``x`` to the slab of cell ``c`` along one axis, less ``pad`` (>= 0).

    The first and the last cell's slabs reach to the particles' extent ``[xmin, xmax]``
    (the clipped border cells of :func:`cell_sort`).
    """
    a = lo + c * cell
    b = a + cell
    if c == 0:
        a = min(a, xmin)
    if c == nc - 1:
        b = max(b, xmax)
    g = 0.0
    if x < a:
        g = a - x
    elif x > b:
        g = x - b
    return max(g - pad, 0.0)


@njit(cache=True, nogil=True)
def _run(x0, g2, reach, pad, lo0, xmin0, xmax0, cell, nc0, start, base, prune):
    """Sorted positions ``[a0, a1)`` of the cells of one x-row within ``reach`` of the centre.

    ``g2``: the squared gaps (each less ``pad``) from the centre to the row's y and z
    slabs. The row is skipped (``a0 == a1``) when they alone exceed ``reach``, else its
    cells are those within ``sqrt(reach^2 - g2) + pad`` of ``x0`` along x: every
    particle within ``support`` of the centre is in them (module docstring, "Cells").
    Without ``prune`` (2D) every row's cells within ``reach`` along x.
    """
    if not prune:  # 2D: three rows of short runs, where the pruning cost more than it saved
        l0, h0 = _span(x0, reach, lo0, cell, nc0, xmin0, xmax0)
        if l0 > h0:
            return np.uint64(0), np.uint64(0)
        return np.uint64(start[base + l0]), np.uint64(start[base + h0 + 1])
    rem = reach * reach - g2
    if rem < 0.0:
        return np.uint64(0), np.uint64(0)
    l0, h0 = _span(x0, np.sqrt(rem) + pad, lo0, cell, nc0, xmin0, xmax0)
    if l0 > h0:
        return np.uint64(0), np.uint64(0)
    return np.uint64(start[base + l0]), np.uint64(start[base + h0 + 1])


# The run loops compute r^2 of the image q = p_j + t with t = 0 for shift 0: adding 0.0
# turns a -0.0 into +0.0, which changes the sign of a zero difference but never its square,
# so r^2 has the bits of the reference's. The displacements, where the sign of a zero
# counts, are computed without it (the fill and the one pass). The inner loops are
# written out in the passes and index the sorted arrays with unsigned integers.


@njit(cache=True, nogil=True)
def _count_exact(x0, x1, x2, p0, p1, p2, start, lo, ext, cell, ncell, shifts, support, three):
    """Entries of one centre by the exact ``sqrt(r^2) <= support`` on every candidate.

    The slow path of :func:`count_pairs`, for a row with a candidate in the band around
    ``support^2``; the particle itself is counted (as there).
    """
    pad = cell * PAD
    reach = support + pad
    count = 0
    for s in range(shifts.shape[0]):
        t0 = shifts[s, 0]
        t1 = shifts[s, 1]
        t2 = shifts[s, 2] if three else 0.0
        l1, h1 = _span(x1 - t1, reach, lo[1], cell, ncell[1], ext[0, 1], ext[1, 1])
        l2, h2 = 0, 0
        if three:
            l2, h2 = _span(x2 - t2, reach, lo[2], cell, ncell[2], ext[0, 2], ext[1, 2])
        for c2 in range(l2, h2 + 1):
            gz = (
                _gap(x2 - t2, lo[2], cell, c2, ncell[2], ext[0, 2], ext[1, 2], pad)
                if three
                else 0.0
            )
            for c1 in range(l1, h1 + 1):
                gy = _gap(x1 - t1, lo[1], cell, c1, ncell[1], ext[0, 1], ext[1, 1], pad)
                base = (c2 * ncell[1] + c1) * ncell[0]
                a0, a1 = _run(
                    x0 - t0,
                    gy * gy + gz * gz,
                    reach,
                    pad,
                    lo[0],
                    ext[0, 0],
                    ext[1, 0],
                    cell,
                    ncell[0],
                    start,
                    base,
                    three,
                )
                for a in range(a0, a1):
                    e0 = (p0[a] + t0) - x0
                    e1 = (p1[a] + t1) - x1
                    acc = e0 * e0 + e1 * e1
                    if three:
                        e2 = (p2[a] + t2) - x2
                        acc = acc + e2 * e2
                    if np.sqrt(acc) <= support:
                        count += 1
    return count


def _count_rows(ps, start, lo, ext, cell, ncell, shifts, support, csort, crow):
    """Entries (j, image) within ``support`` of each centre row, and each one's candidates.

    The body of :data:`count_pairs`: one iteration a centre (``csort``: their sorted
    positions, ``crow``: their rows, here ``0, 1, ...`` of the run given), each writing
    its own row's count.

    The counts are before the dedupe of period images; ``cand``: the candidates
    (particles in the cells scanned) of each row. Branch-free on ``r^2``:
    ``r^2 < lo2`` is in, ``r^2 > hi2`` out (:data:`RSQ_MARGIN`); a row with a candidate
    between is recounted by :func:`_count_exact`. The particle itself (``r^2 = 0``, in its
    own cell, shift 0) is counted, then taken off.
    """
    m = csort.shape[0]
    d = ps.shape[0]
    three = d == 3
    p0 = ps[0]
    p1 = ps[1]
    p2 = ps[d - 1]
    counts = np.empty(m, dtype=np.int64)  # every row is written (crow: each row once)
    cand = np.empty(m, dtype=np.int64)
    lo2 = support * support * (1.0 - RSQ_MARGIN)
    hi2 = support * support * (1.0 + RSQ_MARGIN)
    pad = cell * PAD
    reach = support + pad
    for k in range(m):
        ai = csort[k]
        x0 = p0[ai]
        x1 = p1[ai]
        x2 = p2[ai] if three else 0.0
        n_in = 0
        n_hi = 0
        n_cand = 0
        for s in range(shifts.shape[0]):
            t0 = shifts[s, 0]
            t1 = shifts[s, 1]
            t2 = shifts[s, 2] if three else 0.0
            l1, h1 = _span(x1 - t1, reach, lo[1], cell, ncell[1], ext[0, 1], ext[1, 1])
            l2, h2 = 0, 0
            if three:
                l2, h2 = _span(x2 - t2, reach, lo[2], cell, ncell[2], ext[0, 2], ext[1, 2])
            for c2 in range(l2, h2 + 1):
                gz = (
                    _gap(x2 - t2, lo[2], cell, c2, ncell[2], ext[0, 2], ext[1, 2], pad)
                    if three
                    else 0.0
                )
                for c1 in range(l1, h1 + 1):
                    gy = _gap(x1 - t1, lo[1], cell, c1, ncell[1], ext[0, 1], ext[1, 1], pad)
                    base = (c2 * ncell[1] + c1) * ncell[0]
                    a0, a1 = _run(
                        x0 - t0,
                        gy * gy + gz * gz,
                        reach,
                        pad,
                        lo[0],
                        ext[0, 0],
                        ext[1, 0],
                        cell,
                        ncell[0],
                        start,
                        base,
                        three,
                    )
                    n_cand += np.int64(a1 - a0)
                    if three:
                        for a in range(a0, a1):
                            e0 = (p0[a] + t0) - x0
                            e1 = (p1[a] + t1) - x1
                            e2 = (p2[a] + t2) - x2
                            acc = e0 * e0 + e1 * e1 + e2 * e2
                            n_in += np.int64(acc < lo2)
                            n_hi += np.int64(acc <= hi2)
                    else:
                        for a in range(a0, a1):
                            e0 = (p0[a] + t0) - x0
                            e1 = (p1[a] + t1) - x1
                            acc = e0 * e0 + e1 * e1
                            n_in += np.int64(acc < lo2)
                            n_hi += np.int64(acc <= hi2)
        if n_hi != n_in:  # rare: a candidate within RSQ_MARGIN of the support
            n_in = _count_exact(
                x0, x1, x2, p0, p1, p2, start, lo, ext, cell, ncell, shifts, support, three
            )
        counts[crow[k]] = n_in - 1
        cand[k] = n_cand
    return counts, cand


@njit(cache=True, nogil=True)
def _order_row(nk, key_r, key_id, perm, bucket, first, scale, three):
    """``perm[:nk]``: the hits of a row in ``(r, Idp)`` order, stable (hit order on ties).

    No general sort: a counting sort of the hits into ``nk`` buckets by ``r^D / support^D``
    (``scale = 1 / support^D``: a uniform cloud fills them evenly), which is a
    non-decreasing function of ``r`` in floating point (each product correctly rounded),
    so two hits in the order of their buckets are in ``r`` order and equal ``r`` share a
    bucket; then an insertion sort by ``(r, Idp)`` of the bucketed row, which moves a hit
    only within its bucket (about one a bucket): O(nk) on a row of any length. Both steps
    are stable, so the order is that of a stable sort by ``(r, Idp)`` of the hits.
    ``bucket`` (nk) and ``first`` (nk + 1) are scratch.
    """
    for b in range(nk + 1):
        first[b] = 0
    for k in range(nk):
        r = key_r[k]
        v = r * r * scale
        if three:
            v = v * r
        b = min(np.int64(v * nk), nk - 1)  # r <= support: v <= 1 (to round-off)
        bucket[k] = b
        first[b + 1] += 1
    for b in range(nk):
        first[b + 1] += first[b]
    for k in range(nk):
        b = bucket[k]
        perm[first[b]] = k
        first[b] += 1
    for t in range(1, nk):
        k = perm[t]
        rk = key_r[k]
        ik = key_id[k]
        u = t - 1
        while u >= 0:
            w = perm[u]
            rw = key_r[w]
            if rw < rk or (rw == rk and key_id[w] <= ik):
                break
            perm[u + 1] = w
            u -= 1
        perm[u + 1] = k


def _search_rows(
    ps, order, start, lo, ext, cell, ncell, shifts, support, rowpos, ids, ids_of, col1, k0, w0,
    out_j, out_d, out_r, offsets,
):  # fmt: skip
    """Rows ``k0, k0 + 1, ...`` in one pass, each written once after the one before.

    The search of a run of centre rows (:func:`dsph_post.sph.neighbours._one_pass`): no
    count pass. Row ``k`` (``rowpos[k]`` its sorted position) is written from
    ``offsets[k]`` (``w0`` for ``k0``) into ``out_j``, ``out_d``, ``out_r``, the same
    entries, order and bits as the kd tree's search gives it (the same exact test and
    distance and displacement expressions, the dedupe of period images within the row).
    Returns the first row not written: ``m`` when all are, else the row that did not fit
    in the lists' capacity (``offsets[k]`` is set; the caller grows the lists and calls
    again from there).

    The scratch of a row (its candidates) grows when a row has more candidates than any
    before; the cells scanned are gathered first as runs ``[a0, a1)``, with their shift,
    so that the candidates are known before they are read.
    """
    m = rowpos.shape[0]
    d = ps.shape[0]
    three = THREE  # a constant of each copy: numba prunes the other dimension's code
    p0 = ps[0]
    p1 = ps[1]
    p2 = ps[d - 1]
    hi2 = support * support * (1.0 + RSQ_MARGIN)
    pad = cell * PAD
    reach = support + pad
    scale = 1.0 / (support * support * support) if three else 1.0 / (support * support)
    ns = shifts.shape[0]
    span = np.int64(2.0 * reach / cell) + 3  # cells a span can cover along an axis
    most = span * (span if three else 1) * ns
    run_a0 = np.empty(most, dtype=np.uint64)
    run_a1 = np.empty(most, dtype=np.uint64)
    run_s = np.empty(most, dtype=np.int64)
    cap = np.int64(64)
    buf_a = np.empty(cap, dtype=np.uint64)
    buf_acc = np.empty(cap)
    buf_s = np.empty(cap, dtype=np.int64)
    key_r = np.empty(cap)
    key_id = np.empty(cap, dtype=np.int64)
    perm = np.empty(cap, dtype=np.int64)
    bucket = np.empty(cap, dtype=np.int64)
    first = np.empty(cap + 1, dtype=np.int64)
    size = out_j.shape[0]
    w = w0
    for k in range(k0, m):
        offsets[k] = w
        ai = rowpos[k]
        i = order[ai]
        x0 = p0[ai]
        x1 = p1[ai]
        x2 = p2[ai] if three else 0.0
        # 1. the runs of cells to scan, and their candidates
        nr = 0
        n_cand = np.int64(0)
        for s in range(ns):
            t0 = shifts[s, 0]
            t1 = shifts[s, 1]
            t2 = shifts[s, 2] if three else 0.0
            l1, h1 = _span(x1 - t1, reach, lo[1], cell, ncell[1], ext[0, 1], ext[1, 1])
            l2, h2 = 0, 0
            if three:
                l2, h2 = _span(x2 - t2, reach, lo[2], cell, ncell[2], ext[0, 2], ext[1, 2])
            for c2 in range(l2, h2 + 1):
                gz = (
                    _gap(x2 - t2, lo[2], cell, c2, ncell[2], ext[0, 2], ext[1, 2], pad)
                    if three
                    else 0.0
                )
                for c1 in range(l1, h1 + 1):
                    gy = _gap(x1 - t1, lo[1], cell, c1, ncell[1], ext[0, 1], ext[1, 1], pad)
                    base = (c2 * ncell[1] + c1) * ncell[0]
                    a0, a1 = _run(
                        x0 - t0,
                        gy * gy + gz * gz,
                        reach,
                        pad,
                        lo[0],
                        ext[0, 0],
                        ext[1, 0],
                        cell,
                        ncell[0],
                        start,
                        base,
                        three,
                    )
                    if a1 > a0:
                        run_a0[nr] = a0
                        run_a1[nr] = a1
                        run_s[nr] = s
                        nr += 1
                        n_cand += np.int64(a1 - a0)
        if n_cand + 1 > cap:  # every candidate may be written (one spare slot)
            cap = 2 * (n_cand + 1)
            buf_a = np.empty(cap, dtype=np.uint64)
            buf_acc = np.empty(cap)
            buf_s = np.empty(cap, dtype=np.int64)
            key_r = np.empty(cap)
            key_id = np.empty(cap, dtype=np.int64)
            perm = np.empty(cap, dtype=np.int64)
            bucket = np.empty(cap, dtype=np.int64)
            first = np.empty(cap + 1, dtype=np.int64)
        # 2. candidates with r^2 <= hi2 into the scratch (branch-free append)
        nh = np.uint64(0)
        hit_s = -1  # the shift of the hits so far; multi: hits through several shifts
        multi = False
        for r in range(nr):
            s = run_s[r]
            t0 = shifts[s, 0]
            t1 = shifts[s, 1]
            t2 = shifts[s, 2] if three else 0.0
            before = nh
            if three:
                for a in range(run_a0[r], run_a1[r]):
                    e0 = (p0[a] + t0) - x0
                    e1 = (p1[a] + t1) - x1
                    e2 = (p2[a] + t2) - x2
                    acc = e0 * e0 + e1 * e1 + e2 * e2
                    buf_acc[nh] = acc
                    buf_a[nh] = a
                    nh += np.uint64(acc <= hi2)
            else:
                for a in range(run_a0[r], run_a1[r]):
                    e0 = (p0[a] + t0) - x0
                    e1 = (p1[a] + t1) - x1
                    acc = e0 * e0 + e1 * e1
                    buf_acc[nh] = acc
                    buf_a[nh] = a
                    nh += np.uint64(acc <= hi2)
            if nh > before:
                for t in range(before, nh):
                    buf_s[t] = s
                if hit_s >= 0 and hit_s != s:
                    multi = True
                hit_s = s
        if not multi:
            # 3. the exact r <= support, without the particle itself; each hit's bucket
            # by r^D / support^D among nh (>= the hits) and the buckets' sizes
            nb = np.int64(nh)
            for b in range(nb + 1):
                first[b] = 0
            nk = 0
            for t in range(nh):  # branch-free: every hit written at nk, which moves on if kept
                rr = np.sqrt(buf_acc[t])
                v = rr * rr * scale
                if three:
                    v = v * rr
                b = min(np.int64(v * nb), nb - 1)  # r <= support: v <= 1 (to round-off)
                keep = np.int64(rr <= support) & np.int64(buf_a[t] != ai)
                bucket[nk] = b
                first[b + 1] += keep
                buf_a[nk] = buf_a[t]
                key_r[nk] = rr
                nk += keep
            if w + nk > size:
                return k  # the lists are full: the caller grows them
            if nk <= RANK_MAX:
                # 4. each hit's place in (r, Idp) order (distinct ids), written there
                for k2 in range(nk):
                    key_id[k2] = ids[buf_a[k2]]
                for k2 in range(nk):
                    rk = key_r[k2]
                    ik = key_id[k2]
                    place = 0
                    for t in range(nk):
                        rt = key_r[t]
                        place += np.int64(rt < rk) | (np.int64(rt == rk) & np.int64(key_id[t] < ik))
                    perm[k2] = place
            else:
                # 4. a counting sort by bucket (in r order: r^D is non-decreasing in r)
                for b in range(nb):
                    first[b + 1] += first[b]
                for k2 in range(nk):
                    b = bucket[k2]
                    perm[k2] = first[b]
                    first[b] += 1
            # 5. the row written, each hit at its place
            for k2 in range(nk):
                e = w + perm[k2]
                a = buf_a[k2]
                j = order[a]
                q0 = p0[a]
                q1 = p1[a]
                out_j[e] = j
                out_d[e] = key_r[k2]
                # -(q - p_i), or p_i - q (the sign of a zero differs); selected
                flip = i < j
                out_r[e, 0] = -(q0 - x0) if flip else x0 - q0
                out_r[e, col1] = -(q1 - x1) if flip else x1 - q1
                if three:
                    q2 = p2[a]
                    out_r[e, 2] = -(q2 - x2) if flip else x2 - q2
                else:
                    out_r[e, 1] = 0.0
            if nk > RANK_MAX:
                # 6. an insertion sort by (r, Idp) of the written row: a hit moves only
                # within its bucket (equal r share one), so O(nk); ties by Idp
                for t in range(w + 1, w + nk):
                    rk = out_d[t]
                    rw = out_d[t - 1]
                    if rw < rk:
                        continue  # in place already (most hits)
                    jk = out_j[t]
                    ik = ids_of[jk]
                    if rw == rk and ids_of[out_j[t - 1]] < ik:
                        continue
                    d0 = out_r[t, 0]
                    d1 = out_r[t, 1]
                    d2 = out_r[t, 2]
                    u = t - 1
                    while u >= w:
                        rw = out_d[u]
                        if rw < rk or (rw == rk and ids_of[out_j[u]] < ik):
                            break
                        out_d[u + 1] = rw
                        out_j[u + 1] = out_j[u]
                        out_r[u + 1, 0] = out_r[u, 0]
                        out_r[u + 1, 1] = out_r[u, 1]
                        out_r[u + 1, 2] = out_r[u, 2]
                        u -= 1
                    out_d[u + 1] = rk
                    out_j[u + 1] = jk
                    out_r[u + 1, 0] = d0
                    out_r[u + 1, 1] = d1
                    out_r[u + 1, 2] = d2
            w += nk
            continue
        # rows with hits through several period images (rare): 3. the exact r <= support,
        # without the particle itself
        nk = 0
        for t in range(nh):
            rr = np.sqrt(buf_acc[t])
            if rr > support or (buf_a[t] == ai and buf_s[t] == 0):
                continue
            buf_a[nk] = buf_a[t]
            buf_s[nk] = buf_s[t]
            key_r[nk] = rr
            key_id[nk] = ids[buf_a[t]]
            nk += 1
        if w + nk > size:
            return k  # the lists are full: the caller grows them
        # 4. order by (r, Idp), 5. write the row, each particle once (its first copy)
        _order_row(nk, key_r, key_id, perm, bucket, first, scale, three)
        e = w
        for t in range(nk):
            k2 = perm[t]
            a = buf_a[k2]
            s = buf_s[k2]
            j = order[a]
            again = False
            for u in range(w, e):
                if out_j[u] == j:
                    again = True
            if again:
                continue
            out_j[e] = j
            out_d[e] = key_r[k2]
            q0 = p0[a]
            q1 = p1[a]
            q2 = p2[a] if three else 0.0
            if s != 0:
                q0 = q0 + shifts[s, 0]
                q1 = q1 + shifts[s, 1]
                if three:
                    q2 = q2 + shifts[s, 2]
            # -(q - p_i), or p_i - q (the sign of a zero differs); selected
            flip = (s != 0) | (i < j)
            out_r[e, 0] = -(q0 - x0) if flip else x0 - q0
            out_r[e, col1] = -(q1 - x1) if flip else x1 - q1
            if three:
                out_r[e, 2] = -(q2 - x2) if flip else x2 - q2
            else:
                out_r[e, 1] = 0.0
            e += 1
        w = e
    offsets[m] = w
    return m


#: The dimension of a copy of :func:`_search_rows` (``True``: 3D), set in each copy's own
#: globals by :func:`_dim_copy`; this module's value is never compiled.
THREE = True


def _dim_copy(fn, three):
    """A compiled copy of ``fn`` named ``<name>_3d`` or ``_2d``, its global ``THREE`` ``three``.

    numba freezes globals as constants and prunes the branches on them, so each copy
    compiles one dimension's loops (a first run compiles only the one it uses), and its
    own name gives it its own on-disk cache entry (numba's cache index is keyed by the
    function's name and code, not by its globals).
    """
    env = dict(fn.__globals__, THREE=three)
    name = fn.__name__.lstrip("_") + ("_3d" if three else "_2d")
    copy = types.FunctionType(fn.__code__, env, name, fn.__defaults__, fn.__closure__)
    copy.__qualname__ = name
    copy.__doc__ = fn.__doc__
    return njit(cache=True, nogil=True)(copy)


#: :func:`_search_rows` compiled for 2D and for 3D (:func:`_dim_copy`).
search_rows_2d = _dim_copy(_search_rows, False)
search_rows_3d = _dim_copy(_search_rows, True)

#: :func:`_count_rows` compiled (the memory budget's exact count, :func:`count_neighbours`).
count_pairs = njit(cache=True, nogil=True)(_count_rows)
