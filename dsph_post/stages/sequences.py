"""Stage ``sequences`` (paper eqn 3): s_ij = m_j (p_j + p_i) / (rho_j rho_i) over the neighbours."""

from __future__ import annotations

import numpy as np

from ..sph.neighbours import Neighbours
from ..sph.sequences import sequences
from . import PartContext, Stage, StageOutput
from .neighbours import NeighbourBlocks


def sequence_values(ctx: PartContext, lists: Neighbours) -> np.ndarray:
    """The sequences of ``lists`` (the whole part's, or one block's), in their CSR layout.

    The stage's result when the lists are held whole; with lists in blocks
    (:class:`~dsph_post.stages.neighbours.NeighbourBlocks`) the result is None and the
    detector computes each block's sequences with this function.
    """
    held = ctx.results.get("sequences")
    if held is not None:
        return held
    frame = ctx.frame
    return sequences(lists, frame.mass, frame.press, frame.rho)


def run(ctx: PartContext) -> StageOutput:
    """The per-particle smoothing sequences, in the neighbours' CSR layout (None in blocks)."""
    neigh = ctx.results["neighbours"]
    if isinstance(neigh, NeighbourBlocks):
        return StageOutput(result=None)
    frame = ctx.frame
    return StageOutput(result=sequences(neigh, frame.mass, frame.press, frame.rho))


STAGE = Stage(
    name="sequences",
    needs=("neighbours",),
    arrays=(),
    run=run,
    doc="paper eqn 3 over the sorted neighbours; neighbour index 1 is the closest",
)
