"""Stage ``sequences`` (paper eqn 3): s_ij = m_j (p_j + p_i) / (rho_j rho_i) over the neighbours."""

from __future__ import annotations

from ..sph.sequences import sequences
from . import PartContext, Stage, StageOutput


def run(ctx: PartContext) -> StageOutput:
    """The per-particle smoothing sequences, in the neighbours' CSR layout."""
    frame = ctx.frame
    values = sequences(ctx.results["neighbours"], frame.mass, frame.press, frame.rho)
    return StageOutput(result=values)


STAGE = Stage(
    name="sequences",
    needs=("neighbours",),
    arrays=(),
    run=run,
    doc="paper eqn 3 over the sorted neighbours; neighbour index 1 is the closest",
)
