"""Stage ``discontinuities`` (METHOD.md section 3; paper 2.1, 3.1): coiflet DWT + FDR flags."""

from __future__ import annotations

import numpy as np
import pandas as pd

from ..wavelets.fdr import BACKENDS, STATUS_NAMES
from . import PartContext, Stage, StageOutput, fluid_fill

#: ``disc_status`` of particles that are not tested (boundary particles).
NOT_FLUID = -1


def _quantiles(values: np.ndarray, prefix: str) -> dict[str, float]:
    values = values[np.isfinite(values)]
    if values.size == 0:
        return {f"{prefix}_median": float("nan"), f"{prefix}_p90": float("nan")}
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
    doc="coif1 DWT + FDR threshold per sequence; status codes "
    + ", ".join(f"{c} {n}" for c, n in STATUS_NAMES.items())
    + f", {NOT_FLUID} not fluid",
)
