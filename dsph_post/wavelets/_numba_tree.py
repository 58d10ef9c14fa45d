"""Compiled (numba) kd tree of the scattered Haar transform (:func:`lifting.build_tree`).

:func:`build_kd` builds the tree of :mod:`dsph_post.wavelets.lifting` as flat node arrays
numbered breadth first (depth by depth, left to right): the ``i``-th node that splits has
its children at ``2 i + 1`` and ``2 i + 2``, so the details come out in the transform's
order (root down, left to right) without any sort.

**Orders.** The caller passes each axis's ``argsort`` (numpy's, ties in any order);
:func:`_break_ties` sorts every run of equal coordinates by the next coordinates
(cyclically) and the index, which makes it the order of ``np.lexsort`` that the numpy
build used: that coordinate, then the others, then the index (a total order).

**Top-down**, one pass over the nodes of a depth: a node is a range of every axis order,
sorted along that axis; its widest axis is the largest ``last - first`` coordinate of the
range (the lowest axis on ties, as ``argmax``), its first ``ceil(m/2)`` particles along it
go left, and every other axis order is partitioned stably by that flag (branch-free, the
left count known in advance), so each child is again a sorted range of every order. These
loops index with unsigned integers: numba then drops its negative-index wrap-around
(what it saves: docs/performance.md).

**Bottom-up**, nodes in reverse order (children before parents): the weights ``W = W_a +
W_b``, the weighted centroids ``(W_a c_a + W_b c_b) / W`` a coordinate at a time and the
representatives (child ``a``'s when ``|p_a - c|^2 <= |p_b - c|^2``, the squares summed in
coordinate order): the floating-point expressions of the numpy build and of
:func:`lifting.build_tree_reference` in the same order, so every weight, centroid and
representative is bit-identical to theirs (``tests/test_wavelets_lifting.py`` compares int64 views).

Importing this module compiles nothing; :func:`build_kd` is compiled on first call and
cached on disk (``cache=True``).
"""

from __future__ import annotations

import numpy as np
from numba import njit

#: Runs of equal coordinates up to this long are sorted by insertion, longer ones by heapsort.
SMALL = 16


@njit(cache=True, nogil=True, inline="always")
def _less(pos, i, j, a, dim):
    """Particle ``i`` before ``j`` along axis ``a``: coordinate ``a``, the next ones, index."""
    for k in range(dim):
        c = a + k
        if c >= dim:
            c -= dim
        x = pos[i, c]
        y = pos[j, c]
        if x < y:
            return True
        if y < x:
            return False
    return i < j


@njit(cache=True, nogil=True)
def _sort_run(pos, order, lo, hi, a, dim):
    """Sort ``order[lo:hi]`` along axis ``a`` (insertion sort when short, else heapsort)."""
    if hi - lo <= SMALL:
        for i in range(lo + 1, hi):
            q = order[i]
            j = i
            while j > lo and _less(pos, q, order[j - 1], a, dim):
                order[j] = order[j - 1]
                j -= 1
            order[j] = q
        return
    m = hi - lo
    for top in range(m // 2 - 1, -1, -1):
        _sift(pos, order, lo, top, m, a, dim)
    for end in range(m - 1, 0, -1):
        q = order[lo]
        order[lo] = order[lo + end]
        order[lo + end] = q
        _sift(pos, order, lo, np.int64(0), end, a, dim)


@njit(cache=True, nogil=True)
def _sift(pos, order, lo, root, end, a, dim):
    while True:
        child = 2 * root + 1
        if child >= end:
            return
        if child + 1 < end and _less(pos, order[lo + child], order[lo + child + 1], a, dim):
            child += 1
        if not _less(pos, order[lo + root], order[lo + child], a, dim):
            return
        q = order[lo + root]
        order[lo + root] = order[lo + child]
        order[lo + child] = q
        root = child


@njit(cache=True, nogil=True)
def _break_ties(pos, order, a, dim):
    """Sort every run of equal coordinate ``a`` in ``order`` by the other keys."""
    n = order.size
    lo = np.int64(0)
    while lo < n:
        x = pos[order[lo], a]
        hi = lo + 1
        while hi < n and pos[order[hi], a] == x:
            hi += 1
        if hi - lo > 1:
            _sort_run(pos, order, lo, hi, a, dim)
        lo = hi


@njit(cache=True, nogil=True)
def _split(pos, orders):
    """Top-down: the nodes of every depth (see the module docstring).

    Returns ``depth_off``, the nodes' ``start`` in the orders, the first child ``kid`` of a
    splitting node (-1 for a leaf) and the particles in leaf order.
    """
    n, dim = pos.shape
    n_nodes = 2 * n - 1
    for a in range(dim):
        _break_ties(pos, orders[a], a, dim)
    out = np.empty_like(orders)
    right = np.zeros(n, np.uint8)  # 1: the particle goes to the right child
    start = np.empty(n_nodes, np.int64)
    size = np.empty(n_nodes, np.int64)
    kid = np.empty(n_nodes, np.int64)  # the first child of a splitting node
    for j in range(n_nodes):  # a loop: np.full here doubled the compile time (as a slice copy)
        kid[j] = -1
    depth_off = np.zeros(66, np.int64)
    start[0] = 0
    size[0] = n
    depth_off[1] = 1
    t = 0
    nxt = 1
    while True:
        for j in range(depth_off[t], depth_off[t + 1]):
            m = size[j]
            s = start[j]
            if m < 2:
                for a in range(dim):
                    out[a, s] = orders[a, s]
                continue
            e = s + m - 1
            axis = 0
            best = pos[orders[0, e], 0] - pos[orders[0, s], 0]
            for a in range(1, dim):
                ext = pos[orders[a, e], a] - pos[orders[a, s], a]
                if ext > best:
                    best = ext
                    axis = a
            n_left = (m + 1) // 2
            kid[j] = nxt
            start[nxt] = s
            size[nxt] = n_left
            start[nxt + 1] = s + n_left
            size[nxt + 1] = m - n_left
            nxt += 2
            if m == 2:  # two leaves (half the nodes of the last split): no partition
                for a in range(dim):
                    out[a, s] = orders[axis, s]
                    out[a, e] = orders[axis, e]
                continue
            split = orders[axis]
            for i in range(np.uint64(s), np.uint64(s + n_left)):
                right[np.uint64(split[i])] = 0
            for i in range(np.uint64(s + n_left), np.uint64(s + m)):
                right[np.uint64(split[i])] = 1
            for a in range(dim):
                src = orders[a]
                dst = out[a]
                if a == axis:  # already split there
                    for i in range(np.uint64(s), np.uint64(s + m)):
                        dst[i] = src[i]
                    continue
                # a stable partition, branch-free: n_left particles go left
                left_at = np.uint64(s)
                right_at = np.uint64(s + n_left)
                for i in range(np.uint64(s), np.uint64(s + m)):
                    q = src[i]
                    r = np.uint64(right[np.uint64(q)])
                    dst[left_at + r * (right_at - left_at)] = q
                    left_at += np.uint64(1) - r
                    right_at += r
        if nxt == depth_off[t + 1]:
            break
        orders, out = out, orders
        t += 1
        depth_off[t + 1] = nxt
    leaf_order = np.empty(n, np.int64)
    for i in range(n):
        leaf_order[i] = orders[0, i]
    return depth_off[: t + 2].copy(), start, kid, leaf_order


@njit(cache=True, nogil=True)
def _merge(pos, weights, start, kid, leaf_order):
    """Bottom-up: weights, centroids and representatives (see the module docstring)."""
    n, dim = pos.shape
    n_nodes = 2 * n - 1
    leaf = np.empty(n_nodes, np.bool_)
    leaf_particle = np.empty(n_nodes, np.int64)
    w = np.empty(n_nodes)
    c = np.empty((n_nodes, dim))  # centroids
    rep = np.empty(n_nodes, np.int64)
    rep_pos = np.empty((n_nodes, dim))  # the representative's position (read in order)
    w_a = np.empty(n - 1)
    w_b = np.empty(n - 1)
    detail_particle = np.empty(n - 1, np.int64)
    for j in range(n_nodes - 1, -1, -1):
        ka = kid[j]
        if ka < 0:
            q = leaf_order[start[j]]
            leaf[j] = True
            leaf_particle[j] = q
            w[j] = weights[q]
            for k in range(dim):
                c[j, k] = pos[q, k]
                rep_pos[j, k] = pos[q, k]
            rep[j] = q
            continue
        kb = ka + 1
        wa = w[ka]
        wb = w[kb]
        wi = wa + wb
        da = 0.0
        db = 0.0
        for k in range(dim):
            ck = (wa * c[ka, k] + wb * c[kb, k]) / wi
            c[j, k] = ck
            ea = rep_pos[ka, k] - ck
            eb = rep_pos[kb, k] - ck
            da += ea * ea
            db += eb * eb
        i = (ka - 1) // 2
        leaf[j] = False
        leaf_particle[j] = -1
        w[j] = wi
        w_a[i] = wa
        w_b[i] = wb
        keep = ka if da <= db else kb
        rep[j] = rep[keep]
        detail_particle[i] = rep[ka + kb - keep]
        for k in range(dim):
            rep_pos[j, k] = rep_pos[keep, k]
    return leaf, leaf_particle, w, w_a, w_b, detail_particle, rep[0]


@njit(cache=True, nogil=True)
def build_kd(pos, weights, orders):
    """The tree of :func:`lifting.build_tree` as flat breadth-first node arrays.

    Parameters
    ----------
    pos : ndarray of float64, shape (n, dim), C-contiguous
    weights : ndarray of float64, shape (n,)
    orders : ndarray of int32 or int64, shape (dim, n)
        Row ``a``: the particles sorted by coordinate ``a`` (ties in any order); used as
        scratch (overwritten).

    Returns
    -------
    depth_off : int64 (depths + 1,)
        Nodes of depth ``t`` are ``depth_off[t] .. depth_off[t+1] - 1``.
    int_off : int64 (depths + 1,)
        Splitting nodes of depth ``t`` are details ``int_off[t] .. int_off[t+1] - 1``.
    leaf : bool (2n - 1,)
        One-particle nodes.
    leaf_particle : int64 (2n - 1,)
        A leaf's particle (-1 for the other nodes).
    w : float64 (2n - 1,)
        Node weights.
    w_a, w_b : float64 (n - 1,)
        The children's weights of every splitting node (detail order).
    detail_particle : int64 (n - 1,)
        The representative of the child that does not represent the merged node.
    root_rep : int
        The root's representative (holds the scaling coefficient).
    """
    n = pos.shape[0]
    depth_off, start, kid, leaf_order = _split(pos, orders)
    n_depth = depth_off.size - 1
    # nodes of depths 1 .. t are the children of the splitting nodes of depths 0 .. t-1
    int_off = np.empty(n_depth + 1, np.int64)
    for t in range(n_depth):
        int_off[t] = (depth_off[t + 1] - 1) // 2
    int_off[n_depth] = n - 1

    leaf, leaf_particle, w, w_a, w_b, detail_particle, root_rep = _merge(
        pos, weights, start, kid, leaf_order
    )
    return depth_off, int_off, leaf, leaf_particle, w, w_a, w_b, detail_particle, root_rep
