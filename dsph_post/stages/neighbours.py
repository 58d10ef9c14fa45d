"""Stage ``neighbours`` (METHOD.md section 1): every particle within 2h of each fluid particle."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import SettingsError
from ..settings import choice
from ..sph.neighbours import BACKENDS, find_neighbours, support_roundoff_note
from . import PartContext, Stage, StageOutput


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
    backend : {"fast", "numba", "kdtree", "reference"}
        The search; every backend gives the same lists bit for bit (``fast`` is the
        compiled cell-linked list when numba is installed, else the kd-tree).
    memory_limit_gib : float
        Largest neighbour-list memory of one part, GiB; 0 means half the machine's
        physical memory. A part that would need more stops with a clear error.
    """

    periodic: bool = True
    backend: str = "fast"
    memory_limit_gib: float = 0.0

    def validate(self) -> None:
        """Raise :class:`SettingsError` for an option outside its allowed values."""
        choice("neighbours.backend", self.backend, ("fast", *BACKENDS))
        if not self.memory_limit_gib >= 0:
            raise SettingsError(
                f"neighbours.memory_limit_gib must be >= 0 (0: the default), "
                f"got {self.memory_limit_gib}"
            )


def run(ctx: PartContext) -> StageOutput:
    """Neighbours of every fluid particle, all particle types as neighbours, sorted by (r, Idp)."""
    frame, const = ctx.frame, ctx.constants
    opts = ctx.settings.neighbours
    limit = opts.memory_limit_gib * 2**30 if opts.memory_limit_gib > 0 else None
    centres = np.flatnonzero(frame.fluid)
    neigh = find_neighbours(
        frame.pos,
        2.0 * const.h,
        centres,
        dim=const.dim,
        periodic=const.periodic if opts.periodic else (),
        domain_min=const.domain_min,
        domain_max=const.domain_max,
        idp=frame.idp,
        backend=opts.backend,
        memory_limit=limit,
    )
    frame.notes.extend(support_roundoff_note(frame.pos, neigh, const.dim, frame.source))
    counts = np.diff(neigh.offsets)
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
