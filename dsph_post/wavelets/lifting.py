"""Scattered second-generation wavelets: unbalanced Haar lifting on a kd tree (METHOD.md 5).

The transform of the ``coherent`` stage's default ``scattered`` option works on the
irregular particle positions themselves, so every fluid particle is classified.

**Tree.** Recursive spatial splits, kd-tree style: a node (a set of particles) splits at
the median along its widest axis (largest coordinate extent; the lowest axis on ties) into
a left child of ``ceil(m/2)`` and a right child of ``floor(m/2)`` particles, until every
leaf holds one particle. Particles are ordered along an axis by their coordinate on that
axis, then by the other coordinates (cyclically), so the tree depends only on the positions,
not on the order of the input (particles at identical positions are ordered by index).
Node sizes on one level differ by at most one, so the tree has ``ceil(log2 n)`` levels.

**Transform** (unbalanced Haar lifting; Sweldens 1996, Girardi and Sweldens 1997). A leaf
``i`` has weight ``W = V_i`` and mean ``m = f_i``; merging the children ``a`` and ``b`` of a
node gives

    W = W_a + W_b,   m = (W_a m_a + W_b m_b) / W,   d = sqrt(W_a W_b / W) (m_a - m_b),

and the root gives the one scaling coefficient ``s = sqrt(W) m``. The wavelets are
orthonormal in the weighted inner product ``<f, g> = sum_i V_i f_i g_i``: Parseval reads
``sum_i V_i f_i^2 = s^2 + sum d^2`` (since ``W_a m_a^2 + W_b m_b^2 = W m^2 + d^2``), and the
inverse is ``m_a = m + d sqrt(W_b / (W_a W))``, ``m_b = m - d sqrt(W_a / (W_b W))``. A noise
that is white in the weighted sense (variance ``sigma^2 / V_i``) gives every coefficient the
variance ``sigma^2``; i.i.d. noise of variance ``sigma^2`` on particles of equal volume
``V`` gives ``sigma^2 V``.

**One coefficient per particle.** Every node has a *representative* particle: a leaf's is
its particle; a merged node's is whichever of its children's representatives lies nearer
the node's weighted centroid (child ``a``'s on ties). The detail of the merge goes to the
other child's representative, and the scaling coefficient to the root's. This is a
bijection: each particle but the root's representative carries exactly one detail, located
inside the node it describes (near the centre of one of its halves).

**Scale.** The detail of a node at tree depth ``t`` (root 0) has ``level = t + 1``
(coarsest 1, finest ``ceil(log2 n)``; the scaling coefficient has level 0) and ``scale =
W^(1/dim)``, the node's volume as a length [m].

:func:`build_tree` is compiled (:mod:`dsph_post.wavelets._numba_tree`: one numpy
``argsort`` per axis, then ``O(n)`` per depth); :func:`forward` and :func:`inverse` are
vectorised level by level (``O(log n)`` numpy passes of ``O(n)`` each);
:func:`build_tree_reference`, :func:`forward_reference` and :func:`inverse_reference` are
the plain recursive versions, for the tests, which give the same tree and coefficients bit
for bit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError

__all__ = [
    "HaarTree",
    "build_tree",
    "forward",
    "inverse",
    "build_tree_reference",
    "forward_reference",
    "inverse_reference",
    "per_particle",
    "BACKENDS",
]


@dataclass
class _Level:
    """Nodes of one tree depth, left to right.

    ``leaf`` marks the one-particle nodes; the internal ones (in order) have their children
    at positions ``2 r`` and ``2 r + 1`` of the next level.
    """

    leaf: np.ndarray  # (m,) bool
    leaf_particle: np.ndarray  # (n_leaf,) particle of each leaf node
    w: np.ndarray  # (m,) node weight
    w_a: np.ndarray  # (n_int,) weights of the children of the internal nodes
    w_b: np.ndarray


@dataclass
class HaarTree:
    """The kd tree of a scattered unbalanced Haar transform and its coefficient layout.

    Details are stored level by level from the root down, left to right within a level
    (the order of :attr:`detail_particle`).

    Attributes
    ----------
    n, dim : int
        Number of particles and of spatial dimensions.
    levels : list
        Internal per-depth node tables (used by :func:`forward` and :func:`inverse`).
    detail_particle : ndarray of int64, shape (n - 1,)
        The particle each detail coefficient is assigned to.
    detail_level : ndarray of int64, shape (n - 1,)
        Tree depth of the merge plus one (1 = the root merge, the coarsest).
    detail_scale : ndarray of float64, shape (n - 1,)
        ``W^(1/dim)`` of the merged node [m].
    scaling_particle : int
        The particle the scaling coefficient is assigned to (the root's representative).
    total_weight : float
        ``sum V_i``.
    """

    n: int
    dim: int
    levels: list
    detail_particle: np.ndarray
    detail_level: np.ndarray
    detail_scale: np.ndarray
    scaling_particle: int
    total_weight: float


def _check(pos: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    pos = np.asarray(pos, dtype=np.float64)
    weights = np.asarray(weights, dtype=np.float64)
    if pos.ndim != 2 or pos.shape[1] not in (1, 2, 3):
        raise InputError(None, f"positions must be an (n, dim) array, dim 1-3, got {pos.shape}")
    n = pos.shape[0]
    if n < 1:
        raise InputError(None, "the scattered wavelet transform needs at least one particle")
    if weights.shape != (n,):
        raise InputError(None, f"weights must have shape ({n},), got {weights.shape}")
    if not np.all(np.isfinite(pos)):
        raise InputError(None, "particle positions hold NaN or infinite values")
    if not np.all(np.isfinite(weights)) or np.any(weights <= 0):
        raise InputError(None, "particle volumes (weights) must be finite and positive")
    return pos, weights


def build_tree(pos: np.ndarray, weights: np.ndarray) -> HaarTree:
    """Build the kd tree and the coefficient layout of the scattered transform (compiled).

    Parameters
    ----------
    pos : ndarray, shape (n, dim)
        Particle positions (2D: x, z; 3D: x, y, z).
    weights : ndarray, shape (n,)
        Particle volumes ``V_i > 0`` (the weights of the inner product).

    Returns
    -------
    HaarTree

    Raises
    ------
    InputError
        Malformed, non-finite or non-positive input.

    Notes
    -----
    :func:`dsph_post.wavelets._numba_tree.build_kd`, compiled: numpy's ``argsort`` per
    axis (its ties ordered by the other coordinates and the index), then top-down one pass
    per depth that splits every node along its widest axis and partitions the other axis
    orders stably (``O(n)`` per depth, no sort), and bottom-up one pass over the nodes for
    the weights, centroids and representatives, with the arithmetic of
    :func:`build_tree_reference`, whose tree it is bit for bit. Here the flat node arrays
    are cut into the per-depth tables of :class:`HaarTree`. It replaced a numpy build (one
    lexsort per axis, then numpy passes per depth); the two timed: docs/performance.md.
    """
    from ..sph._compiled import call
    from ._numba_tree import build_kd

    pos, weights = _check(pos, weights)
    n, dim = pos.shape
    pos = np.ascontiguousarray(pos)
    # int32 orders when they fit: faster per-depth passes than int64; a stable sort (ties
    # in any order will do: build_kd orders them): the particles come in Idp order, which
    # holds long runs along each axis (docs/performance.md)
    index = np.int32 if n < 2**31 else np.int64
    orders = np.stack([np.argsort(pos[:, a], kind="stable").astype(index) for a in range(dim)])
    depth_off, int_off, leaf, leaf_particle, w, w_a, w_b, det_particle, root_rep = call(
        build_kd, pos, np.ascontiguousarray(weights), orders
    )
    levels = []
    det_level = np.empty(n - 1, dtype=np.int64)
    for t in range(depth_off.size - 1):
        nodes = slice(depth_off[t], depth_off[t + 1])
        merges = slice(int_off[t], int_off[t + 1])
        leaf_t = leaf[nodes]
        levels.append(
            _Level(
                leaf=leaf_t,
                leaf_particle=leaf_particle[nodes][leaf_t],
                w=w[nodes],
                w_a=w_a[merges],
                w_b=w_b[merges],
            )
        )
        det_level[merges] = t + 1
    return HaarTree(
        n=n,
        dim=dim,
        levels=levels,
        detail_particle=det_particle,
        detail_level=det_level,
        detail_scale=np.power(w[~leaf], 1.0 / dim),
        scaling_particle=int(root_rep),
        total_weight=float(w[0]),
    )


def _values(tree_n: int, values: np.ndarray) -> tuple[np.ndarray, bool]:
    values = np.asarray(values, dtype=np.float64)
    vector = values.ndim == 2
    if values.ndim not in (1, 2) or values.shape[0] != tree_n:
        raise InputError(None, f"values must have shape ({tree_n},) or ({tree_n}, k)")
    if not np.all(np.isfinite(values)):
        raise InputError(None, "values hold NaN or infinite values")
    return (values if vector else values[:, None]), vector


def forward(tree: HaarTree, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Forward scattered Haar transform (vectorised, one pass per tree depth).

    Parameters
    ----------
    tree : HaarTree
        From :func:`build_tree`.
    values : ndarray, shape (n,) or (n, k)
        Per-particle values (``k`` components, e.g. the three vorticity components in 3D).

    Returns
    -------
    scaling : ndarray, shape () or (k,)
        The coarsest scaling coefficient ``sqrt(sum V) * (weighted mean)``.
    details : ndarray, shape (n - 1,) or (n - 1, k)
        Detail coefficients in the order of ``tree.detail_particle``.
    """
    f, vector = _values(tree.n, values)
    k = f.shape[1]
    mean_next = None
    per_depth = [None] * len(tree.levels)
    for t in range(len(tree.levels) - 1, -1, -1):
        lev = tree.levels[t]
        mean = np.empty((lev.leaf.size, k))
        mean[lev.leaf] = f[lev.leaf_particle]
        if lev.w_a.size:
            ma, mb = mean_next[0::2], mean_next[1::2]
            wa, wb = lev.w_a[:, None], lev.w_b[:, None]
            mean[~lev.leaf] = (wa * ma + wb * mb) / (wa + wb)
            per_depth[t] = np.sqrt(wa * wb / (wa + wb)) * (ma - mb)
        else:
            per_depth[t] = np.zeros((0, k))
        mean_next = mean
    scaling = np.sqrt(tree.total_weight) * mean_next[0]
    details = np.concatenate(per_depth, axis=0)
    return (scaling, details) if vector else (scaling[0], details[:, 0])


def inverse(tree: HaarTree, scaling: np.ndarray, details: np.ndarray) -> np.ndarray:
    """Inverse of :func:`forward` (vectorised, one pass per tree depth).

    Parameters
    ----------
    tree : HaarTree
        From :func:`build_tree`.
    scaling : float or ndarray, shape (k,)
        The scaling coefficient.
    details : ndarray, shape (n - 1,) or (n - 1, k)
        Detail coefficients in the order of ``tree.detail_particle``.

    Returns
    -------
    ndarray, shape (n,) or (n, k)
        The reconstructed per-particle values.
    """
    details = np.asarray(details, dtype=np.float64)
    vector = details.ndim == 2
    d = details if vector else details[:, None]
    if d.shape[0] != tree.n - 1:
        raise InputError(None, f"expected {tree.n - 1} detail coefficients, got {d.shape[0]}")
    k = d.shape[1]
    s = np.broadcast_to(np.asarray(scaling, dtype=np.float64), (k,))
    out = np.empty((tree.n, k))
    mean = (s / np.sqrt(tree.total_weight))[None, :]
    off = 0
    for lev in tree.levels:
        out[lev.leaf_particle] = mean[lev.leaf]
        n_int = lev.w_a.size
        if n_int == 0:
            break
        dd = d[off : off + n_int]
        off += n_int
        m = mean[~lev.leaf]
        wa, wb = lev.w_a[:, None], lev.w_b[:, None]
        w = wa + wb
        child = np.empty((2 * n_int, k))
        child[0::2] = m + dd * np.sqrt(wb / (wa * w))
        child[1::2] = m - dd * np.sqrt(wa / (wb * w))
        mean = child
    return out if vector else out[:, 0]


def per_particle(tree: HaarTree, scaling: np.ndarray, details: np.ndarray) -> np.ndarray:
    """Scatter the coefficients onto their particles: one coefficient per particle.

    Returns an array shaped like the values: particle ``tree.detail_particle[j]`` holds
    ``details[j]`` and ``tree.scaling_particle`` holds the scaling coefficient.
    """
    details = np.asarray(details, dtype=np.float64)
    out = np.empty((tree.n,) + details.shape[1:])
    out[tree.detail_particle] = details
    out[tree.scaling_particle] = scaling
    return out


# --------------------------------------------------------------------------------------
# reference: the obvious recursive versions
# --------------------------------------------------------------------------------------


@dataclass
class _Node:
    particles: list
    depth: int
    weight: float
    centroid: np.ndarray
    rep: int
    a: _Node | None = None
    b: _Node | None = None


def _key(pos: np.ndarray, i: int, axis: int) -> tuple:
    dim = pos.shape[1]
    return tuple(float(pos[i, (axis + k) % dim]) for k in range(dim)) + (i,)


def _build_node(pos, weights, particles, depth):
    if len(particles) == 1:
        i = particles[0]
        return _Node(particles, depth, float(weights[i]), pos[i].copy(), i)
    sub = pos[particles]
    axis = int(np.argmax(sub.max(axis=0) - sub.min(axis=0)))
    ordered = sorted(particles, key=lambda i: _key(pos, i, axis))
    half = (len(ordered) + 1) // 2
    a = _build_node(pos, weights, ordered[:half], depth + 1)
    b = _build_node(pos, weights, ordered[half:], depth + 1)
    w = a.weight + b.weight
    c = (a.weight * a.centroid + b.weight * b.centroid) / w
    rep = a.rep if np.sum((pos[a.rep] - c) ** 2) <= np.sum((pos[b.rep] - c) ** 2) else b.rep
    return _Node(particles, depth, w, c, rep, a, b)


def build_tree_reference(pos: np.ndarray, weights: np.ndarray) -> _Node:
    """Build the same kd tree as :func:`build_tree`, recursively (reference)."""
    pos, weights = _check(pos, weights)
    return _build_node(pos, weights, list(range(pos.shape[0])), 0)


def forward_reference(root: _Node, values: np.ndarray) -> dict:
    """Forward transform by recursion (reference).

    Returns a dict ``particle -> (coefficient, level)``: each detail keyed by the particle
    it is assigned to (the representative of the child that did not represent the merged
    node), level = depth + 1; the scaling coefficient under the root's representative with
    level 0.
    """
    values = np.asarray(values, dtype=np.float64)
    out = {}

    def mean_of(node):
        if node.a is None:
            return values[node.rep]
        ma, mb = mean_of(node.a), mean_of(node.b)
        wa, wb = node.a.weight, node.b.weight
        d = np.sqrt(wa * wb / (wa + wb)) * (ma - mb)
        loser = node.b.rep if node.rep == node.a.rep else node.a.rep
        out[loser] = (d, node.depth + 1)
        return (wa * ma + wb * mb) / (wa + wb)

    out[root.rep] = (np.sqrt(root.weight) * mean_of(root), 0)
    return out


def inverse_reference(root: _Node, coeffs: dict, n: int, shape: tuple = ()) -> np.ndarray:
    """Inverse transform by recursion from the per-particle coefficient dict (reference)."""
    out = np.empty((n,) + tuple(shape))

    def down(node, mean):
        if node.a is None:
            out[node.rep] = mean
            return
        wa, wb = node.a.weight, node.b.weight
        w = wa + wb
        loser = node.b.rep if node.rep == node.a.rep else node.a.rep
        d = coeffs[loser][0]
        down(node.a, mean + d * np.sqrt(wb / (wa * w)))
        down(node.b, mean - d * np.sqrt(wa / (wb * w)))

    down(root, coeffs[root.rep][0] / np.sqrt(root.weight))
    return out


#: Backends by name: the compiled tree and vectorised transform, and the recursive reference.
BACKENDS = {
    "fast": (build_tree, forward, inverse),
    "reference": (build_tree_reference, forward_reference, inverse_reference),
}
