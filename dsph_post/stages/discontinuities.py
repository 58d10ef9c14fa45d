"""Stage ``discontinuities`` (METHOD.md section 3; paper 2.1, 3.1): where sequences break.

Two methods (``[discontinuities] method``): ``"step"`` (the default, METHOD.md 3.1,
:mod:`dsph_post.detector.step`): a test for a change of level per sequence (CUSUM of the
residuals) against the sequence's own permutation null, spikes set apart; ``"paper"``
(METHOD.md 3.2, :mod:`dsph_post.wavelets.fdr`): the paper's coiflet DWT + FDR, unchanged
bit for bit.

Besides the frame's flag rate, the summary row has it per region and per band of neighbour
count, so runs of different dimension and resolution can be compared (docs/detector.md):

- regions of METHOD.md 3.0: ``wall``: fluid particles with at least one non-fluid neighbour
  within 2h (a wall, a moving boundary or a floating body); ``surface``: not wall and
  ``L < 0.75 x`` the frame's median ``L`` over the fluid; ``interior``: the others. With
  fluid-only input no particle is ``wall``.
- bands of the sequence length ``L`` by padded length: 8-15, 16-31 (2D, about 20
  neighbours), 32-63, 64-127, 128-255 (3D, about 150), 256 and more.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import pandas as pd

from ..checks import choice, in_range
from ..detector.step import (
    FLOOR_FACTOR,
    LEVEL,
    MAX_SPIKES,
    PERMUTATIONS,
    SPIKE_K,
    StepResult,
    physical_floor,
)
from ..detector.step import detect as detect_step
from ..errors import SettingsError
from ..frame import FLUID
from ..wavelets.fdr import STATUS_NAMES, DiscontinuityResult, detect
from . import (
    PartContext,
    Stage,
    StageOutput,
    TrackField,
    fluid_fill,
    median_over_parts,
    quantile_stats,
)
from .neighbours import concat_rows

#: The paper method's detector. Not a setting: a test swaps in the per-particle reference
#: (``wavelets.fdr.detect_reference``, by monkeypatch) to compare the two.
PAPER_DETECTOR = detect
#: ``disc_status`` of particles that are not tested (boundary particles).
NOT_FLUID = -1
#: The detectors of ``[discontinuities] method``.
METHODS = ("step", "paper")
#: Region ``surface``: not wall and ``L < SURFACE_FRACTION x`` the frame's median ``L``.
SURFACE_FRACTION = 0.75


@dataclass
class DiscontinuityOptions:
    """Section ``[discontinuities]``: the break detector (METHOD.md section 3).

    Attributes
    ----------
    method : {"step", "paper"}
        The permutation test for a step (METHOD.md 3.1, the default) or the paper's coiflet DWT
        + FDR (METHOD.md 3.2; the options ``q`` to ``coefficients`` are its own).
    level : float
        ``step``: the per-particle test level (the false-alarm rate of one sequence
        without a break, before the floor). The permutation test draws at most 99
        permutations, or ``1 / level - 1`` for a smaller level.
    fit : {"linear", "quadratic"}
        ``step``: the residuals' fit ``s ~ a + b.r`` (``+ c |r|^2``).
    floor_factor : float
        ``step``: flag only steps of at least this times ``rho0 |g| dp`` (in the units of
        ``s``: ``massfluid |g| dp / rho0``); 0 turns the floor off. Default 0.01, not
        METHOD.md 3.1's 1 (a measured deviation: docs/detector.md).
    spike_k, max_spikes : float, int
        ``step``: at most ``max_spikes`` residuals farther than ``spike_k`` robust scales
        from the median are spikes (not breaks, never a cut).
    q : float
        FDR rate.
    sigma : {"particle", "pooled"}
        Noise level per particle (paper) or one over the frame's fluid.
    fdr_quantile : {"normal", "t", "calibrated"}
        Upper quantile of the FDR thresholds: standard normal (METHOD.md), Student-t with
        m - 1 degrees of freedom, or the normal one scaled to a false-alarm rate q under a
        Student-t null fitted to the frame (docs/detector.md; needs coefficients "inside").
    coefficients : {"inside", "all"}
        Only details whose support lies inside the real samples, or all (the paper's
        literal reading; see METHOD.md 3.3).
    """

    method: str = "step"
    level: float = LEVEL
    fit: str = "linear"
    floor_factor: float = FLOOR_FACTOR
    spike_k: float = SPIKE_K
    max_spikes: int = MAX_SPIKES
    q: float = 0.025
    sigma: str = "particle"
    fdr_quantile: str = "normal"
    coefficients: str = "inside"

    #: The options only one method reads (``method`` itself is the only one both read).
    METHOD_KEYS: ClassVar[dict[str, tuple[str, ...]]] = {
        "step": ("level", "fit", "floor_factor", "spike_k", "max_spikes"),
        "paper": ("q", "sigma", "fdr_quantile", "coefficients"),
    }

    #: Keys of earlier versions, with why they went (a settings file that has one is
    #: refused with this message, not as an unknown key).
    REMOVED: ClassVar[dict[str, str]] = {
        "backend": "the paper method's detector is always the compiled one (the per-particle "
        "reference gave the same results bit for bit and only the tests use it); delete the "
        "line",
    }

    def unused(self, given: set[str]) -> list[str]:
        """The warning for options of ``given`` (set by the user) that the method ignores.

        Not an error: users switch ``method`` to compare the two with the rest unchanged.
        """
        out = []
        for method, keys in self.METHOD_KEYS.items():
            ignored = [k for k in keys if k in given and method != self.method]
            if ignored:
                out.append(
                    f"[discontinuities] {', '.join(ignored)} "
                    f"{'is' if len(ignored) == 1 else 'are'} read only by method = "
                    f'"{method}"; this run uses method = "{self.method}", which ignores '
                    f"{'it' if len(ignored) == 1 else 'them'}"
                )
        return out

    def validate(self) -> None:
        """Raise :class:`SettingsError` for an option outside its allowed values."""
        choice("discontinuities.method", self.method, METHODS)
        if not 0 < self.level < 1:
            raise SettingsError(f"discontinuities.level must be in (0, 1), got {self.level}")
        choice("discontinuities.fit", self.fit, ("linear", "quadratic"))
        if not self.floor_factor >= 0:
            raise SettingsError(
                f"discontinuities.floor_factor must be >= 0, got {self.floor_factor}"
            )
        if not self.spike_k > 0:
            raise SettingsError(f"discontinuities.spike_k must be > 0, got {self.spike_k}")
        if not (isinstance(self.max_spikes, int) and self.max_spikes >= 0):
            raise SettingsError(
                f"discontinuities.max_spikes must be an integer >= 0, got {self.max_spikes}"
            )
        in_range(
            "discontinuities.q",
            self.q,
            1e-12,
            1.0,
            open_high=True,
            why=" (below, the quantiles of q k / (2m) underflow: 5e-324 gave -inf thresholds)",
        )
        choice("discontinuities.sigma", self.sigma, ("particle", "pooled"))
        choice("discontinuities.fdr_quantile", self.fdr_quantile, ("normal", "t", "calibrated"))
        choice("discontinuities.coefficients", self.coefficients, ("inside", "all"))
        if self.fdr_quantile == "calibrated" and self.coefficients != "inside":
            raise SettingsError(
                "discontinuities.fdr_quantile 'calibrated' needs coefficients 'inside' "
                f"(it models the inside coefficients only); got '{self.coefficients}'"
            )


#: The per-part quantiles of sigma, threshold and sequence length in the summary.
QUANTILES = {"median": 50, "p90": 90}
#: Bands of the sequence length L (lower edges; each band ends below the next edge): the
#: padded lengths 16, 32, ..., 256 and beyond.
BAND_EDGES = (8, 16, 32, 64, 128, 256)
#: Regions of the per-region flag rates (METHOD.md 3.0).
REGIONS = ("wall", "surface", "interior")


def _band_names() -> list[str]:
    """``L8_15``, ``L16_31``, ..., ``L256_up``: the names of :data:`BAND_EDGES`."""
    ends = [f"{hi - 1}" for hi in BAND_EDGES[1:]] + ["up"]
    return [f"L{lo}_{end}" for lo, end in zip(BAND_EDGES, ends, strict=True)]


BANDS = tuple(_band_names())


def near_boundary(neigh, ptype: np.ndarray) -> np.ndarray:
    """Mask of the centres with at least one non-fluid neighbour within 2h (region ``wall``).

    One ``logical_or.reduceat`` over the rows that have neighbours (a row without any is
    not ``wall``), not a row-index ``repeat`` and a weighted ``bincount`` (the two timed:
    docs/performance.md).
    """
    offsets = np.asarray(neigh.offsets)
    other = np.asarray(ptype)[neigh.indices] != FLUID
    wall = np.zeros(offsets.size - 1, dtype=bool)
    rows = np.flatnonzero(offsets[1:] > offsets[:-1])
    if rows.size:  # strictly increasing starts: each segment is one row's entries
        wall[rows] = np.logical_or.reduceat(other, offsets[rows])
    return wall


def near_boundary_reference(neigh, ptype: np.ndarray) -> np.ndarray:
    """:func:`near_boundary` the obvious way, one row at a time (tests only)."""
    ptype = np.asarray(ptype)
    wall = np.zeros(neigh.offsets.size - 1, dtype=bool)
    for c in range(wall.size):  # reference implementation: loop over particles on purpose
        wall[c] = bool(
            np.any(ptype[neigh.indices[neigh.offsets[c] : neigh.offsets[c + 1]]] != FLUID)
        )
    return wall


def surface_mask(lengths: np.ndarray, wall: np.ndarray) -> np.ndarray:
    """Region ``surface`` (METHOD.md 3.0): not wall and ``L < 0.75 x`` the median ``L``."""
    lengths = np.asarray(lengths)
    if lengths.size == 0:
        return np.zeros(0, dtype=bool)
    return ~wall & (lengths < SURFACE_FRACTION * np.median(lengths))


def region_band_stats(flagged: np.ndarray, lengths: np.ndarray, wall: np.ndarray) -> dict:
    """``n_<group>`` and ``pct_disc_<group>`` for every region and length band.

    Parameters
    ----------
    flagged : ndarray of bool
        Particles with at least one discontinuity.
    lengths : ndarray of int
        Their sequence lengths ``L``.
    wall : ndarray of bool
        Region ``wall`` (:func:`near_boundary`); the others are ``surface``
        (:func:`surface_mask`) or ``interior``.

    Returns
    -------
    dict
        Counts and percentages (NaN for an empty group).
    """
    band = np.searchsorted(BAND_EDGES, lengths, side="right") - 1  # -1: L < 8
    surface = surface_mask(lengths, wall)
    groups = {"wall": wall, "surface": surface, "interior": ~wall & ~surface}
    groups.update({name: band == i for i, name in enumerate(BANDS)})
    out: dict[str, float | int] = {}
    for name, mask in groups.items():
        count = int(np.count_nonzero(mask))
        out[f"n_{name}"] = count
        out[f"pct_disc_{name}"] = (
            100.0 * np.count_nonzero(flagged & mask) / count if count else float("nan")
        )
    return out


def _null_stats(res) -> dict[str, float]:
    """The calibrated null's fitted ``nu`` and median threshold factor over tested particles."""
    null = res.null
    tested = res.n_coeffs[res.disc_status == 0]
    if null is None or tested.size == 0:
        return {"disc_null_dof": float("nan"), "disc_null_factor": float("nan")}
    keys = np.array(sorted(null.multipliers))
    factors = np.array([null.multipliers[k] for k in keys])
    factor = np.median(factors[np.searchsorted(keys, tested)])
    return {"disc_null_dof": float(null.dof), "disc_null_factor": float(factor)}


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


def join_results(parts: list[DiscontinuityResult]) -> DiscontinuityResult:
    """The detector's results of consecutive blocks of particles as one result.

    Only for options under which each particle's result is its own (per-particle sigma, no
    fitted null): the per-particle arrays are concatenated, the breaks' offsets shifted.
    """
    if len(parts) == 1:
        return parts[0]

    def cat(name: str) -> np.ndarray:
        return np.concatenate([getattr(p, name) for p in parts])

    shift = np.cumsum([0] + [p.breaks.size for p in parts[:-1]])
    offsets = [np.zeros(1, dtype=np.int64)]
    offsets += [p.break_offsets[1:] + s for p, s in zip(parts, shift, strict=True)]
    return DiscontinuityResult(
        seq_len=cat("seq_len"),
        disc_count=cat("disc_count"),
        disc_first=cat("disc_first"),
        disc_sigma=cat("disc_sigma"),
        disc_threshold=cat("disc_threshold"),
        disc_status=cat("disc_status"),
        n_coeffs=cat("n_coeffs"),
        break_offsets=np.concatenate(offsets),
        breaks=cat("breaks"),
        options=parts[0].options,
        null=None,
    )


def join_step(parts: list[StepResult]) -> StepResult:
    """The step detector's results of consecutive blocks as one (each row is its own)."""
    if len(parts) == 1:
        return parts[0]
    names = (
        "seq_len",
        "disc_count",
        "disc_first",
        "disc_sigma",
        "disc_threshold",
        "disc_status",
        "disc_stat",
        "disc_pvalue",
        "disc_step",
        "disc_spikes",
        "spike",
        "gradient",
        "draws",
    )
    joined = {n: np.concatenate([getattr(p, n) for p in parts]) for n in names}
    return StepResult(**joined, floor=parts[0].floor, options=parts[0].options)


def block_pass(ctx: PartContext):
    """The per-block function of the chosen method: ``(result, wall mask)`` of the block's rows."""
    opts = ctx.settings.discontinuities
    frame = ctx.frame
    if opts.method == "step":
        floor = opts.floor_factor * physical_floor(ctx.constants)

        def step_block(lists, _rows):
            res = detect_step(
                ctx.of_block("sequences", lists),
                lists.offsets,
                lists.displacements,
                frame.ptype[lists.indices] == FLUID,
                level=opts.level,
                fit=opts.fit,
                floor=floor,
                spike_k=opts.spike_k,
                max_spikes=opts.max_spikes,
                permutations=max(PERMUTATIONS, int(np.ceil(1.0 / opts.level - 1e-9)) - 1),
            )
            return res, near_boundary(lists, frame.ptype)

        return step_block
    detect = PAPER_DETECTOR

    def paper_block(lists, _rows):
        res = detect(
            ctx.of_block("sequences", lists),
            lists.offsets,
            q=opts.q,
            sigma=opts.sigma,
            fdr_quantile=opts.fdr_quantile,
            coefficients=opts.coefficients,
        )
        return res, near_boundary(lists, frame.ptype)

    return paper_block


def _detect(ctx: PartContext, step: bool):
    """The chosen method over the blocks of lists (:func:`block_pass`): (result, wall mask)."""
    parts = ctx.blocks(block_pass(ctx), "discontinuities")
    join = join_step if step else join_results
    return join([p[0] for p in parts]), concat_rows([p[1] for p in parts])


def needs_whole(settings) -> str:
    """The paper method's options that need every sequence of the part at once ("": none).

    One noise level, or one fitted null, over every sequence: refused for a part whose
    lists are in blocks (:attr:`~dsph_post.stages.Stage.whole`).
    """
    opts = settings.discontinuities
    if opts.method != "paper":
        return ""
    if opts.sigma == "pooled":
        return "discontinuities.sigma = 'pooled'"
    if opts.fdr_quantile == "calibrated":
        return "discontinuities.fdr_quantile = 'calibrated'"
    return ""


def run(ctx: PartContext) -> StageOutput:
    """Flag every fluid particle's sequence; per-particle arrays, stats and the flagged table."""
    opts = ctx.settings.discontinuities
    neigh = ctx.results["neighbours"]
    step = opts.method == "step"
    res, wall = _detect(ctx, step)
    frame = ctx.frame
    centres = neigh.centres
    n = frame.n
    n_fluid = res.n
    if step:
        pvalue, size, spikes = res.disc_pvalue, res.disc_step, res.disc_spikes
    else:
        pvalue = size = np.full(n_fluid, np.nan)
        spikes = np.zeros(n_fluid, dtype=np.int64)
    arrays = {
        "seq_len": fluid_fill(n, centres, res.seq_len.astype(np.int32), -1),
        "disc_count": fluid_fill(n, centres, res.disc_count.astype(np.int32), -1),
        "disc_first": fluid_fill(n, centres, res.disc_first.astype(np.int32), -1),
        "disc_sigma": fluid_fill(n, centres, res.disc_sigma.astype(np.float64), np.nan),
        "disc_threshold": fluid_fill(n, centres, res.disc_threshold.astype(np.float64), np.nan),
        "disc_status": fluid_fill(n, centres, res.disc_status.astype(np.int8), NOT_FLUID),
        "disc_pvalue": fluid_fill(n, centres, pvalue.astype(np.float64), np.nan),
        "disc_step": fluid_fill(n, centres, size.astype(np.float64), np.nan),
        "disc_spikes": fluid_fill(n, centres, spikes.astype(np.int32), -1),
    }
    flagged = res.flagged
    stats: dict[str, float | int | str] = {
        "disc_method": opts.method,
        "n_disc": int(np.count_nonzero(flagged)),
        "pct_disc": 100.0 * float(np.mean(flagged)) if n_fluid else float("nan"),
        "disc_breaks_total": int(res.breaks.size),
        "n_spikes": int(spikes.sum()),
        "n_disc_spiked": int(np.count_nonzero(spikes)),
        "disc_floor": float(res.floor) if step else float("nan"),
    }
    for name, count in res.status_counts().items():
        stats[f"n_{name}"] = count
    stats.update(quantile_stats(res.disc_sigma, "disc_sigma", QUANTILES))
    stats.update(quantile_stats(res.disc_threshold, "disc_threshold", QUANTILES))
    stats.update(quantile_stats(res.seq_len[res.seq_len > 0].astype(float), "seq_len", QUANTILES))
    stats.update(region_band_stats(flagged, res.seq_len, wall))
    stats.update(
        _null_stats(res)
        if not step
        else dict.fromkeys(("disc_null_dof", "disc_null_factor"), float("nan"))
    )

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
    if step:
        table["disc_pvalue"] = res.disc_pvalue[rows]
        table["disc_step"] = res.disc_step[rows]
        table["disc_spikes"] = res.disc_spikes[rows]
    for k, column in enumerate(_break_columns(res, rows), start=1):
        table[f"break_{k}"] = column
    return StageOutput(result=res, arrays=arrays, stats=stats, tables={"flagged": table})


def _flagged(arrays: dict[str, np.ndarray]) -> np.ndarray:
    """A part's flag for the particles followed across parts: ``disc_count >= 1``."""
    return np.asarray(arrays["disc_count"]) >= 1


#: Colours of the detector's status codes 0-3 in viewers (``paraview``).
_STATUS_RGB = ((0.30, 0.69, 0.29), (1.0, 0.50, 0.0), (0.60, 0.31, 0.64), (0.89, 0.10, 0.11))


def _closing(rows: list[dict]) -> list[str]:
    """The closing line's flag rate (median over parts) and the detector that flagged them."""
    value = median_over_parts(rows, "pct_disc")
    if not math.isfinite(value):
        return []
    methods = sorted({str(r["disc_method"]) for r in rows if r.get("disc_method")})
    method = f" (method {'/'.join(methods)})" if methods else ""
    return [f"{value:.1f}% of fluid particles flagged{method}"]


STAGE = Stage(
    name="discontinuities",
    needs=("sequences",),
    arrays=(
        "seq_len",
        "disc_count",
        "disc_first",
        "disc_sigma",
        "disc_threshold",
        "disc_status",
        "disc_pvalue",
        "disc_step",
        "disc_spikes",
    ),
    run=run,
    block_pass=block_pass,
    whole=needs_whole,
    options=DiscontinuityOptions,
    thresholds=(("flagged", "disc_count", 1.0, None),),
    labels=tuple(
        ("disc_status", code, text, rgb)
        for code, text, rgb in (
            (-1, "not fluid", (0.6, 0.6, 0.6)),
            *((c, STATUS_NAMES[c], rgb) for c, rgb in zip(STATUS_NAMES, _STATUS_RGB, strict=True)),
        )
    ),
    closing=(_closing,),
    track=(
        TrackField(
            "disc",
            ("disc_count",),
            _flagged,
            "count",
            "disc_parts",
            vtp=True,
            longest_run="longest_disc_run",
            required=True,
        ),
    ),
    stats=(
        "disc_method",
        "n_disc",
        "pct_disc",
        "disc_breaks_total",
        "n_spikes",
        "n_disc_spiked",
        "disc_floor",
        *(f"n_{name}" for name in STATUS_NAMES.values()),
        *(f"{v}_{p}" for v in ("disc_sigma", "disc_threshold", "seq_len") for p in QUANTILES),
        *(f"{k}_{g}" for g in REGIONS + BANDS for k in ("n", "pct_disc")),
        "disc_null_dof",
        "disc_null_factor",
    ),
    doc="a step along each sequence: CUSUM against its own permutation null (method step) "
    "or coif1 DWT + FDR (method paper); status codes "
    + ", ".join(f"{c} {n}" for c, n in STATUS_NAMES.items())
    + f", {NOT_FLUID} not fluid",
)
