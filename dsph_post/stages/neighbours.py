"""Stage ``neighbours`` (METHOD.md section 1): every particle within 2h of each fluid particle.

Memory is bounded by design (docs/performance.md, "Memory budget"): when the lists of the
whole part, with what the later stages derive from them, fit the budget, the result is one
:class:`~dsph_post.sph.neighbours.Neighbours`; otherwise it is a
:class:`NeighbourBlocks`, the fluid particles in consecutive blocks whose lists are built
one at a time. The stages that read the lists (sequences, discontinuities, vorticity,
movement) get them from the runner (:meth:`~dsph_post.stages.PartContext.blocks`, over
:func:`each_block`) either way, so a chunked part gives the same numbers, bit for bit, as
a whole one (``tests/test_chunking.py``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..checks import in_range
from ..errors import SettingsError
from ..sph.neighbours import (
    NUMBA_BYTES_PER_ENTRY,
    BudgetError,
    Neighbours,
    count_neighbours,
    default_memory_limit,
    find_neighbours,
    pairs_near_support,
    release_spare,
    support_roundoff_note,
)
from . import PartContext, Stage, StageOutput

#: Peak bytes per list entry of the whole pipeline while a block is processed: the lists
#: (40 B held, 80 B while the compiled search builds them), the sequences, the detector's
#: padded blocks and the SPH sums' gathers (measured peak RSS growth over the entries,
#: docs/performance.md).
PIPELINE_BYTES_PER_ENTRY = 128
#: Bytes per particle of what is held whole whatever the chunking: the frame, the
#: per-particle results of every stage and their outputs (docs/performance.md).
PARTICLE_BYTES = 600


@dataclass
class NeighbourOptions:
    """Section ``[neighbours]``: the search (docs/performance.md).

    Attributes
    ----------
    periodic : bool
        Find neighbours across the case's period vectors (``PeriXinc`` ..., METHOD.md
        section 0), the default; ``false`` ignores them, as DualSPHysics's PartVTK does
        (its ``Vor`` and ``Ace`` near the period are sums over one side only,
        ``docs/sph.md``). Without a period in the case it changes nothing.
    memory_limit_gib : float
        Memory budget of one part, GiB; 0 means half the machine's physical memory,
        shared by the parts computed at once on it (``--jobs``, ``--scheduler local``).
        Lists that do not fit it whole are processed in blocks of fluid particles (the
        compiled search only); a part whose per-particle arrays, or a single particle's
        list, do not fit stops with a clear error.
    chunk_entries : int
        Largest number of list entries held at once; 0 (the default) derives it from
        ``memory_limit_gib``. Results do not depend on it.
    """

    periodic: bool = True
    memory_limit_gib: float = 0.0
    chunk_entries: int = 0

    #: Keys of earlier versions, with why they went (a settings file that has one is
    #: refused with this message, not as an unknown key).
    REMOVED = {
        "backend": "the search is always the compiled cell-linked list (the kd-tree and "
        "reference backends gave the same lists bit for bit and only the tests keep them); "
        "delete the line",
    }

    def validate(self) -> None:
        """Raise :class:`SettingsError` for an option outside its allowed values."""
        physical = 2 * default_memory_limit() / 2**30
        in_range(
            "neighbours.memory_limit_gib",
            self.memory_limit_gib,
            0.0,
            physical,
            why=f" (0: the default; at most this machine's {physical:.3g} GiB of memory, "
            "beyond which the budget protects nothing)",
        )
        in_range(
            "neighbours.chunk_entries",
            self.chunk_entries,
            0,
            2**53,
            why=" (0: from the memory limit)",
        )


@dataclass
class NeighbourBlocks:
    """Neighbour lists of the fluid particles built block by block (too large to hold whole).

    Attributes
    ----------
    centres : ndarray of int64
        All centre particles (the fluid), as :attr:`Neighbours.centres`.
    bounds : ndarray of int64
        Block ``b`` is centre rows ``bounds[b]:bounds[b + 1]``.
    counts : ndarray of int64
        Neighbours of each centre (the sequence length L).
    support : float
        The support radius ``2 h``.
    search : callable
        ``search(centres) -> Neighbours``: the lists of some centres.
    budget : float
        The entries a block may hold (for messages).
    rows_searched : int
        Centre rows whose lists were searched so far, over every pass over the blocks
        (:func:`each_block`) and the searches of some rows (:meth:`rows`): what the
        lists in blocks cost beyond the lists held whole.
    """

    centres: np.ndarray
    bounds: np.ndarray
    counts: np.ndarray
    support: float
    search: Callable[[np.ndarray], Neighbours]
    budget: float
    rows_searched: int = 0

    @property
    def n_centres(self) -> int:
        """Number of centre particles."""
        return int(self.centres.shape[0])

    @property
    def n_blocks(self) -> int:
        """Number of blocks."""
        return int(self.bounds.size - 1)

    def rows(self, rows: np.ndarray) -> NeighbourBlocks:
        """The lists of the centre rows ``rows`` alone (in that order), in blocks of the budget.

        Searched for these centres only (a row's list does not depend on the other
        centres searched with it: the same bits as in the part's blocks); the rows it
        searches are counted in this one's :attr:`rows_searched`.
        """
        rows = np.asarray(rows, dtype=np.int64)
        counts = self.counts[rows]
        parent = self

        def search(centres: np.ndarray) -> Neighbours:
            parent.rows_searched += int(centres.size)
            return parent.search(centres)

        return NeighbourBlocks(
            self.centres[rows], split_blocks(counts, self.budget), counts, self.support,
            search, self.budget,
        )  # fmt: skip

    def refuse(self, what: str) -> SettingsError:
        """The error for ``what``, which needs every list (or sequence) of the part at once."""
        return SettingsError(
            f"{what} needs every sequence of the part at once, but its neighbour lists "
            f"({int(self.counts.sum())} entries) exceed the budget of {self.budget:.3g} "
            f"entries and are processed in {self.n_blocks} blocks: choose another option "
            "or raise the neighbours stage's memory_limit_gib"
        )


def each_block(neigh: Neighbours | NeighbourBlocks, func: Callable[..., Any]) -> list:
    """``[func(lists, rows)]`` over the blocks of centre rows, in order.

    The one way the stages read the lists: ``func`` gets the :class:`Neighbours` of the
    centre rows ``rows`` (a slice of ``0..n_centres``). Lists held whole are one block; a
    :class:`NeighbourBlocks` builds each block's lists and drops them before the next.
    """
    if isinstance(neigh, Neighbours):
        return [func(neigh, slice(0, neigh.n_centres))]
    out = []
    for lo, hi in zip(neigh.bounds[:-1].tolist(), neigh.bounds[1:].tolist(), strict=True):
        neigh.rows_searched += hi - lo
        lists = neigh.search(neigh.centres[lo:hi])
        out.append(func(lists, slice(lo, hi)))
        del lists  # its memory is the next block's (sph.neighbours._spare_lists)
    release_spare()  # the last block's memory goes back
    return out


def concat_rows(parts: list) -> Any:
    """Per-block results joined along the rows: arrays, or tuples of arrays, in block order."""
    if len(parts) == 1:
        return parts[0]
    if isinstance(parts[0], tuple):
        return tuple(concat_rows(list(col)) for col in zip(*parts, strict=True))
    return np.concatenate(parts, axis=0)


def split_blocks(counts: np.ndarray, budget: float) -> np.ndarray:
    """Bounds of consecutive blocks of rows whose ``counts`` sum to at most ``budget``.

    Greedy: each block takes rows while its entries fit (a loop over blocks, not rows).
    A single row over the budget cannot be split: :class:`SettingsError`.
    """
    counts = np.asarray(counts, dtype=np.int64)
    if counts.size and counts.max() > budget:
        row = int(np.argmax(counts))
        raise SettingsError(
            f"one fluid particle alone has {int(counts[row])} neighbours, more than the "
            f"{budget:.3g} list entries the memory budget allows at once: particles collapsed "
            "onto a point or a smoothing length h far too large for the particle spacing? "
            "(raise the neighbours stage's memory_limit_gib, or its chunk_entries when set)"
        )
    cum = np.concatenate([[0], np.cumsum(counts)])
    bounds = [0]
    while bounds[-1] < counts.size:
        lo = bounds[-1]
        hi = int(np.searchsorted(cum, cum[lo] + budget, side="right")) - 1
        bounds.append(max(hi, lo + 1))
    return np.asarray(bounds, dtype=np.int64)


def _budget(opts: NeighbourOptions, n: int, sharing: int = 1) -> tuple[float, float]:
    """``(limit bytes, entries a block may hold)``; SettingsError when nothing fits.

    ``sharing``: parts computed at once on this machine (``--jobs`` workers, or those of a
    ``local`` dask cluster), which share the default limit, half the machine's memory;
    an explicit ``memory_limit_gib`` is each part's own. Results do not depend on it.
    """
    if opts.memory_limit_gib > 0:
        limit = opts.memory_limit_gib * 2**30
    else:
        limit = default_memory_limit() / max(1, sharing)
    room = limit - n * PARTICLE_BYTES
    if room <= 0:
        raise SettingsError(
            f"the per-particle arrays of this part ({n} particles, about "
            f"{n * PARTICLE_BYTES / 2**30:.3g} GiB) do not fit the memory limit of "
            f"{limit / 2**30:.3g} GiB (raise the neighbours stage's memory_limit_gib option)"
        )
    entries = room / PIPELINE_BYTES_PER_ENTRY
    if opts.chunk_entries > 0:
        entries = min(entries, float(opts.chunk_entries))
    return limit, entries


def run(ctx: PartContext) -> StageOutput:
    """Neighbours of every fluid particle, all particle types as neighbours, sorted by (r, Idp)."""
    frame, const = ctx.frame, ctx.constants
    opts = ctx.settings.neighbours
    run = ctx.settings.run
    sharing = run.jobs if run.scheduler in ("", "local") else 1  # remote: its own machine
    limit, budget = _budget(opts, frame.n, sharing)
    centres = np.flatnonzero(frame.fluid)
    where = dict(
        dim=const.dim,
        periodic=const.periodic if opts.periodic else (),
        domain_min=const.domain_min,
        domain_max=const.domain_max,
    )

    def search(rows: np.ndarray, memory_limit: float = float("inf")) -> Neighbours:
        return find_neighbours(
            frame.pos, 2.0 * const.h, rows, idp=frame.idp, memory_limit=memory_limit,
            **where,
        )  # fmt: skip

    # the search's own check: its bytes an entry, the entries within the block budget
    try:
        neigh = search(centres, min(limit, budget * NUMBA_BYTES_PER_ENTRY))
    except BudgetError as exc:
        # the search's own count pass when it got that far (the same counts), else counted
        counts = exc.counts
        if counts is None:
            counts = count_neighbours(frame.pos, 2.0 * const.h, centres, **where)
        bounds = split_blocks(counts, budget)
        neigh = NeighbourBlocks(centres, bounds, counts, 2.0 * const.h, search, budget)
        if any(np.dot(p, p) <= (4.0 * const.h) ** 2 for p in np.asarray(where["periodic"])):
            # a period within 2 supports: the count may hold a particle twice (see
            # count_neighbours); the lists' own counts
            neigh.counts = concat_rows(each_block(neigh, lambda nb, _: nb.counts))

    def near_pairs(eps: float) -> int:
        return sum(each_block(neigh, lambda nb, _: pairs_near_support(nb, eps, centres)))

    frame.notes.extend(
        support_roundoff_note(frame.pos, 2.0 * const.h, const.dim, frame.source, near_pairs)
    )
    counts = neigh.counts
    stats = {
        "n_fluid": int(centres.size),
        "n_particles": frame.n,
        "n_isolated": int(np.count_nonzero(counts == 0)),
        "neighbours_mean": float(counts.mean()) if counts.size else float("nan"),
        "neighbours_max": int(counts.max()) if counts.size else 0,
    }
    return StageOutput(result=neigh, stats=stats)


STAGE = Stage(
    name="neighbours",
    needs=(),
    arrays=(),
    run=run,
    options=NeighbourOptions,
    stats=("n_fluid", "n_particles", "n_isolated", "neighbours_mean", "neighbours_max"),
    doc="every particle j != i with r_ij <= 2h of each fluid particle i, sorted by (r_ij, Idp_j)",
)
