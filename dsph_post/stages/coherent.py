"""Stage ``coherent`` (METHOD.md section 5; paper 2.2, 3.2): coherent vorticity.

The fluid particles' vorticity is transformed on the particles themselves (``scattered``:
a second-generation lifting transform weighted by the particle volumes, every particle
classified) or on a grid as the paper did (``grid``: one particle per cell, the rest
``uncaptured``); the iterative threshold of paper eqn 5 splits the detail coefficients into
coherent (above the low cut) and incoherent, and the inverse transform of the kept
coefficients is the coherent vorticity.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..checks import choice, in_range
from ..errors import SettingsError
from ..wavelets.threshold import coherent_vorticity
from . import PartContext, Stage, StageOutput, TrackField, fluid_fill

#: ``coherent`` of particles that are not classified (boundary, or uncaptured by the grid).
NOT_CLASSIFIED = -1


@dataclass
class CoherentOptions:
    """Section ``[coherent]``.

    Attributes
    ----------
    transform : {"scattered", "grid"}
        On the particles (every fluid particle classified) or the paper's grid.
    wavelet : {"sym3", "bior1.3"}
        The grid transform's wavelet.
    grid_details : {"occupied", "all"}
        Which of the grid's detail coefficients the threshold sees: those of blocks that
        hold a particle (the default, a **decision**: the exact zeros of the empty cells
        otherwise drag sigma^2 to 0 and the iteration collapses on any partly filled
        tank, docs/coherent.md), or all of them (the paper's literal reading).
    c : float
        The threshold's constant, eps = sqrt(c sigma^2 ln N): 2/3 as printed in the paper,
        2 the Donoho-Johnstone / Farge value.
    variance : {"subset", "all"}
        sigma^2 as the mean of d^2 over the incoherent subset (paper) or their sum divided
        by N (Azzalini, Farge, Schneider 2005).
    tol : float
        Relative change of sigma^2 that ends the iteration (the paper states none; in
        summary.csv as ``coherent_tol`` beside the iterations).
    max_iter : int
        Iteration cap; reaching it is reported, not hidden.
    cell : float or "auto"
        The grid's cell edge in units of dp (1: the particle spacing), or ``"auto"``: a
        power-of-two grid fitted to the domain (``dsph_post.wavelets.grid.grid_cell_size``).
        Cells of 1.3 dp capture about 60% of the dp 0.002 tank, the paper's number
        (docs/results.md).
    """

    transform: str = "scattered"
    wavelet: str = "sym3"
    grid_details: str = "occupied"
    c: float = 2.0 / 3.0
    variance: str = "subset"
    tol: float = 1e-3
    max_iter: int = 50
    cell: float | str = field(default=1.0, metadata={"words": ("auto",)})

    #: The largest ``max_iter`` (the iteration converges in tens; each pass is O(N)).
    MAX_ITER = 10_000

    def validate(self) -> None:
        """Raise :class:`SettingsError` for an option outside its allowed values."""
        choice("coherent.transform", self.transform, ("scattered", "grid"))
        choice("coherent.wavelet", self.wavelet, ("sym3", "bior1.3"))
        choice("coherent.variance", self.variance, ("subset", "all"))
        choice("coherent.grid_details", self.grid_details, ("occupied", "all"))
        in_range("coherent.c", self.c, 0.0, open_low=True)
        in_range("coherent.tol", self.tol, 0.0, 1.0, open_low=True, open_high=True)
        in_range("coherent.max_iter", self.max_iter, 1, self.MAX_ITER)
        if isinstance(self.cell, str):
            choice("coherent.cell", self.cell, ("auto",))
        elif isinstance(self.cell, bool) or not (math.isfinite(self.cell) and self.cell > 0):
            raise SettingsError(
                f"coherent.cell must be a positive multiple of dp or 'auto', got {self.cell}"
            )


def run(ctx: PartContext) -> StageOutput:
    """Classify every fluid particle's vorticity; per-particle arrays and per-part stats."""
    opts = ctx.settings.coherent
    frame, const = ctx.frame, ctx.constants
    centres = ctx.results["neighbours"].centres
    vor = ctx.results["vorticity"]
    res = coherent_vorticity(
        frame.pos[centres],
        frame.mass[centres] / frame.rho[centres],
        vor,
        const.dim,
        transform=opts.transform,
        dp=const.dp,
        wavelet=opts.wavelet if opts.transform == "grid" else None,
        grid_details=opts.grid_details,
        cell=opts.cell,
        c=opts.c,
        variance=opts.variance,
        tol=opts.tol,
        max_iter=opts.max_iter,
    )
    n = frame.n
    label = np.where(res.coherent, 1, 0).astype(np.int8)
    label[~res.captured] = NOT_CLASSIFIED
    high = np.where(res.coherent_high, 1, 0).astype(np.int8)
    high[~res.captured] = NOT_CLASSIFIED
    arrays = {
        "wavelet_coeff": fluid_fill(n, centres, res.wavelet_coeff, np.nan),
        "coherent": fluid_fill(n, centres, label, NOT_CLASSIFIED),
        "coherent_high": fluid_fill(n, centres, high, NOT_CLASSIFIED),
        "vorticity_coherent": fluid_fill(n, centres, res.vorticity_coherent, np.nan),
        "vorticity_incoherent": fluid_fill(n, centres, res.vorticity_incoherent, np.nan),
    }
    captured = max(int(np.count_nonzero(res.captured)), 1)
    stats = {
        "coherent_iterations": res.iterations,
        "coherent_tol": float(opts.tol),
        "high_cut": res.high_cut,
        "low_cut": res.low_cut,
        "coherent_converged": bool(res.converged),
        "coherent_collapsed": bool(res.collapsed),
        "n_coherent": res.n_coherent,
        "n_coherent_high": res.n_coherent_high,
        "pct_coherent": 100.0 * res.n_coherent / captured if res.captured.size else np.nan,
        "captured_fraction": res.captured_fraction,
        "grid_cell_size": float(res.options.get("grid_cell_size", math.nan)),
        "coherent_noise_sigma": res.noise_sigma,
    }
    disc = ctx.results.get("discontinuities")
    if disc is not None:
        both = (disc.disc_count >= 1) & (label == 1)
        stats["n_coherent_disc"] = int(np.count_nonzero(both))
        n_disc = int(np.count_nonzero(disc.disc_count >= 1))
        stats["pct_disc_coherent"] = 100.0 * stats["n_coherent_disc"] / n_disc if n_disc else np.nan
    result = CoherentStageResult(label=label, high=high, detail=res)
    return StageOutput(result=result, arrays=arrays, stats=stats)


@dataclass
class CoherentStageResult:
    """What later stages read: per fluid particle (neighbour-list row) 1 / 0 / -1 labels."""

    label: np.ndarray
    high: np.ndarray
    detail: object

    @property
    def coherent(self) -> np.ndarray:
        """1 coherent, 0 incoherent, -1 not classified, per centre row."""
        return self.label


def _coherent(arrays: dict[str, np.ndarray]) -> np.ndarray:
    """A part's flag for the particles followed across parts: ``coherent == 1``."""
    return np.asarray(arrays["coherent"]) == 1


STAGE = Stage(
    name="coherent",
    needs=("neighbours", "vorticity"),
    arrays=(
        "wavelet_coeff",
        "coherent",
        "coherent_high",
        "vorticity_coherent",
        "vorticity_incoherent",
    ),
    run=run,
    options=CoherentOptions,
    thresholds=(("coherent", "coherent", 1.0, 1.0),),
    labels=tuple(
        (array, code, text, rgb)
        for array, texts in (
            ("coherent", ("not classified", "incoherent", "coherent")),
            ("coherent_high", ("not classified", "below high cut", "above high cut")),
        )
        for code, text, rgb in zip(
            (-1, 0, 1),
            texts,
            ((0.6, 0.6, 0.6), (0.62, 0.76, 0.87), (0.89, 0.10, 0.11)),
            strict=True,
        )
    ),
    closing=(("pct_coherent", "{:.1f}% coherent"),),
    track=(
        TrackField(
            "coherent",
            ("coherent",),
            _coherent,
            "count",
            "coherent_parts",
        ),
    ),
    stats=(
        "coherent_iterations",
        "coherent_tol",
        "high_cut",
        "low_cut",
        "coherent_converged",
        "coherent_collapsed",
        "n_coherent",
        "n_coherent_high",
        "pct_coherent",
        "captured_fraction",
        "grid_cell_size",
        "coherent_noise_sigma",
        "n_coherent_disc",
        "pct_disc_coherent",
    ),
    doc="second-generation wavelets of the vorticity + the iterative threshold (paper eqn 5)",
)
