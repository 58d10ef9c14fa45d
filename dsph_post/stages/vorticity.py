"""Stage ``vorticity`` (METHOD.md section 4): omega_i = sum_j V_j (v_i - v_j) x grad_i W_ij.

Per fluid particle, over the same neighbours as the sequences (every particle type, periodic
images included), with ``V_j = m_j / rho_j``. Written as ``Vor`` (three components,
PartVTK's convention, NaN for boundary particles) and ``vorticity`` (the y component in a 2D
x-z run, ``d vx/dz - d vz/dx``; the magnitude in 3D).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..checks import choice
from ..errors import InputError
from ..sph.operators import VOLUMES, vorticity
from . import PartContext, Stage, StageOutput, fluid_fill
from .neighbours import concat_rows


@dataclass
class VorticityOptions:
    """Section ``[vorticity]``.

    Attributes
    ----------
    source : {"sph", "file"}
        Compute it (``sph``) or take the input's own ``Vor`` array (PartVTK's, merged from a
        secondary series when needed).
    corrected : bool
        Kernel-gradient correction (renormalisation matrix): exact for linear velocity
        fields, better at the free surface; particles whose matrix is singular keep the
        uncorrected value (counted in ``n_vorticity_uncorrected``).
    volume : {"centre", "neighbour"}
        ``V_j = m_j / rho_i``, what DualSPHysics's PartVTK computes (its ``Vor`` is matched
        to float32 precision, ``docs/sph.md``), or ``m_j / rho_j`` as METHOD.md section 4
        writes it; they differ by ``rho_i / rho_j - 1``, about 1e-3 relative.
    """

    source: str = "sph"
    corrected: bool = False
    volume: str = "centre"

    def validate(self) -> None:
        """Raise :class:`SettingsError` for an unknown source or volume."""
        choice("vorticity.source", self.source, ("sph", "file"))
        choice("vorticity.volume", self.volume, VOLUMES)


def scalar_vorticity(vor: np.ndarray, dim: int) -> np.ndarray:
    """The 2D scalar (y component, x-z plane) or the 3D magnitude of ``vor`` (n, 3)."""
    return vor[:, 1].copy() if dim == 2 else np.sqrt(np.einsum("ij,ij->i", vor, vor))


def block_pass(ctx: PartContext):
    """The per-block function of ``source = "sph"``: ``(vor, fallback)`` of the block's rows."""
    opts = ctx.settings.vorticity
    if opts.source != "sph":
        return None
    frame, const = ctx.frame, ctx.constants
    kernel = ctx.results["kernel"]

    def block(lists, _rows):
        return vorticity(
            lists, frame.vel, frame.mass, frame.rho, kernel, const.h,
            corrected=opts.corrected, volume=opts.volume, return_fallback=True,
        )  # fmt: skip

    return block


def run(ctx: PartContext) -> StageOutput:
    """Vorticity of every fluid particle; per-particle arrays and per-part statistics."""
    opts = ctx.settings.vorticity
    frame, const = ctx.frame, ctx.constants
    neigh = ctx.results["neighbours"]
    centres = neigh.centres
    n_uncorrected = 0
    if opts.source == "file":
        if "Vor" not in frame.extra:
            raise InputError(
                frame.source,
                "vorticity.source = 'file' but the part has no Vor array "
                "(run PartVTK with -vars:+vor, or use source = 'sph')",
            )
        vor = np.asarray(frame.extra["Vor"], dtype=np.float64).reshape(frame.n, -1)[centres]
    else:
        vor, fallback = concat_rows(ctx.blocks(block_pass(ctx), "vorticity"))
        n_uncorrected = int(np.count_nonzero(fallback))
    scalar = scalar_vorticity(vor, const.dim)
    finite = scalar[np.isfinite(scalar)]
    stats = {
        "vorticity_rms": float(np.sqrt(np.mean(finite**2))) if finite.size else float("nan"),
        "vorticity_max_abs": float(np.max(np.abs(finite))) if finite.size else float("nan"),
        "n_vorticity_uncorrected": n_uncorrected,
    }
    arrays = {
        "Vor": fluid_fill(frame.n, centres, vor, np.nan),
        "vorticity": fluid_fill(frame.n, centres, scalar, np.nan),
    }
    return StageOutput(result=vor, arrays=arrays, stats=stats)


STAGE = Stage(
    name="vorticity",
    needs=("neighbours", "kernel"),
    arrays=("Vor", "vorticity"),
    run=run,
    block_pass=block_pass,
    options=VorticityOptions,
    stats=("vorticity_rms", "vorticity_max_abs", "n_vorticity_uncorrected"),
    doc="omega_i = sum_j V_j (v_i - v_j) x grad_i W_ij per fluid particle (PartVTK's Vor)",
)
