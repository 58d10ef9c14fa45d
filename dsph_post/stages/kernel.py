"""Stage ``kernel``: the SPH kernel every sum uses (METHOD.md, kernels as DualSPHysics writes them).

Not an analysis of its own: it resolves the ``[kernel]`` options against the case (the case
XML's kernel unless the user chooses another), so that vorticity and the accelerations use
one kernel, with one set of constants, and a run that needs no SPH sum never reads them.
"""

from __future__ import annotations

from dataclasses import dataclass

from ..checks import choice
from ..sph.kernels import CONSTANTS, KERNELS, get_kernel, kernel_of_case
from . import PartContext, Stage, StageOutput


@dataclass
class KernelOptions:
    """Section ``[kernel]``.

    Attributes
    ----------
    name : {"case", "wendland", "cubic", "quadratic"}
        ``case`` takes the case's kernel (``Kernel`` in the case XML: 1 cubic spline,
        2 Wendland); ``quadratic`` is Johnson's quadratic kernel (the paper's).
    constants : {"dualsphysics", "exact"}
        DualSPHysics's truncated normalisation constants (what its files were computed
        with) or the exact ones.
    """

    name: str = "case"
    constants: str = "dualsphysics"

    def validate(self) -> None:
        """Raise :class:`SettingsError` for an unknown kernel or constants set."""
        choice("kernel.name", self.name, ("case", *KERNELS))
        choice("kernel.constants", self.constants, CONSTANTS)


def run(ctx: PartContext) -> StageOutput:
    """The kernel object of the requested name and constants, in the case's dimension."""
    opts = ctx.settings.kernel
    if opts.name == "case":
        kernel = kernel_of_case(ctx.constants, opts.constants)
    else:
        kernel = get_kernel(opts.name, ctx.constants.dim, opts.constants)
    return StageOutput(result=kernel)


STAGE = Stage(
    name="kernel",
    needs=(),
    arrays=(),
    run=run,
    options=KernelOptions,
    doc="the SPH kernel of the sums (the case's unless [kernel] name says otherwise)",
)
