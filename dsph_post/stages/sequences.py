"""Stage ``sequences`` (paper eqn 3): s_ij = m_j (p_j + p_i) / (rho_j rho_i) over the neighbours."""

from __future__ import annotations

import numpy as np

from ..sph.neighbours import Neighbours
from ..sph.sequences import sequences
from . import PartContext, Stage


def block(ctx: PartContext, lists: Neighbours) -> np.ndarray:
    """The sequences of ``lists`` (the whole part's, or one block's), in their CSR layout.

    A per-block result (:attr:`~dsph_post.stages.Stage.block`): the stage's result when
    the part's lists are held whole, None when they are in blocks; a later stage reads a
    block's with ``ctx.of_block("sequences", lists)``.
    """
    frame = ctx.frame
    return sequences(lists, frame.mass, frame.press, frame.rho)


STAGE = Stage(
    name="sequences",
    needs=("neighbours",),
    arrays=(),
    block=block,
    doc="paper eqn 3 over the sorted neighbours; neighbour index 1 is the closest",
)
