"""Stage ``neighbours`` (METHOD.md section 1): every particle within the kernel support.

For each centre particle i (normally the fluid ones) the neighbours are every particle
j != i with ``r_ij <= support`` (``support = 2 h`` for every kernel), ordered by
``(r_ij, Idp_j)``; neighbour 1 is the closest. They are stored in CSR form
(:class:`Neighbours`), so a neighbourhood is never truncated, however full it is.

Periodic domains
----------------
A period vector ``P`` (DualSPHysics ``PeriXinc`` ...) makes particle ``j`` also present at
``pos_j + c P`` for ``c`` in {-1, 1} (and every combination of several period vectors).
:func:`find_neighbours` adds such *image particles* only where they can matter: an image is
kept when it lies inside the particles' bounding box grown by ``support`` (so only the
particles within ``support`` of a boundary, measured in the box's coordinates, get images).
A neighbour reached through an image is mapped back to the original particle's index and
gets the image distance and the image displacement; when a particle is reached more than
once (directly and through an image, possible only when a period is shorter than
``2 support``), the smallest distance counts (the minimum-image convention) and the
particle appears once.

Pair displacements
------------------
Each entry also stores ``r_ij = pos_i - pos_j`` (:attr:`Neighbours.displacements`), with
``pos_j`` the position of the image through which j was reached, so that
``|r_ij| == r_ij`` (the stored distance) to round-off and the SPH operators of
:mod:`dsph_post.sph.operators` never see a 3 m "displacement" across a 3.02 m period.

2D runs (``dim=2``) use x and z only; y is constant in DualSPHysics 2D output.

Round-off
---------
Every search works on the positions relative to their local origin (the per-axis minimum,
:func:`~dsph_post.frame.local_origin`), in float64: a rigid translation that is exact in
float64 leaves the lists unchanged bit for bit, period images included. Positions rounded
to float32 far from the origin have lost the precision that decides ``r_ij <= 2h`` for
pairs near ``2h``; :func:`support_roundoff_note` names them (docs/performance.md).
"""

from __future__ import annotations

import itertools
import os
import threading
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..errors import SettingsError
from ..frame import relative_positions

__all__ = [
    "Neighbours",
    "find_neighbours",
    "find_neighbours_kdtree",
    "find_neighbours_numba",
    "reference_neighbours",
    "check_budget",
    "estimate_entries",
    "count_neighbours",
    "BudgetError",
    "BACKENDS",
    "float32_roundoff",
    "pairs_near_support",
    "support_roundoff_note",
]

#: Relative margin of the kd-tree query radius; the exact test ``r_ij <= support`` is
#: then made with :func:`pair_distance`, so the fast and the reference search agree bit for bit.
_QUERY_MARGIN = 1e-9


@dataclass
class Neighbours:
    """Neighbour lists of the centre particles in CSR form, sorted by ``(r_ij, Idp_j)``.

    Attributes
    ----------
    offsets : ndarray of int64, shape (n_centres + 1,)
        Neighbours of centre ``c`` are entries ``offsets[c]:offsets[c + 1]``.
    indices : ndarray of int64
        Index of each neighbour ``j`` into the frame's particle arrays.
    distances : ndarray of float64
        ``r_ij`` of each entry (the image distance for a neighbour across a period).
    centres : ndarray of int64, shape (n_centres,)
        Index into the frame's particle arrays of the particle each list belongs to.
    support : float
        The support radius used (``2 h``).
    displacements : ndarray of float64, shape (nnz, 3), or None
        ``r_ij = pos_i - pos_j`` of each entry, through the period image that gave the
        distance (module docstring); the y component is 0 in 2D runs (x-z plane). Both
        searches fill it; None only for lists built by hand without it.
    """

    offsets: np.ndarray
    indices: np.ndarray
    distances: np.ndarray
    centres: np.ndarray
    support: float = float("nan")
    displacements: np.ndarray | None = None

    @property
    def n_centres(self) -> int:
        """Number of centre particles."""
        return int(self.centres.shape[0])

    @property
    def counts(self) -> np.ndarray:
        """Number of neighbours of each centre (the sequence length L)."""
        return np.diff(self.offsets)

    @property
    def isolated(self) -> np.ndarray:
        """Boolean mask of the centres without any neighbour."""
        return self.counts == 0

    def rows(self) -> np.ndarray:
        """Centre row (0..n_centres-1) of every CSR entry."""
        return np.repeat(np.arange(self.n_centres, dtype=np.int64), self.counts)

    def of(self, c: int) -> tuple[np.ndarray, np.ndarray]:
        """Neighbour indices and distances of centre row ``c``."""
        sl = slice(int(self.offsets[c]), int(self.offsets[c + 1]))
        return self.indices[sl], self.distances[sl]

    def take_rows(self, rows: np.ndarray) -> tuple[Neighbours, np.ndarray]:
        """The lists of the centre rows ``rows`` alone (in that order), and their entries.

        Returns the lists (rows in the order given, each row's entries as they are) and
        the index of every entry of them into this one's entries, so that per-entry
        arrays (a detector's ``spike``) can be taken along.
        """
        rows = np.asarray(rows, dtype=np.int64)
        starts = self.offsets[rows]
        lengths = self.offsets[rows + 1] - starts
        offsets = np.zeros(rows.size + 1, dtype=np.int64)
        np.cumsum(lengths, out=offsets[1:])
        entry = np.arange(int(offsets[-1]), dtype=np.int64)
        entry += np.repeat(starts - offsets[:-1], lengths)
        disp = None if self.displacements is None else self.displacements[entry]
        sub = Neighbours(
            offsets, self.indices[entry], self.distances[entry], self.centres[rows],
            self.support, disp,
        )  # fmt: skip
        return sub, entry

    def displacements_of(self, c: int) -> np.ndarray:
        """``r_ij = pos_i - pos_j`` (period images applied) of centre row ``c``, shape (L, 3)."""
        if self.displacements is None:
            raise SettingsError("these neighbour lists were built without displacements")
        return self.displacements[int(self.offsets[c]) : int(self.offsets[c + 1])]


def _coords(pos: np.ndarray, dim: int) -> tuple[np.ndarray, list[int]]:
    """The used coordinates (x, z in 2D) relative to their local origin, float64, contiguous.

    Relative to :func:`~dsph_post.frame.local_origin` (the per-axis minimum): the cells, the
    kd tree and the period images then see the same numbers, bit for bit, wherever a rigid
    float64-exact translation puts the case (module docstring, "Round-off").
    """
    if dim not in (2, 3):
        raise SettingsError(f"dim must be 2 or 3, got {dim!r}")
    pos = np.asarray(pos, dtype=np.float64)
    if pos.ndim != 2 or pos.shape[1] != 3:
        raise SettingsError(f"positions must have shape (N, 3), got {pos.shape}")
    cols = [0, 2] if dim == 2 else [0, 1, 2]
    return np.ascontiguousarray(relative_positions(pos[:, cols])), cols


def _shifts(periodic, cols: list[int], support: float) -> list[np.ndarray]:
    """Every non-zero combination ``sum c_k P_k``, ``c_k`` in {-1, 0, 1}, in used coordinates."""
    vecs = []
    for vec in periodic:
        v = np.asarray(vec, dtype=np.float64).reshape(-1)
        if v.shape != (3,):
            raise SettingsError(f"a period vector needs 3 components, got {vec!r}")
        v = v[cols]
        norm = float(np.sqrt(np.sum(v * v)))
        if not np.isfinite(norm) or norm <= support:
            raise SettingsError(
                f"period vector {tuple(vec)} must be longer than the support radius {support}"
            )
        vecs.append(v)
    out = []
    for combo in itertools.product((-1, 0, 1), repeat=len(vecs)):
        if any(combo):
            out.append(sum(c * v for c, v in zip(combo, vecs, strict=True)))
    return out


def pair_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance between the rows of ``a`` and ``b``, ``sqrt(sum_k (a_k - b_k)^2)``.

    Both the fast and the reference search use this one expression (components summed in
    coordinate order), so their distances, and hence their orderings, agree bit for bit.
    """
    diff = a[..., 0] - b[..., 0]
    acc = diff * diff
    for k in range(1, a.shape[-1]):
        diff = a[..., k] - b[..., k]
        acc = acc + diff * diff
    return np.sqrt(acc)


def _check(pos, support, centres, idp):
    n = pos.shape[0]
    if not (np.isfinite(support) and support > 0):
        raise SettingsError(f"support radius must be positive, got {support!r}")
    if not np.all(np.isfinite(pos)):
        raise SettingsError("positions must be finite (a NaN or an infinite coordinate)")
    if centres is None:
        centres = np.arange(n, dtype=np.int64)
    else:
        centres = np.asarray(centres)
        if centres.dtype == bool:
            if centres.shape != (n,):
                raise SettingsError("a boolean centre mask needs one value a particle")
            centres = np.nonzero(centres)[0]
        centres = centres.astype(np.int64)
        if centres.size and (centres.min() < 0 or centres.max() >= n):
            raise SettingsError("centre indices out of range")
        if _has_repeats(centres):
            raise SettingsError("centre indices must be distinct")
    if idp is None:
        idp = np.arange(n, dtype=np.int64)
    else:
        idp = np.asarray(idp).astype(np.int64)
        if idp.shape != (n,):
            raise SettingsError("idp needs one value a particle")
        if idp.size and (idp.min() < 0 or _has_repeats(idp)):
            raise SettingsError("idp must be distinct non-negative integers")
    return centres, idp


def _has_repeats(values: np.ndarray) -> bool:
    """Whether an integer array holds a value twice.

    A sort (skipped when already increasing, as a frame's Idp and fluid indices are)
    instead of ``np.unique``, whose hash took 0.17 s for 85,000 int64 (numpy 2.4), twice
    a part.
    """
    if values.size < 2:
        return False
    s = values if np.all(values[1:] > values[:-1]) else np.sort(values)
    return bool(np.any(s[1:] == s[:-1]))


def _check_domain(p, cols, periodic, domain_min, domain_max):
    """Reject a period shorter than the domain extent it wraps (SettingsError)."""
    if domain_min is None or domain_max is None or not periodic:
        return
    ext = np.asarray(domain_max, dtype=np.float64)[cols] - np.asarray(domain_min, float)[cols]
    for vec in periodic:
        v = np.asarray(vec, dtype=np.float64)[cols]
        axis = int(np.argmax(np.abs(v)))
        if abs(v[axis]) < ext[axis] * (1 - 1e-6):
            raise SettingsError(
                f"period vector {tuple(vec)} is shorter than the domain extent {ext[axis]} "
                f"along axis {cols[axis]}"
            )


def _full3(disp: list[np.ndarray], cols: list[int], size: int) -> np.ndarray:
    """Displacements, one 1D array a used coordinate, as (nnz, 3) with zeros in y in 2D."""
    out = np.zeros((size, 3))
    for comp, col in zip(disp, cols, strict=True):
        out[:, col] = comp
    return out


def _csr(n_centres, rows, cols, dist, disp, dims, idp, support, centres, dedupe) -> Neighbours:
    """Order the (centre row, j, r_ij, r_ij vector) entries by (row, r_ij, Idp_j) into CSR.

    One integer argsort on ``row * (max Idp + 1) + Idp_j`` groups the rows (and puts the
    copies of a particle reached through several images side by side, where ``dedupe`` keeps
    the one of smallest distance with its displacement); a stable per-row argsort of the
    padded ``(n_centres, Lmax)`` distance block then orders each row by ``r_ij`` with
    ``Idp_j`` as the tie-break. This is about 4x faster than one three-key ``np.lexsort``
    at 83k particles.
    """
    base = int(idp.max()) + 1 if idp.size else 1
    key = rows * base + idp[cols]
    order = np.argsort(key)
    # 1D gathers per coordinate: ~10x faster than gathering rows of an (nnz, 3) array
    key, cols, dist = key[order], cols[order], dist[order]
    disp = [x[order] for x in disp]
    if dedupe and key.size:
        new = np.r_[True, key[1:] != key[:-1]]
        starts = np.flatnonzero(new)
        group = np.cumsum(new) - 1
        smallest = np.minimum.reduceat(dist, starts)
        cand = np.flatnonzero(dist == smallest[group])
        _, first = np.unique(group[cand], return_index=True)
        keep = cand[first]
        key, cols, dist = key[keep], cols[keep], dist[keep]
        disp = [x[keep] for x in disp]
    rows = key // base
    counts = np.bincount(rows, minlength=n_centres)
    offsets = np.zeros(n_centres + 1, dtype=np.int64)
    np.cumsum(counts, out=offsets[1:])
    if rows.size:
        col = np.arange(rows.size, dtype=np.int64) - offsets[rows]
        block = np.full((n_centres, int(counts.max())), np.inf)
        block[rows, col] = dist
        perm = np.argsort(block, axis=1, kind="stable")
        src = offsets[rows] + perm[rows, col]
        cols, dist = cols[src], dist[src]
        disp = [x[src] for x in disp]
    disp = _full3(disp, dims, cols.size)
    return Neighbours(offsets, cols.astype(np.int64), dist, centres, float(support), disp)


def find_neighbours_kdtree(
    pos: np.ndarray,
    support: float,
    centres: np.ndarray | None = None,
    dim: int = 3,
    periodic: tuple = (),
    domain_min=None,
    domain_max=None,
    idp: np.ndarray | None = None,
    memory_limit: float | None = None,
) -> Neighbours:
    """Neighbours of each centre particle within the kernel support, with scipy's kd-tree.

    The backend ``kdtree`` (the project's first fast search, kept as the vectorised
    reference of the compiled one); same parameters and result as :func:`find_neighbours`.

    Notes
    -----
    One ``cKDTree.query_pairs`` over the particles and their images (the fastest of the
    scipy queries measured at 83k particles: about 2x faster than
    ``sparse_distance_matrix`` and 7x faster than ``query_ball_point``, since each pair is
    found once), then the pairs are mirrored, restricted to the centres, and ordered by an
    integer argsort plus a per-row stable argsort of the distances (see ``_csr``).
    """
    p, cols = _coords(pos, dim)
    n = p.shape[0]
    centres, idp = _check(p, support, centres, idp)
    _check_domain(p, cols, periodic, domain_min, domain_max)
    shifts = _shifts(periodic, cols, support)
    check_budget(
        estimate_entries(p, support, centres.size), KDTREE_BYTES_PER_ENTRY, memory_limit, n
    )

    pts = [p]
    src = [np.arange(n, dtype=np.int64)]
    if shifts and n:
        # Grown by the same margin as the query: an image at exactly r = support must not
        # be lost to the rounding of the box edge (the exact r <= support test follows).
        grow = support * (1 + _QUERY_MARGIN)
        lo = p.min(axis=0) - grow
        hi = p.max(axis=0) + grow
        for shift in shifts:
            q = p + shift
            keep = np.all((q >= lo) & (q <= hi), axis=1)
            pts.append(q[keep])
            src.append(np.nonzero(keep)[0])
    allpts = np.concatenate(pts) if len(pts) > 1 else p
    allsrc = np.concatenate(src) if len(src) > 1 else src[0]

    row_of = np.full(n, -1, dtype=np.int64)
    row_of[centres] = np.arange(centres.size, dtype=np.int64)

    from scipy.spatial import cKDTree  # here: 0.15 s to import, and the default is numba

    tree = cKDTree(allpts)
    pairs = tree.query_pairs(support * (1 + _QUERY_MARGIN), output_type="ndarray")
    u = pairs[:, 0].astype(np.int64)
    v = pairs[:, 1].astype(np.int64)
    # query_pairs gives u < v, so an original (< n) is always u. Image-image pairs repeat
    # an original-image pair and are dropped; for an original-image pair only the original
    # is a centre (its partner sees the mirrored image through the opposite shift).
    u_orig = u < n
    u, v = u[u_orig], v[u_orig]
    # pair_distance(allpts[v], allpts[u]) written out per coordinate (the same expression,
    # so the same bits), keeping the differences for the displacements
    diff = [np.ascontiguousarray(allpts[:, k]) for k in range(allpts.shape[1])]
    diff = [c[v] - c[u] for c in diff]
    acc = diff[0] * diff[0]
    for k in range(1, len(diff)):
        acc = acc + diff[k] * diff[k]
    d = np.sqrt(acc)
    inside = d <= support
    u, v, d = u[inside], v[inside], d[inside]
    diff = [x[inside] for x in diff]
    both = v < n
    # direction u -> v for every pair, v -> u only when both are originals
    ci = np.concatenate([u, v[both]])
    cj = np.concatenate([allsrc[v], u[both]])
    dd = np.concatenate([d, d[both]])
    rows = row_of[ci]
    sel = (rows >= 0) & (cj != ci)
    # r_ij = pos_i - pos_j(image) = -(pos_j(image) - pos_i): a negation, exact
    fwd, back = sel[: u.size], sel[u.size :]
    disp = [np.concatenate([-x[fwd], x[both][back]]) for x in diff]
    rows, cj, dd = rows[sel], cj[sel], dd[sel]
    # a particle reached more than once keeps its smallest (minimum-image) distance
    return _csr(centres.size, rows, cj, dd, disp, cols, idp, support, centres, bool(shifts))


#: Bytes of peak memory per list entry (one (i, j) pair) of each backend: measured as the
#: growth of the peak RSS over a 200,000-particle 2D cloud with 90 neighbours each (64 B
#: numba, 203 B kd-tree; docs/performance.md), rounded up for 3D's third component. The
#: kd-tree backend holds the pairs, their mirror, sort keys and gathers at once.
KDTREE_BYTES_PER_ENTRY = 220
NUMBA_BYTES_PER_ENTRY = 80

#: The search cuts its rows into :func:`~dsph_post.sph._compiled.threads` runs, one a
#: thread, from this many centres on; below, one run on the calling thread. Two runs on
#: the 3D dam break (9,600 centres) took 0.62 of one run's wall time for 1.09 times its CPU
#: with a core to spare (load 2.4-3.4), but 1.5 times main's serial wall time and 1.25
#: times its CPU in the stage benchmark at load 4.5-4.9 (docs/performance.md, "One kernel
#: for both paths"): on a machine whose second core is often busy, threads pay only for
#: parts large enough (1.2-1.8 times faster at 340k particles, "Issue 12, this sitting").
PARALLEL_MIN_CENTRES = 200_000

#: Cells a support radius of the compiled search, by dimension (docs/performance.md,
#: "Neighbour search"): cells of ``h`` in 3D, where about 150 neighbours of a centre lie
#: in the 5 x 5 x 5 cells around it, rows of them cut to the sphere; of ``2h`` in 2D.
CELLS_PER_SUPPORT = {2: 1, 3: 2}

#: Default neighbour-list memory limit: this fraction of the machine's physical memory.
DEFAULT_MEMORY_FRACTION = 0.5


def default_memory_limit() -> float:
    """Bytes the neighbour lists may take by default (:data:`DEFAULT_MEMORY_FRACTION` of RAM)."""
    try:
        total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):  # pragma: no cover - non-POSIX
        total = 16 * 2**30
    return DEFAULT_MEMORY_FRACTION * float(total)


def estimate_entries(p: np.ndarray, support: float, n_centres: int) -> float:
    """Estimated number of list entries, from a cell histogram of the positions.

    The particles are binned into cells of side ``support``; a particle in cell ``c`` has
    about ``(n_c - 1) + k (S_c - n_c)`` neighbours, with ``n_c`` the particles of its cell,
    ``S_c`` those of the ``3^d`` cells around it and ``k`` the share that makes a uniform
    cloud exact in the mean (``(pi - 1) / 8`` in 2D, ``(4 pi / 3 - 1) / 26`` in 3D); a
    cluster collapsed into one cell gives ``n_c (n_c - 1)``, exact. Scaled by the
    fraction of particles that are centres. Vectorised over cells (O(N log N)).
    """
    n, d = p.shape
    if n == 0 or n_centres == 0:
        return 0.0
    lo = p.min(axis=0)
    idx = np.floor((p - lo) / support).astype(np.int64)
    span = idx.max(axis=0) + 3
    mult = np.cumprod(np.r_[1, span[:-1]])
    key = (idx + 1) @ mult
    cells, counts = np.unique(key, return_counts=True)
    around = np.zeros(cells.size, dtype=np.float64)
    for off in itertools.product((-1, 0, 1), repeat=d):
        k = cells + np.asarray(off, dtype=np.int64) @ mult
        pos = np.searchsorted(cells, k)
        pos = np.minimum(pos, cells.size - 1)
        hit = cells[pos] == k
        around[hit] += counts[pos[hit]]
    # the own cell counts whole (a collapsed cluster: exact); the 3^d - 1 others with the
    # share that makes a uniform cloud exact: (pi - 1) / 8 in 2D, (4 pi / 3 - 1) / 26 in 3D
    share = (np.pi - 1.0) / 8.0 if d == 2 else (4.0 * np.pi / 3.0 - 1.0) / 26.0
    own = counts.astype(np.float64)
    total = float(np.sum(own * (own - 1.0)) + share * np.sum(own * (around - own)))
    return total * n_centres / n


class BudgetError(SettingsError):
    """Neighbour lists over the memory limit (:func:`check_budget`); a :class:`SettingsError`.

    Attributes
    ----------
    entries : float
        The list entries (or their estimate) that did not fit.
    counts : ndarray of int64 or None
        The exact count of each centre's entries when the compiled search counted them
        (its count pass, as :func:`count_neighbours` returns it), so that a caller
        splitting the centres into blocks need not count them again; None for an estimate.
    """

    def __init__(self, message: str, entries: float = float("nan"), counts=None):
        super().__init__(message)
        self.entries = entries
        self.counts = counts


def check_budget(
    entries: float, bytes_per_entry: float, memory_limit: float | None, n: int, counts=None
):
    """Raise :class:`SettingsError` when the lists would need more than ``memory_limit``.

    Parameters
    ----------
    entries : float
        Number (or estimate) of list entries.
    bytes_per_entry : float
        Peak bytes of the backend per entry.
    memory_limit : float or None
        Bytes allowed; None for :func:`default_memory_limit`, ``inf`` for no check.
    n : int
        Particle count, for the message.
    counts : ndarray, optional
        The exact count of each centre's entries, carried by the :class:`BudgetError`.
    """
    limit = default_memory_limit() if memory_limit is None else float(memory_limit)
    need = entries * bytes_per_entry
    if need > limit:
        raise BudgetError(
            f"the neighbour lists of this part would need about {need / 2**30:.1f} GiB "
            f"({entries:.3g} pairs for {n} particles, {entries / max(n, 1):.0f} a particle) "
            f"but the limit is {limit / 2**30:.1f} GiB: particles collapsed onto a point or a "
            "smoothing length h far too large for the particle spacing? (raise the limit "
            "with the neighbours stage's memory_limit_gib option)",
            entries,
            None if counts is None else np.asarray(counts, dtype=np.int64),
        )


def find_neighbours_numba(
    pos: np.ndarray,
    support: float,
    centres: np.ndarray | None = None,
    dim: int = 3,
    periodic: tuple = (),
    domain_min=None,
    domain_max=None,
    idp: np.ndarray | None = None,
    memory_limit: float | None = None,
    counts_only: bool = False,
) -> Neighbours | np.ndarray:
    """The compiled backend ``numba``: a cell-linked list (:mod:`dsph_post.sph._numba`).

    Same parameters and result, bit for bit, as :func:`find_neighbours_kdtree`. One pass
    that writes each row once after the one before (:func:`_one_pass`), in one run of
    rows below :data:`PARALLEL_MIN_CENTRES` centres or on one thread, else in one run a
    thread (:func:`~dsph_post.sph._compiled.threads`); the same bits either way.
    ``counts_only``: return the count pass's count of each centre instead (int64, O(N)
    memory; :func:`count_neighbours`).
    """
    from . import _compiled, _numba

    p, cols = _coords(pos, dim)
    n = p.shape[0]
    centres, idp = _check(p, support, centres, idp)
    _check_domain(p, cols, periodic, domain_min, domain_max)
    shifts = np.asarray([np.zeros(p.shape[1])] + _shifts(periodic, cols, support))
    if counts_only and (n == 0 or centres.size == 0):
        return np.zeros(centres.size, dtype=np.int64)
    if n == 0 or centres.size == 0:
        return Neighbours(
            np.zeros(centres.size + 1, dtype=np.int64),
            np.zeros(0, dtype=np.int64),
            np.zeros(0),
            centres,
            float(support),
            np.zeros((0, 3)),
        )
    box = grid_box(p, support, CELLS_PER_SUPPORT[dim])
    lo, ext, cell, ncell, order, start, ps, csort, crow = _compiled.call(
        _numba.cell_sort, p, float(support), centres, CELLS_PER_SUPPORT[dim], box
    )
    # threads when there are enough rows to share (one run of rows otherwise)
    threads = _compiled.threads() if centres.size >= PARALLEL_MIN_CENTRES else 1
    grid = (lo, ext, cell, ncell, order, start, ps, csort, crow)
    rowpos = np.empty(centres.size, dtype=np.int64)  # sorted position of each centre row
    rowpos[crow] = csort
    if counts_only:
        return _count(grid, shifts, support, rowpos, threads)
    return _one_pass(p, support, centres, dim, memory_limit, shifts, idp, grid, rowpos, threads)


#: Percentiles of each coordinate that bound the grid's bulk box (:func:`grid_box`), tried
#: in turn: the grid covers the particles between the ``q`` and the ``100 - q`` percentile
#: of the first ``q`` whose box holds few enough cells.
BULK_PERCENTILES = (0.1, 1.0, 5.0)


def grid_box(p: np.ndarray, support: float, per: int) -> np.ndarray:
    """The box the search's grid covers, ``(2, d)``: lower corner, upper corner.

    The particles' bounding box, unless it would hold more than ``8 N + 64`` cells of
    ``support / per`` (the cap of :func:`dsph_post.sph._numba.cell_sort`): then the box of
    the bulk, each coordinate's ``q`` to ``100 - q`` percentile for the first ``q`` of
    :data:`BULK_PERCENTILES` whose box is under the cap (else the last), so that a few
    particles far from the others (issue 27: one at 1e6 m made the cells 16.5 m and the
    search six times slower) land in clipped border cells instead of stretching every
    cell. The lists do not depend on the box, only the time.
    """
    n = p.shape[0]
    cell = support * (1 + _CELL_MARGIN) / per

    def cells(lo, hi):
        with np.errstate(over="ignore"):
            return float(np.prod(np.floor((hi - lo) / cell) + 1.0))

    lo, hi = p.min(axis=0), p.max(axis=0)
    for q in BULK_PERCENTILES:
        if cells(lo, hi) <= 8 * n + 64:
            break
        lo, hi = np.percentile(p, [q, 100 - q], axis=0)
    return np.ascontiguousarray(np.stack([lo, hi]), dtype=np.float64)


#: ``_numba.CELL_MARGIN`` (the cell side over ``support / per``), here without importing numba.
_CELL_MARGIN = 1e-6


def _guess_entries(n: int, m: int, dim: int, support: float, cell: float, start) -> int:
    """A first size of the lists of the one-pass search (:func:`_one_pass`).

    The mean particles of an occupied cell, times the cells of the support sphere, times
    the centres, times :data:`GUESS_MARGIN`. Only a size to start from (:func:`_one_pass`
    grows the lists when a row does not fit); the memory of the part of it never written
    is never touched.
    """
    occupied = max(int(np.count_nonzero(start[1:] != start[:-1])), 1)
    reach = support / cell
    cells = 4.0 / 3.0 * np.pi * reach**3 if dim == 3 else np.pi * reach**2
    return int(m * (n / occupied) * cells * GUESS_MARGIN) + 64


#: The one-pass search's first size of the lists over the density estimate
#: (:func:`_guess_entries`): 1.09 and 1.15 times the entries on the 3D dam break and the
#: dp 0.002 tank.
GUESS_MARGIN = 1.15


def _runs(m: int, threads: int) -> np.ndarray:
    """Bounds of ``threads`` runs of consecutive centre rows of about equal length."""
    runs = max(1, min(int(threads), m))
    return np.asarray([m * t // runs for t in range(runs + 1)], dtype=np.int64)


def _on_threads(fn, runs: int) -> list:
    """``[fn(0), ..., fn(runs - 1)]``, ``fn(0)`` on this thread and the others on a pool.

    The kernels called by ``fn`` release the GIL (``nogil=True``), so the runs share the
    cores without numba's threads: no ``parallel=True`` copy of a kernel to compile.
    """
    if runs == 1:
        return [fn(0)]
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(runs - 1, thread_name_prefix="dsph-search") as pool:
        rest = [pool.submit(fn, t) for t in range(1, runs)]
        first = fn(0)
        return [first] + [f.result() for f in rest]


def _count(grid, shifts, support, rowpos, threads) -> np.ndarray:
    """The exact entries of each centre row (:data:`~dsph_post.sph._numba.count_pairs`).

    Over :func:`_runs` of rows on ``threads`` threads (:func:`_on_threads`); O(N) memory.
    """
    from . import _compiled, _numba

    lo, ext, cell, ncell, order, start, ps, csort, crow = grid
    bounds = _runs(rowpos.size, threads)

    def run(t):
        rows = rowpos[bounds[t] : bounds[t + 1]]
        raw, _ = _compiled.call(
            _numba.count_pairs, ps, start, lo, ext, cell, ncell, shifts, float(support), rows,
            np.arange(rows.size, dtype=np.int64),
        )  # fmt: skip
        return raw

    return np.concatenate(_on_threads(run, bounds.size - 1)).astype(np.int64, copy=False)


def _lists(size: int, like=None, kept: int = 0):
    """Lists of capacity ``size`` (indices, distances, displacements), ``like[:kept]`` copied."""
    out = np.empty(size, dtype=np.int64), np.empty(size), np.empty((size, 3))
    if like is not None:
        for new, old in zip(out, like, strict=True):
            new[:kept] = old[:kept]
    return out


#: The last lists the search built, ``[(indices, distances, displacements)]``, kept so that
#: the next search writes into the same memory once their :class:`Neighbours` is gone
#: (:func:`_spare_lists`); ``[]`` after :func:`release_spare`.
_SPARE: list = []
_SPARE_LOCK = threading.Lock()


def _spare_lists(size: int):
    """Lists of capacity at least ``size``: the last ones built when nothing uses them.

    Fresh memory is paid for at its first write (the kernel zeroes every page as it is
    touched: docs/performance.md, "Fresh pages"), so a part's search writes into the
    lists of the part before, and a block's into the block's before, once every view of
    them (the :class:`Neighbours` returned, a slice a stage kept) is gone: numpy's views
    hold their base array, so a reference count of the holding tuple's alone says none
    is left. Taken out of :data:`_SPARE` under a lock, so two searches at once (threads
    of one process) never share them. Lists too small are dropped (their memory goes
    back); so the memory held between searches is that of the last lists, at most the
    largest since the last :func:`release_spare`. The entries past those written are
    never read.
    """
    import sys

    with _SPARE_LOCK:
        held = _SPARE.pop() if _SPARE else None
    if held is not None:
        # getrefcount: the tuple's reference and its own argument's
        free = all(sys.getrefcount(held[k]) == 2 for k in range(len(held)))
        if free and size <= held[0].shape[0]:
            return held
    # room for the next part's guess too (pages never written are never touched)
    return _lists(int(SPARE_ROOM * size) + 64)


#: Capacity of fresh lists over the size asked for, so that the next part's (or block's)
#: lists fit them when it is a little larger (a page is memory only once written).
SPARE_ROOM = 1.25


def _keep_spare(lists) -> None:
    """Keep ``lists`` (the ones just returned, in views) for the next search."""
    with _SPARE_LOCK:
        _SPARE[:] = [lists]


def release_spare() -> None:
    """Let the memory of the last lists go (:func:`_spare_lists`) once nothing else holds it.

    Called after the last block of a part's lists in blocks
    (:func:`dsph_post.stages.neighbours.each_block`), whose lists are large.
    """
    with _SPARE_LOCK:
        _SPARE.clear()


def _one_pass(p, support, centres, dim, memory_limit, shifts, idp, grid, rowpos, threads):
    """The search in one pass (:func:`dsph_post.sph._numba._search_rows`), in runs of rows.

    The centre rows are cut into ``threads`` runs of consecutive rows (:func:`_runs`; one
    when serial), each searched on its own thread (:func:`_on_threads`) by the one kernel,
    which writes its rows one after the other into lists of a guessed size
    (:func:`_guess_entries`, the run's share), grown (doubled, the rows written so far
    copied) when a row does not fit. The first run's lists have room for every run's
    guess, and the others' rows are copied after its own at the end. Each row's entries
    do not depend on the run it is in, so the lists are the same bits for any number of
    runs.

    The memory budget: a guess of at least half the entries the budget allows is counted
    first (:func:`_count`, which then sizes each run exactly), so that lists over the
    budget are refused before they are built; a run whose lists outgrow its share of the
    budget stops, and the count then gives the exact entries of the :class:`BudgetError`
    (or, within the budget after all, each stopped run its exact size). The lists
    returned are views of the first ``nnz`` entries.
    """
    from . import _compiled, _numba

    lo, ext, cell, ncell, order, start, ps, csort, crow = grid
    n, m = p.shape[0], centres.size
    limit = default_memory_limit() if memory_limit is None else float(memory_limit)
    most = limit / NUMBA_BYTES_PER_ENTRY  # entries within the budget
    most = int(most) if np.isfinite(most) else 2**62
    bounds = _runs(m, threads)
    runs = bounds.size - 1
    lengths = np.diff(bounds)
    guess = _guess_entries(n, m, dim, support, cell, start)
    raw = None
    if 2 * guess >= most:  # near the budget or over it: counted first, refused before building
        raw = _count(grid, shifts, support, rowpos, threads)
        check_budget(float(raw.sum()), NUMBA_BYTES_PER_ENTRY, memory_limit, n, raw)
        sizes = [int(raw[a:b].sum()) for a, b in zip(bounds[:-1], bounds[1:], strict=True)]
    else:
        sizes = [int(guess * int(k) // m) + 64 for k in lengths]
    shares = [max(int(most * int(k) // m), 1) for k in lengths]  # each run's part of the budget
    sorted_ids = idp[order]
    kernel = _numba.search_rows_3d if dim == 3 else _numba.search_rows_2d
    col1 = 2 if dim == 2 else 1  # output column of the second used coordinate
    # one set of lists, each run writing into its own region of it (the later runs' rows
    # moved down over the gaps at the end); a run that outgrows its region gets lists of
    # its own
    places = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
    whole = _spare_lists(int(places[-1]))
    regions = [tuple(x[places[t] : places[t + 1]] for x in whole) for t in range(runs)]

    def search(t, lists, share, offsets=None, k=0):
        """Run ``t`` from its row ``k``: ``(offsets, lists, k)``, ``k`` < its rows if stopped."""
        rows = rowpos[bounds[t] : bounds[t + 1]]
        if offsets is None:
            offsets = np.empty(rows.size + 1, dtype=np.int64)
        w = int(offsets[k]) if k else 0
        while True:
            k = _compiled.call(
                kernel, ps, order, start, lo, ext, cell, ncell, shifts, float(support),
                rows, sorted_ids, idp, col1, k, w, *lists, offsets,
            )  # fmt: skip
            if k == rows.size:
                return offsets, lists, k
            w = int(offsets[k])
            size = lists[0].shape[0]
            if size >= share:  # over its share of the budget: stopped (the caller counts)
                return offsets, lists, k
            lists = _lists(min(share, 2 * size + 64), lists, w)

    def run(t):
        share = max(shares[t], sizes[t]) if raw is None else sizes[t]
        return search(t, regions[t], share)

    done = _on_threads(run, runs)
    for t, (offsets, lists, k) in enumerate(done):
        if k == lengths[t]:
            continue
        if raw is None:  # a run outgrew its share: the exact count (refused over the budget)
            raw = _count(grid, shifts, support, rowpos, threads)
            check_budget(float(raw.sum()), NUMBA_BYTES_PER_ENTRY, memory_limit, n, raw)
        w = int(offsets[k])
        size = w + int(raw[bounds[t] + k : bounds[t + 1]].sum())
        if size > lists[0].shape[0]:
            lists = _lists(size, lists, w)
        offsets, lists, k = search(t, lists, size, offsets, k)
        if k != lengths[t]:
            raise RuntimeError("neighbour search: the rows disagree with the count")
        done[t] = offsets, lists, k
    counts = [int(offsets[-1]) for offsets, _, _ in done]
    nnz = sum(counts)
    offsets = np.empty(m + 1, dtype=np.int64)
    w = 0
    for t, (offs, _, _) in enumerate(done):
        offsets[bounds[t] : bounds[t + 1]] = offs[:-1] + w
        w += counts[t]
    offsets[m] = nnz
    if runs == 1:
        out = done[0][1]  # its region, or the lists it grew into
    elif all(done[t][1] is regions[t] for t in range(runs)):
        out = whole  # each run's rows moved down to the end of the rows before
        w = counts[0]
        for t in range(1, runs):
            _move_down(whole, int(places[t]), w, counts[t])
            w += counts[t]
    else:  # a run has lists of its own: all copied into new ones
        out = _lists(nnz)
        w = 0
        for t, (_, lists, _) in enumerate(done):
            for dst, src in zip(out, lists, strict=True):
                dst[w : w + counts[t]] = src[: counts[t]]
            w += counts[t]
    if out is regions[0]:
        out = whole  # the arrays themselves, not the region's views
    whole = regions = done = None  # only out and the views below hold the lists
    _keep_spare(out)
    out_j, out_d, disp = out
    return Neighbours(offsets, out_j[:nnz], out_d[:nnz], centres, float(support), disp[:nnz])


def _move_down(lists, src: int, dst: int, count: int) -> None:
    """Entries ``src .. src + count`` of every list moved to ``dst`` (<= ``src``), in place.

    In blocks front to back, so that a block never overwrites entries still to move
    (numpy copies a block that overlaps itself as if through a buffer).
    """
    if src == dst or count == 0:
        return
    step = max(src - dst, 2**20)
    for a in range(0, count, step):
        b = min(count, a + step)
        for x in lists:
            x[dst + a : dst + b] = x[src + a : src + b]


#: The searches by name, for the tests that compare them: ``numba`` (the compiled
#: cell-linked list, :func:`find_neighbours`), ``kdtree`` (scipy, vectorised numpy: a fast
#: independent check on real parts) and ``reference`` (brute force). Only the compiled one
#: runs in the pipeline.
BACKENDS = {
    "numba": find_neighbours_numba,
    "kdtree": find_neighbours_kdtree,
    "reference": None,  # filled below
}


def count_neighbours(
    pos: np.ndarray,
    support: float,
    centres: np.ndarray | None = None,
    dim: int = 3,
    periodic: tuple = (),
    domain_min=None,
    domain_max=None,
) -> np.ndarray:
    """Entries of each centre's list, counted without building the lists (O(N) memory).

    The compiled search's first pass (:func:`find_neighbours_numba`); same parameters as
    :func:`find_neighbours`. Exact when every period vector is longer than ``2 support``;
    with a shorter one a particle reached both directly and through an image is counted
    twice (the lists keep it once), so the count is an upper bound.
    """
    return find_neighbours_numba(
        pos, support, centres, dim, periodic, domain_min, domain_max, counts_only=True
    )


def find_neighbours(
    pos: np.ndarray,
    support: float,
    centres: np.ndarray | None = None,
    dim: int = 3,
    periodic: tuple = (),
    domain_min=None,
    domain_max=None,
    idp: np.ndarray | None = None,
    memory_limit: float | None = None,
) -> Neighbours:
    """Neighbours of each centre particle within the kernel support (METHOD.md section 1).

    Parameters
    ----------
    pos : ndarray, shape (N, 3)
        Positions of all particles that may be neighbours (fluid and boundary).
    support : float
        Support radius ``2 h``; ``r_ij <= support`` is a neighbour (never truncated).
    centres : ndarray of int or bool, optional
        The particles whose neighbourhoods are wanted (indices or a mask), normally the
        fluid ones; all particles by default.
    dim : {2, 3}
        2 uses x and z only (DualSPHysics 2D runs lie in the x-z plane).
    periodic : tuple of 3-vectors
        Period vectors of a periodic domain; neighbours across a period are found through
        image particles (module docstring).
    domain_min, domain_max : 3-vectors, optional
        Domain limits; when given with ``periodic``, a period shorter than the domain is
        rejected. Images are selected with the particles' own bounding box, which is the
        tighter exact criterion.
    idp : ndarray of int, optional
        Particle ids, the tie-break of the ``(r_ij, Idp_j)`` order (the index by default).
    memory_limit : float, optional
        Bytes the lists may take (:func:`check_budget`); the default is
        :func:`default_memory_limit`, ``float("inf")`` disables the check.

    Returns
    -------
    Neighbours
        CSR lists ordered by ``(r_ij, Idp_j)``; a centre with none is *isolated*.

    Raises
    ------
    SettingsError
        Bad ``dim``, support radius, centres, idp or period vectors, or lists that would
        exceed ``memory_limit``.

    Notes
    -----
    The compiled cell-linked list (:func:`find_neighbours_numba`); the kd-tree and the
    brute-force searches give the same lists bit for bit and are kept for the tests.
    """
    return find_neighbours_numba(
        pos, support, centres, dim, periodic, domain_min, domain_max, idp, memory_limit
    )


def reference_neighbours(
    pos: np.ndarray,
    support: float,
    centres: np.ndarray | None = None,
    dim: int = 3,
    periodic: tuple = (),
    domain_min=None,
    domain_max=None,
    idp: np.ndarray | None = None,
) -> Neighbours:
    """Brute-force reference of :func:`find_neighbours` (a Python loop over the centres).

    For every centre, the distance to every particle is the minimum over all image shifts
    (including none) of :func:`pair_distance`; the particles with ``0 < j != i`` and
    distance ``<= support`` are sorted by ``(r_ij, Idp_j)``. O(N^2): for tests only.
    """
    p, cols = _coords(pos, dim)
    centres, idp = _check(p, support, centres, idp)
    _check_domain(p, cols, periodic, domain_min, domain_max)
    shifts = [np.zeros(p.shape[1])] + _shifts(periodic, cols, support)
    images = [p if not np.any(s) else p + s for s in shifts]
    offsets = [0]
    indices, distances, disps = [], [], []
    for i in centres:  # reference implementation: loop over particles on purpose
        all_d = np.stack([pair_distance(img, p[i][None, :]) for img in images])
        which = np.argmin(all_d, axis=0)  # the first image of smallest distance
        d = all_d[which, np.arange(p.shape[0])]
        j = np.nonzero(d <= support)[0]
        j = j[j != i]
        order = np.lexsort((idp[j], d[j]))
        j = j[order]
        indices.append(j)
        distances.append(d[j])
        disps.append(np.array([p[i] - images[which[k]][k] for k in j]).reshape(-1, p.shape[1]))
        offsets.append(offsets[-1] + j.size)
    cat = np.concatenate if indices else (lambda _: np.zeros(0))
    stacked = np.concatenate(disps) if disps else np.zeros((0, p.shape[1]))
    return Neighbours(
        np.asarray(offsets, dtype=np.int64),
        cat(indices).astype(np.int64),
        cat(distances).astype(np.float64),
        centres,
        float(support),
        _full3(list(stacked.T), cols, stacked.shape[0]),
    )


BACKENDS["reference"] = reference_neighbours


#: Round-off of float32 positions, as a fraction of the support radius, above which the
#: pairs within it of ``2h`` are warned of (docs/performance.md, "Round-off"): 1e-4 of 2h
#: is reached at about 600 support radii from the origin.
ROUNDOFF_WARN_FRACTION = 1e-4


def float32_roundoff(pos: np.ndarray, dim: int = 3) -> float:
    """Bound of the error of a pair distance computed from float32-rounded positions [m].

    0 when some used coordinate is not a float32 value (the positions carry more than
    float32 precision: float64 ``Posd``, or a shift applied in float64). Otherwise
    ``sqrt(dim) * spacing(float32(max |x|))``: each coordinate is within half a float32 ulp
    at the largest magnitude, a difference of two within one ulp, a distance within
    ``sqrt(dim)`` ulps.
    """
    cols = [0, 2] if dim == 2 else [0, 1, 2]
    p = np.asarray(pos, dtype=np.float64)[:, cols]
    if p.size == 0:
        return 0.0
    with np.errstate(over="ignore", invalid="ignore"):
        if not np.array_equal(p.astype(np.float32), p):
            return 0.0
    big = np.float32(np.max(np.abs(p)))
    return float(np.sqrt(p.shape[1]) * float(np.spacing(big)))


def pairs_near_support(neigh: Neighbours, eps: float, centres: np.ndarray | None = None) -> int:
    """Number of pairs i-j in the lists with ``2h - r_ij < eps`` (a pair of two centres once).

    Vectorised over the entries; an entry ``i -> j`` whose ``j`` is also a centre is
    counted when ``i < j`` (its mirror ``j -> i`` has the same distance). ``centres``: every
    centre of the part when ``neigh`` holds the lists of one block of them (default
    ``neigh.centres``), so that a pair split between two blocks is counted once.
    """
    if eps <= 0 or neigh.indices.size == 0:
        return 0
    near = np.flatnonzero(neigh.support - neigh.distances < eps)
    if near.size == 0:
        return 0
    centres = neigh.centres if centres is None else centres
    i = neigh.centres[np.searchsorted(neigh.offsets, near, side="right") - 1]
    j = neigh.indices[near]
    size = int(max(i.max(), j.max(), centres.max())) + 1
    is_centre = np.zeros(size, dtype=bool)
    is_centre[centres] = True
    return int(np.count_nonzero(~is_centre[j] | (i < j)))


def support_roundoff_note(
    pos: np.ndarray, support: float, dim: int, source, near_pairs: Callable[[float], int]
) -> list[str]:
    """The named warning when float32 round-off decides who is a neighbour, else ``[]``.

    Raised when the positions are float32 values (:func:`float32_roundoff`), their
    round-off ``eps`` exceeds :data:`ROUNDOFF_WARN_FRACTION` of the support radius, and
    some pair lies within ``eps`` of it (``near_pairs(eps)``, :func:`pairs_near_support`
    over the lists or their blocks, called only then; as many again may lie just outside,
    which the lists cannot hold). ``source`` names the file.
    """
    eps = float32_roundoff(pos, dim)
    if eps <= ROUNDOFF_WARN_FRACTION * support:
        return []
    count = near_pairs(eps)
    if count == 0:
        return []
    return [
        f"{count} pairs lie within float32 round-off ({eps:.2g} m, "
        f"{100 * eps / support:.2g}% of 2h) of 2h in {source}: their neighbour status "
        f"is decided by round-off; positions far from the origin lose precision in float32 "
        f"(write positions in double, PosDouble, or place the case near the origin)"
    ]
