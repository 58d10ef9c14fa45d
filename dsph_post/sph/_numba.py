"""Compiled (numba) kernels of the neighbour search: a cell-linked list, as DualSPHysics uses.

The particles are binned into cells of side at least the support radius and sorted by cell;
every centre scans the 3 (2D: 3 x 3 = 9, 3D: 27) cells around it, which are 3 (2D) or 9
(3D) contiguous runs of the sorted arrays. Period images are searched by scanning around
``pos_i - shift`` for every shift. The exact test ``r_ij <= support`` and the distance
``sqrt(sum_k (q_k - p_k)^2)`` (components summed in coordinate order, no fastmath) are the
same floating-point expressions as in :func:`dsph_post.sph.neighbours.find_neighbours_kdtree`,
so the lists agree bit for bit. Two passes: the first counts (O(N) memory, the memory
budget is checked between them), the second fills and sorts each row by ``(r_ij, Idp_j)``.

Importing this module compiles nothing; the functions are compiled on first call and
cached on disk (``cache=True``), so later processes load them.
"""

from __future__ import annotations

import numpy as np
from numba import njit

#: The cell side is the support times ``1 + CELL_MARGIN``: a pair at r <= support is then
#: always in adjacent cells, whatever the rounding of ``(x - lo) / cell``.
CELL_MARGIN = 1e-6


def cell_grid(p: np.ndarray, support: float, lo: np.ndarray, hi: np.ndarray):
    """Cell side and cells per axis (3 axes; the unused third is 1 cell in 2D).

    The side is grown above ``support`` when the box would hold more than ``8 N + 64``
    cells (a tiny h in a big domain): larger cells cost time, never correctness.
    """
    d = p.shape[1]
    n = max(p.shape[0], 1)
    ext = np.maximum(hi - lo, 0.0)
    cell = support * (1 + CELL_MARGIN)
    while True:
        nc = np.floor(ext / cell).astype(np.int64) + 1
        if float(np.prod(nc.astype(np.float64))) <= 8 * n + 64:
            break
        cell *= 1.5
    ncell = np.ones(3, dtype=np.int64)
    ncell[:d] = nc
    return cell, ncell


@njit(cache=True)
def _cell_sort(p, lo, cell, ncell):
    """Particle order sorted by linear cell id, the start of every cell, and the cell ids."""
    n, d = p.shape
    cid = np.empty(n, dtype=np.int64)
    for a in range(n):
        lin = 0
        mult = 1
        for k in range(d):
            c = int(np.floor((p[a, k] - lo[k]) / cell))
            c = min(max(c, 0), ncell[k] - 1)
            lin += c * mult
            mult *= ncell[k]
        cid[a] = lin
    order = np.argsort(cid, kind="mergesort")
    total = ncell[0] * ncell[1] * ncell[2]
    start = np.zeros(total + 1, dtype=np.int64)
    for a in range(n):
        start[cid[a] + 1] += 1
    for c in range(total):
        start[c + 1] += start[c]
    return order, start, cid


@njit(cache=True)
def _range(x, lo, cell, nc):
    """First and last cell index (clipped to the grid) within one cell of coordinate ``x``."""
    v = (x - lo) / cell
    if v < -2.0 or v > nc + 1.0:
        return 1, 0
    c = int(np.floor(v))
    return max(c - 1, 0), min(c + 1, nc - 1)


@njit(cache=True)
def _scan(
    i, p, ps, order, start, lo, cell, ncell, shifts, support, write, pos0, out_j, out_d, out_r
):
    """Neighbours of particle ``i`` (all shifts); counts them, and writes them from ``pos0``.

    Shift 0 is no shift. The image of ``j`` is ``p_j + s`` (added in float64, as the kd-tree
    backend adds it), the distance uses ``q - p_i`` and the displacement ``r_ij`` is
    ``-(q - p_i)`` when ``i`` comes first in the kd-tree backend's point order (an image
    always comes after the originals) and ``p_i - q`` otherwise: the same bits, zeros'
    signs included.
    """
    d = p.shape[1]
    n_shift = shifts.shape[0]
    count = 0
    # a cheap pre-test on r^2; the decision is the exact sqrt(acc) <= support below
    support2 = support * support * (1.0 + 1e-9)
    for s in range(n_shift):
        l0, h0 = _range(p[i, 0] - shifts[s, 0], lo[0], cell, ncell[0])
        l1, h1 = _range(p[i, 1] - shifts[s, 1], lo[1], cell, ncell[1])
        l2, h2 = 0, 0
        if d == 3:
            l2, h2 = _range(p[i, 2] - shifts[s, 2], lo[2], cell, ncell[2])
        if l0 > h0 or l1 > h1 or l2 > h2:
            continue
        x0 = p[i, 0]
        x1 = p[i, 1]
        x2 = p[i, 2] if d == 3 else 0.0
        t0 = shifts[s, 0]
        t1 = shifts[s, 1]
        t2 = shifts[s, 2] if d == 3 else 0.0
        moved = s != 0
        for c2 in range(l2, h2 + 1):
            for c1 in range(l1, h1 + 1):
                base = (c2 * ncell[1] + c1) * ncell[0]
                for a in range(start[base + l0], start[base + h0 + 1]):
                    # q = p_j (+ s): the image's coordinates, added as the kd-tree adds them
                    q0 = ps[a, 0] + t0 if moved else ps[a, 0]
                    q1 = ps[a, 1] + t1 if moved else ps[a, 1]
                    e0 = q0 - x0
                    e1 = q1 - x1
                    acc = e0 * e0 + e1 * e1
                    q2 = 0.0
                    if d == 3:
                        q2 = ps[a, 2] + t2 if moved else ps[a, 2]
                        e2 = q2 - x2
                        acc = acc + e2 * e2
                    if acc > support2:
                        continue
                    r = np.sqrt(acc)
                    if r > support:
                        continue
                    j = order[a]
                    if j == i:
                        continue
                    if write:
                        e = pos0 + count
                        out_j[e] = j
                        out_d[e] = r
                        if moved or i < j:
                            out_r[e, 0] = -e0
                            out_r[e, 1] = -e1
                            if d == 3:
                                out_r[e, 2] = -(q2 - x2)
                        else:
                            out_r[e, 0] = x0 - q0
                            out_r[e, 1] = x1 - q1
                            if d == 3:
                                out_r[e, 2] = x2 - q2
                    count += 1
    return count


@njit(cache=True)
def count_pairs(p, ps, order, start, lo, cell, ncell, shifts, support, centres, visit):
    """Number of (j, image) entries within ``support`` of each centre (before any dedupe).

    The centres are visited in the order ``visit`` (by cell: neighbouring centres read the
    same cells, which stay in cache); the counts are by centre row.
    """
    m = centres.shape[0]
    counts = np.zeros(m, dtype=np.int64)
    dummy_i = np.zeros(0, dtype=np.int64)
    dummy_f = np.zeros(0)
    dummy_r = np.zeros((0, p.shape[1]))
    for t in range(m):
        c = visit[t]
        counts[c] = _scan(
            centres[c], p, ps, order, start, lo, cell, ncell, shifts, support,
            False, 0, dummy_i, dummy_f, dummy_r,
        )  # fmt: skip
    return counts


@njit(cache=True)
def _before(d_a, id_a, d_b, id_b):
    """Whether entry a comes before entry b in the ``(r, Idp)`` order."""
    return d_a < d_b or (d_a == d_b and id_a < id_b)


@njit(cache=True)
def _sort_row(a0, a1, idp, out_j, out_d, out_r):
    """Sort the slot ``a0:a1`` by ``(r, Idp)`` in place (insertion sort; argsort if long)."""
    d = out_r.shape[1]
    length = a1 - a0
    if length <= 64:
        for t in range(a0 + 1, a1):
            jt, dt = out_j[t], out_d[t]
            r0 = out_r[t, 0]
            r1 = out_r[t, 1]
            r2 = out_r[t, 2] if d == 3 else 0.0
            u = t - 1
            while u >= a0 and _before(dt, idp[jt], out_d[u], idp[out_j[u]]):
                out_j[u + 1] = out_j[u]
                out_d[u + 1] = out_d[u]
                for k in range(d):
                    out_r[u + 1, k] = out_r[u, k]
                u -= 1
            out_j[u + 1], out_d[u + 1] = jt, dt
            out_r[u + 1, 0] = r0
            out_r[u + 1, 1] = r1
            if d == 3:
                out_r[u + 1, 2] = r2
        return
    row_j = out_j[a0:a1].copy()
    row_d = out_d[a0:a1].copy()
    row_r = out_r[a0:a1].copy()
    by_id = np.argsort(idp[row_j], kind="mergesort")
    by_r = by_id[np.argsort(row_d[by_id], kind="mergesort")]
    for t in range(length):
        src = by_r[t]
        out_j[a0 + t] = row_j[src]
        out_d[a0 + t] = row_d[src]
        for k in range(d):
            out_r[a0 + t, k] = row_r[src, k]


@njit(cache=True)
def fill_pairs(p, ps, order, start, lo, cell, ncell, shifts, support, centres, visit, idp, offsets):
    """Fill the rows, sort them by ``(r, Idp)``, drop repeated particles (keep the first).

    A particle reached through several period images appears once, with its smallest
    distance (the first copy in the sorted row). Returns the raw-size arrays and the kept
    count of every row; a row's kept entries are the first ``kept[c]`` of its raw slot
    ``offsets[c]:offsets[c + 1]``.
    """
    m = centres.shape[0]
    nnz = offsets[m]
    d = p.shape[1]
    out_j = np.empty(nnz, dtype=np.int64)
    out_d = np.empty(nnz)
    out_r = np.empty((nnz, d))
    kept = np.zeros(m, dtype=np.int64)
    dedupe = shifts.shape[0] > 1
    for v in range(m):
        c = visit[v]
        a0 = offsets[c]
        a1 = offsets[c + 1]
        _scan(
            centres[c], p, ps, order, start, lo, cell, ncell, shifts, support,
            True, a0, out_j, out_d, out_r,
        )  # fmt: skip
        _sort_row(a0, a1, idp, out_j, out_d, out_r)
        n_keep = a1 - a0
        if dedupe and n_keep > 1:
            n_keep = 0
            for t in range(a0, a1):
                seen = False
                for u in range(a0, a0 + n_keep):
                    if out_j[u] == out_j[t]:
                        seen = True
                        break
                if not seen:
                    e = a0 + n_keep
                    out_j[e] = out_j[t]
                    out_d[e] = out_d[t]
                    for k in range(d):
                        out_r[e, k] = out_r[t, k]
                    n_keep += 1
        kept[c] = n_keep
    return out_j, out_d, out_r, kept
