"""Stage ``discontinuities`` (METHOD.md section 3; paper 2.1, 3.1): coiflet DWT + FDR flags."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from ..errors import SettingsError
from ..settings import choice
from ..wavelets.fdr import BACKENDS, STATUS_NAMES
from . import PartContext, Stage, StageOutput, fluid_fill

#: ``disc_status`` of particles that are not tested (boundary particles).
NOT_FLUID = -1


@dataclass
class DiscontinuityOptions:
    """Section ``[discontinuities]``: the coiflet-DWT + FDR detector (METHOD.md section 3).

    Attributes
    ----------
    q : float
        FDR rate.
    sigma : {"particle", "pooled"}
        Noise level per particle (paper) or one over the frame's fluid.
    fdr_quantile : {"normal", "t"}
        Upper quantile of the FDR thresholds (Student-t with m - 1 degrees of freedom).
    coefficients : {"inside", "all"}
        Only details whose support lies inside the real samples, or all (the paper's
        literal reading; see METHOD.md 3.3).
    backend : {"fast", "reference"}
        The vectorised detector or the per-particle loop the tests compare with.
    """

    q: float = 0.025
    sigma: str = "particle"
    fdr_quantile: str = "normal"
    coefficients: str = "inside"
    backend: str = "fast"

    def validate(self) -> None:
        """Raise :class:`SettingsError` for an option outside its allowed values."""
        if not 0 < self.q < 1:
            raise SettingsError(f"discontinuities.q must be in (0, 1), got {self.q}")
        choice("discontinuities.sigma", self.sigma, ("particle", "pooled"))
        choice("discontinuities.fdr_quantile", self.fdr_quantile, ("normal", "t"))
        choice("discontinuities.coefficients", self.coefficients, ("inside", "all"))
        choice("discontinuities.backend", self.backend, ("fast", "reference"))


#: The per-part quantiles of sigma, threshold and sequence length in the summary.
QUANTILES = ("median", "p90")


def _quantiles(values: np.ndarray, prefix: str) -> dict[str, float]:
    values = values[np.isfinite(values)]
    if values.size == 0:
        return {f"{prefix}_{name}": float("nan") for name in QUANTILES}
    med, p90 = np.percentile(values, [50, 90])
    return {f"{prefix}_median": float(med), f"{prefix}_p90": float(p90)}


def _break_columns(res, rows: np.ndarray) -> list[pd.Series]:
    """The breaks of ``rows`` as columns ``break_1 .. break_K`` (empty where a row has fewer)."""
    counts = np.diff(res.break_offsets)[rows]
    if rows.size == 0:
        return []
    starts = res.break_offsets[rows]
    cols = []
    for k in range(int(counts.max())):
        has = counts > k
        values = np.zeros(rows.size, dtype=np.int64)
        values[has] = res.breaks[starts[has] + k]
        cols.append(pd.Series(pd.array(np.where(has, values, 0), dtype="Int64")).where(has))
    return cols


def run(ctx: PartContext) -> StageOutput:
    """Flag every fluid particle's sequence; per-particle arrays, stats and the flagged table."""
    opts = ctx.settings.discontinuities
    neigh = ctx.results["neighbours"]
    detect = BACKENDS[opts.backend]
    res = detect(
        ctx.results["sequences"],
        neigh.offsets,
        q=opts.q,
        sigma=opts.sigma,
        fdr_quantile=opts.fdr_quantile,
        coefficients=opts.coefficients,
    )
    frame = ctx.frame
    centres = neigh.centres
    n = frame.n
    arrays = {
        "seq_len": fluid_fill(n, centres, res.seq_len.astype(np.int32), -1),
        "disc_count": fluid_fill(n, centres, res.disc_count.astype(np.int32), -1),
        "disc_first": fluid_fill(n, centres, res.disc_first.astype(np.int32), -1),
        "disc_sigma": fluid_fill(n, centres, res.disc_sigma.astype(np.float64), np.nan),
        "disc_threshold": fluid_fill(n, centres, res.disc_threshold.astype(np.float64), np.nan),
        "disc_status": fluid_fill(n, centres, res.disc_status.astype(np.int8), NOT_FLUID),
    }
    n_fluid = res.n
    flagged = res.flagged
    stats: dict[str, float | int] = {
        "n_disc": int(np.count_nonzero(flagged)),
        "pct_disc": 100.0 * float(np.mean(flagged)) if n_fluid else float("nan"),
        "disc_breaks_total": int(res.breaks.size),
    }
    for name, count in res.status_counts().items():
        stats[f"n_{name}"] = count
    stats.update(_quantiles(res.disc_sigma, "disc_sigma"))
    stats.update(_quantiles(res.disc_threshold, "disc_threshold"))
    stats.update(_quantiles(res.seq_len[res.seq_len > 0].astype(float), "seq_len"))

    rows = np.flatnonzero(flagged)
    idx = centres[rows]
    table = pd.DataFrame(
        {
            "Idp": frame.idp[idx],
            "x": frame.pos[idx, 0],
            "y": frame.pos[idx, 1],
            "z": frame.pos[idx, 2],
            "seq_len": res.seq_len[rows],
            "disc_first": res.disc_first[rows],
            "disc_count": res.disc_count[rows],
            "disc_sigma": res.disc_sigma[rows],
            "disc_threshold": res.disc_threshold[rows],
        }
    )
    for k, column in enumerate(_break_columns(res, rows), start=1):
        table[f"break_{k}"] = column
    return StageOutput(result=res, arrays=arrays, stats=stats, tables={"flagged": table})


STAGE = Stage(
    name="discontinuities",
    needs=("sequences",),
    arrays=("seq_len", "disc_count", "disc_first", "disc_sigma", "disc_threshold", "disc_status"),
    run=run,
    options=DiscontinuityOptions,
    stats=(
        "n_disc",
        "pct_disc",
        "disc_breaks_total",
        *(f"n_{name}" for name in STATUS_NAMES.values()),
        *(f"{v}_{p}" for v in ("disc_sigma", "disc_threshold", "seq_len") for p in QUANTILES),
    ),
    doc="coif1 DWT + FDR threshold per sequence; status codes "
    + ", ".join(f"{c} {n}" for c, n in STATUS_NAMES.items())
    + f", {NOT_FLUID} not fluid",
)
