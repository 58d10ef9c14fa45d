"""Stage ``movement`` (METHOD.md section 6; paper 2.3, 3.3): what segmentwise smoothing moves.

For the selected particles (a discontinuous sequence and coherent vorticity, the paper's
choice; option: every particle with a discontinuity) the full acceleration of paper eqn 1
(``acc``, computed for every fluid particle) is compared with the segmentwise one
(``acc_segment``: the same sum over segment 1 only, the kernel rescaled to ``h1``). The
movement change over the time to the next part is ``delta = 0.5 |a1 - a| dt^2``; the
reference movement ``D`` is the particle's displacement to the next part, matched by Idp
(``|v| dt`` when the particle is gone, or for the run's last part, whose dt is the previous
interval), and ``movement_rel = delta / D``. Regions split the fluid at a height (default the
median z of the frame's fluid): 0 lower, 1 upper.

Arrays: a particle without a discontinuity has ``acc_segment = acc`` and ``movement_delta =
movement_rel = 0`` exactly (segment 1 is its whole neighbourhood; the segmentwise sum is
never computed for it); a discontinuous particle that is not selected has NaN (not
computed); ``region`` is -1 for every particle that is not selected. The histograms
(``<case>_NNNN_movement_hist.csv``) count the selected particles' delta per region over
``[0, p99]`` and the tail ``[p90, max]`` of the part's delta (``hist_range = "data"``, the
default) or the paper's ``[0, hist_max]`` and ``[hist_max / 2, hist_max]``
(``hist_range = "fixed"``), plus an overflow row.

**Control** (METHOD.md section 6): cutting any sequence and rescaling the kernel changes the
acceleration whether or not there is a discontinuity, so every part also runs the same
segmentwise computation on a control: for each selected particle one unflagged particle
(``disc_count = 0``) of the same region and sequence-length band (:func:`length_band`),
drawn at random (``control_seed``), cut at the same relative rank
(:func:`control_particles`). The summary has the control's quantiles and, per region, the
medians of delta and of the relative change for both and their ratio (selected / control).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any

import numpy as np
import pandas as pd

from ..checks import choice, in_range
from ..detector.step import segment_lists
from ..errors import InputError
from ..frame import FLUID, local_origin
from ..sph.operators import SEGMENT_NORMS, acceleration, segment_acceleration
from . import (
    PartContext,
    Stage,
    StageOutput,
    TrackField,
    fluid_fill,
    median_over_parts,
    quantile_stats,
    sorted_percentiles,
)
from .neighbours import NeighbourBlocks, concat_rows, each_block

#: ``region`` codes.
LOWER, UPPER, NOT_SELECTED = 0, 1, -1
REGION_NAMES = {LOWER: "lower", UPPER: "upper"}
#: Per-part quantiles of delta and of the relative change in the summary.
QUANTILES = {"median": 50, "p90": 90, "p99": 99, "max": 100}


@dataclass
class MovementOptions:
    """Section ``[movement]``.

    Attributes
    ----------
    select : {"coherent", "discontinuous"}
        ``disc_count >= 1`` and coherent (paper), or every particle with a discontinuity.
    next_part : {"any", "same_series"}
        The reference movement and dt go to the next part of any series of the run (the
        closest in time: PartVTK's part 11 after bi4 part 10), or of the primary series
        only (bi4 part 20).
    segment_norm : {"analytic", "shepard"}
        The rescaled kernel keeps its analytic normalisation, or is also divided by the
        Shepard sum over segment 1.
    alpha : float
        Artificial viscosity alpha; negative (the default): the case's ``Visco``.
    tensile : bool
        The cubic spline's tensile correction (cubic kernel only).
    split : {"median", "height"}
        Where the lower region ends: the median z of the frame's fluid (default), or
        ``split_height``.
    split_height : float
        Height [m] between the lower and the upper region when ``split = "height"``.
    hist_max : float
        Upper end [m] of the delta histograms when ``hist_range = "fixed"`` (the paper's
        2e-4 m); the tail histogram then covers [hist_max / 2, hist_max].
    bins : int
        Bins of each histogram.
    hist_range : {"data", "fixed"}
        ``"data"`` (default): the histogram covers [0, p99] of the part's delta and the tail
        [p90, max] (the real tail); ``"fixed"``: [0, hist_max] and [hist_max / 2, hist_max]
        (the paper's figs 8, 9 with the default hist_max).
    control_seed : int
        Seed of the control's random draw (METHOD.md section 6, Control).
    """

    select: str = "coherent"
    next_part: str = "any"
    segment_norm: str = "analytic"
    alpha: float = -1.0
    tensile: bool = False
    split: str = "median"
    split_height: float = 0.0
    hist_max: float = 2e-4
    bins: int = 40
    hist_range: str = "data"
    control_seed: int = 0

    #: The most bins (a part's table then holds 40,004 rows, docs/reliability.md).
    MAX_BINS = 10_000
    #: The largest ``alpha`` (cases use 0.01-0.1; beyond, viscosity swamps eqn 1).
    ALPHA_MAX = 1e3
    #: The smallest ``hist_max`` [m] (5e-324 gave numpy's "too many bins" after computing).
    HIST_MAX_MIN = 1e-30

    def validate(self) -> None:
        """Raise :class:`SettingsError` for an option outside its allowed values."""
        choice("movement.select", self.select, ("coherent", "discontinuous"))
        choice("movement.next_part", self.next_part, ("any", "same_series"))
        choice("movement.split", self.split, ("median", "height"))
        choice("movement.segment_norm", self.segment_norm, SEGMENT_NORMS)
        choice("movement.hist_range", self.hist_range, ("data", "fixed"))
        in_range("movement.alpha", self.alpha, None, self.ALPHA_MAX)
        in_range("movement.split_height", self.split_height)
        in_range(
            "movement.hist_max",
            self.hist_max,
            self.HIST_MAX_MIN,
            why=" m (below, the tail histogram's bins are not representable)",
        )
        in_range(
            "movement.bins",
            self.bins,
            1,
            self.MAX_BINS,
            why=" (each part writes 4 histograms of bins + 1 rows; docs/outputs.md)",
        )
        in_range("movement.control_seed", self.control_seed, 0, 2**63 - 1)


def _min_image(d: np.ndarray, periodic, dim: int) -> np.ndarray:
    """Displacements ``d`` (n, 3) folded through the period vectors to their shortest image."""
    cols = [0, 2] if dim == 2 else [0, 1, 2]
    for vec in periodic:
        p = np.zeros(3)
        p[cols] = np.asarray(vec, dtype=np.float64)[cols]
        for sign in (-1.0, 1.0):
            cand = d + sign * p
            shorter = np.einsum("ij,ij->i", cand, cand) < np.einsum("ij,ij->i", d, d)
            d = np.where(shorter[:, None], cand, d)
    return d


def reference_movement(ctx: PartContext, centres: np.ndarray, dt: float, nxt) -> np.ndarray:
    """``D_i = |x_i(next) - x_i|`` matched by Idp; ``|v_i| dt`` where it is gone (or no next)."""
    frame, const = ctx.frame, ctx.constants
    speed = np.sqrt(np.einsum("ij,ij->i", frame.vel[centres], frame.vel[centres])) * dt
    if nxt is None:
        return speed
    idp_next, pos_next = nxt
    where = np.searchsorted(idp_next, frame.idp[centres])
    where = np.minimum(where, max(idp_next.size - 1, 0))
    found = idp_next.size > 0
    found = (idp_next[where] == frame.idp[centres]) if found else np.zeros(centres.size, bool)
    d = np.zeros((centres.size, 3))
    d[found] = pos_next[where[found]] - frame.pos[centres[found]]
    if const.dim == 2:
        d[:, 1] = 0.0  # a 2D run lives in the x-z plane: y is ignored, as by the neighbours
    d = _min_image(d, const.periodic, const.dim)
    out = np.sqrt(np.einsum("ij,ij->i", d, d))
    return np.where(found, out, speed)


#: A next part is said not to follow this part's particles when both statistics of
#: :func:`next_part_misfit` are above these: the median misfit ``|d - v dt|`` over
#: ``|g| dt^2 / 2 + h`` (:data:`NEXT_PART_MISFIT`), and that misfit over the same for a random
#: matching of the same particles (:data:`NEXT_PART_RANDOM`). Measured on every pair of
#: consecutive parts of every shared real run and source (``python -m
#: benchmarks.next_part_check``; the table is in :func:`next_part_note`).
NEXT_PART_MISFIT = 0.5
NEXT_PART_RANDOM = 0.7
#: Fewer matched fluid particles than this: no check (the medians would be noise).
NEXT_PART_MIN_MATCHED = 10


def next_part_misfit(frame, const, dt: float, idp_next, pos_next) -> tuple[float, float] | None:
    """``(misfit, against_random)`` of a next part matched by Idp, or None (too few matched).

    ``d`` is a matched fluid particle's displacement to the next part (y ignored in 2D,
    folded through a periodic domain), ``v`` its velocity in this part. Honest parts move
    about ``v dt``, so ``r = |d - v dt|`` is what the acceleration and the solver's
    shifting add: ``misfit`` is ``median(r) / (|g| dt^2 / 2 + h)``, and ``against_random``
    ``median(r)`` over the same median with the next positions given to the same particles
    in a seeded random order. A next part whose Idp name other particles (permuted,
    relabelled, another run's) is itself a random matching, so ``against_random`` is near
    1; an honest one is far closer than a random matching. ``idp_next`` must be sorted.
    """
    fluid = np.flatnonzero(frame.fluid)
    if idp_next.size == 0 or fluid.size == 0:
        return None
    where = np.minimum(np.searchsorted(idp_next, frame.idp[fluid]), idp_next.size - 1)
    found = idp_next[where] == frame.idp[fluid]
    if np.count_nonzero(found) < NEXT_PART_MIN_MATCHED:
        return None
    rows = fluid[found]
    moved = frame.vel[rows].astype(np.float64) * dt
    at = pos_next[where[found]]
    shuffled = at[np.random.default_rng(0).permutation(rows.size)]

    def median_misfit(pos: np.ndarray) -> float:
        d = pos - frame.pos[rows]
        if const.dim == 2:
            d[:, 1] = 0.0  # a 2D run lives in the x-z plane: y is ignored
        r = _min_image(d, const.periodic, const.dim) - moved
        if const.dim == 2:
            r[:, 1] = 0.0
        return float(np.median(np.sqrt(np.einsum("ij,ij->i", r, r))))

    misfit = median_misfit(at)
    scale = 0.5 * float(np.linalg.norm(const.gravity)) * dt * dt + const.h
    random = median_misfit(shuffled)
    return misfit / scale, (misfit / random if random > 0 else 0.0)


def next_part_note(ctx: PartContext, dt: float, nxt, next_part: int | None) -> str:
    """A note when the next part's particles do not follow this part's by Idp ("" if they do).

    The next part's Idp do not name the same particles (a permuted or relabelled part,
    another run's) when the matched fluid particles are far from where their velocity
    takes them, both against what gravity and the smoothing length explain and against a
    random matching (:func:`next_part_misfit`, above :data:`NEXT_PART_MISFIT` and
    :data:`NEXT_PART_RANDOM`); the reference movement ``D`` then means nothing: said,
    since the result would otherwise be silently wrong. A next part too far in time for
    the test (a misfit within ``|g| dt^2 / 2``) is not said.

    Measured on every pair of a part and the next part ``movement`` reads for it (both
    ``next_part`` modes) of every shared real run, under every source it offers (``python
    -m benchmarks.next_part_check``, 17 s). "wrong": the next part's positions permuted,
    reversed or rotated by half over its Idp; "other": another case's part of the same
    dimension instead (the pendulum's and the v5.2 part for 3D). Honest maximum, wrong and
    other minimum:

    ============================  ==============  =====  ======  =====  =====  =======  =====  =====
    run                           source          pairs  misfit               random
    ----------------------------  --------------  -----  --------------------  ---------------------
    ..                            ..              ..     honest  wrong  other  honest   wrong  other
    ============================  ==============  =====  ======  =====  =====  =======  =====  =====
    v5.0 CaseOpenFtMove (period)  bi4             20     0.0044  30.2   33.6   0.00014  0.994  1.02
    v5.0 CaseOpenFtMove (period)  partvtk         20     0.0044  29.7   33.6   0.00014  0.961  1.02
    v5.4 CaseDambreak3D           bi4             3      0.217   1.76   3.42   0.160    0.978  0.943
    v5.4 Sloshing dp 0.002        bi4             7      0.101   5.23   41     0.020    0.980  1.00
    v5.4 Sloshing dp 0.004        bi4 (default)   20     0.141   1.19   5.62   0.085    0.970  0.959
    v5.4 Sloshing dp 0.004        partvtk         100    0.141   30.7   161    0.0038   0.967  0.963
    v5.4 Sloshing dp 0.004        partcsv         4      0.141   0.054  0.264  0.622    0.971  0.988
    ============================  ==============  =====  ======  =====  =====  =======  =====  =====

    So no honest pair is said (at most 0.23 times a threshold, the 3D part 0 whose fluid
    starts to fall), and every wrong or other one is (at least 1.35 times both), but for
    the partcsv parts 0, 50 and 100 of the dp 0.004 tank: 1 s apart, a particle can be
    anywhere in the tank, and no test can tell (8 of their 16 wrong pairs not said). The
    shared runs have no solver VTK or CSV series (``-sv:vtk``); their PartVTK CSV is the
    partcsv row. The test before (median ``|d| / (|v| dt + |g| dt^2/2 + h)`` above 0.5)
    said honest parts: 0.502-0.527 on PartVTK parts 67-76 of the dp 0.004 tank, 0.524 on
    its bi4 part 70 (particles moving about their velocity make it approach 1), against
    1.03 on a wrong bi4 pair.
    """
    frame, const = ctx.frame, ctx.constants
    if nxt is None or not (math.isfinite(dt) and dt > 0):
        return ""
    stats = next_part_misfit(frame, const, dt, *nxt)
    if stats is None:
        return ""
    misfit, random = stats
    if misfit <= NEXT_PART_MISFIT or random <= NEXT_PART_RANDOM:
        return ""
    return (
        f"movement of part {frame.part}: the particles of next part {next_part} are not where "
        f"this part's velocities take them (median |d - v dt| {misfit:.3g} x (|g| dt^2/2 + h), "
        f"{random:.2f} x a random matching's; at most {NEXT_PART_MISFIT} and "
        f"{NEXT_PART_RANDOM} in a run): its Idp do not follow the particles (a permuted or "
        "relabelled part, or another run's?), so movement_rel is meaningless"
    )


def histogram_ranges(delta: np.ndarray, opts: MovementOptions) -> dict[str, tuple]:
    """``{"all": (lo, hi), "tail": (lo, hi)}`` of the delta histograms.

    ``hist_range = "fixed"``: [0, hist_max] and [hist_max / 2, hist_max] (the paper's);
    ``"data"``: [0, p99] and [p90, max] of the finite ``delta`` (both ``(0, 0)`` without
    data; a zero-width range is widened to hold its one value).
    """
    if opts.hist_range == "fixed":
        return {"all": (0.0, opts.hist_max), "tail": (opts.hist_max / 2, opts.hist_max)}
    values = delta[np.isfinite(delta)]
    if values.size == 0:
        return {"all": (0.0, 0.0), "tail": (0.0, 0.0)}
    p90, p99, top = (float(v) for v in sorted_percentiles(np.sort(values), [90, 99, 100]))
    return {"all": (0.0, p99), "tail": (p90, top)}


def _histograms(delta, region, opts: MovementOptions) -> pd.DataFrame:
    """The table of the delta histograms: ``bins`` rows and an overflow row a histogram."""
    names, kinds, los, his, counts = [], [], [], [], []
    ranges = histogram_ranges(delta, opts)
    rows = opts.bins + 1
    for code, name in REGION_NAMES.items():
        values = delta[(region == code) & ~np.isnan(delta)]  # an infinite one: overflow
        for kind, (lo, hi) in ranges.items():
            if hi <= lo:  # no data, or one value: a range that holds it
                hi = lo + max(abs(lo), 1e-300)
            count, edges = np.histogram(values, bins=opts.bins, range=(lo, hi))
            names += [name] * rows
            kinds += [kind] * rows
            # the overflow bin, so every selected particle is counted once per histogram
            los.append(np.append(edges[:-1], hi))
            his.append(np.append(edges[1:], np.inf))
            counts.append(np.append(count, np.count_nonzero(values > hi)).astype(np.int64))
    return pd.DataFrame(
        {
            "region": np.array(names, dtype=object),
            "histogram": np.array(kinds, dtype=object),
            "delta_lo": np.concatenate(los),
            "delta_hi": np.concatenate(his),
            "count": np.concatenate(counts),
        }
    )


def length_band(seq_len: np.ndarray) -> np.ndarray:
    """Sequence-length band of each particle: bands a factor 1.2 wide (``floor(log_1.2 L)``).

    The control draws its particles from the selected one's band (METHOD.md section 6):
    about 19 neighbours in 2D fall in the band 16-19 or 19-23, about 160 in 3D in a band
    of width about 30. ``L < 1`` gets band -1.
    """
    seq_len = np.asarray(seq_len, dtype=np.float64)
    with np.errstate(divide="ignore"):
        band = np.floor(np.log(np.maximum(seq_len, 1e-300)) / math.log(BAND_FACTOR))
    return np.where(seq_len >= 1, band, -1).astype(np.int64)


#: Width (a factor) of a sequence-length band of the control.
BAND_FACTOR = 1.2


def control_particles(
    selected: np.ndarray,
    pool: np.ndarray,
    region: np.ndarray,
    seq_len: np.ndarray,
    disc_first: np.ndarray,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The movement control of METHOD.md section 6 (vectorised, seeded).

    For each selected row, a distinct row of ``pool`` (unflagged particles) of the same
    ``region`` and sequence-length band (:func:`length_band`), drawn at random; its
    sequence is cut at the selected one's relative rank, ``k = round(disc_first / L *
    L_control)`` within ``1 .. L_control - 1``. A group with fewer candidates than selected
    particles matches as many as it has (drawn at random).

    Parameters
    ----------
    selected : ndarray of int
        Centre rows of the selected particles.
    pool : ndarray of bool, shape (n_rows,)
        Rows that may be a control (unflagged, with a sequence of at least 2).
    region, seq_len, disc_first : ndarray, shape (n_rows,)
        Per centre row: region code, sequence length, segment-1 length.
    seed : int
        Seed of the draw.

    Returns
    -------
    control : ndarray of int
        The control rows (distinct, all in ``pool``).
    cut : ndarray of int
        Their segment-1 lengths.
    matched : ndarray of int
        For each control, the index into ``selected`` of the particle it controls.
    """
    selected = np.asarray(selected, dtype=np.int64)
    seq_len = np.asarray(seq_len, dtype=np.int64)
    band = length_band(seq_len)
    region = np.asarray(region, dtype=np.int64)
    key = region * (1 << 32) + band
    # the same order as key's, as small integers (region first, then band)
    width = int(band.max()) - int(band.min()) + 1 if band.size else 1
    group = (region - (int(region.min()) if region.size else 0)) * width
    group += band - (int(band.min()) if band.size else 0)
    rng = np.random.default_rng(seed)
    cand = np.flatnonzero(pool & (seq_len >= 2))
    cand = cand[_order(key[cand], group[cand], rng.random(cand.size))]
    ckey = key[cand]
    skey = key[selected]
    sorder = _order(skey, group[selected], rng.random(selected.size))
    sk = skey[sorder]
    # rank of each selected particle within its group (groups are contiguous in sk)
    first = np.searchsorted(sk, sk, side="left")
    rank = np.arange(sk.size) - first
    lo = np.searchsorted(ckey, sk, side="left")
    hi = np.searchsorted(ckey, sk, side="right")
    ok = rank < hi - lo
    matched = sorder[ok]
    control = cand[lo[ok] + rank[ok]]
    sel = selected[matched]
    rel = disc_first[sel] / np.maximum(seq_len[sel], 1)
    cut = np.clip(np.rint(rel * seq_len[control]), 1, seq_len[control] - 1).astype(np.int64)
    return control, cut, matched


def _order(key: np.ndarray, group: np.ndarray, draw: np.ndarray) -> np.ndarray:
    """``np.lexsort((draw, key))``: by ``key``, then ``draw``, then index; the same indices.

    ``group``: small non-negative integers in the order of ``key`` (the region and length
    band of :func:`control_particles`, whose ``key`` spreads them 2**32 apart). ``draw`` is
    sorted first (a quicksort, or a stable sort when two draws are equal, which orders
    them by index as lexsort does), then the groups by numpy's stable radix sort of 16-bit
    integers, where lexsort makes two general sorts (docs/performance.md).
    """
    if key.size == 0 or int(group.max()) >= 2**15 or int(group.min()) < 0:
        return np.lexsort((draw, key))
    first = np.argsort(draw)
    ordered = draw[first]
    if np.any(ordered[1:] == ordered[:-1]):
        first = np.argsort(draw, kind="stable")
    return first[np.argsort(group.astype(np.int16)[first], kind="stable")]


def control_particles_reference(selected, pool, region, seq_len, disc_first) -> dict:
    """The candidates of each selected particle, with a loop (reference for the tests).

    Returns ``{index into selected: (candidate rows, cut for each candidate)}``.
    """
    band = length_band(seq_len)
    out = {}
    for s, row in enumerate(np.asarray(selected).tolist()):  # reference: loop on purpose
        cands, cuts = [], []
        for j in range(len(pool)):
            if pool[j] and seq_len[j] >= 2 and region[j] == region[row] and band[j] == band[row]:
                k = int(np.rint(disc_first[row] / seq_len[row] * seq_len[j]))
                cands.append(j)
                cuts.append(min(max(k, 1), int(seq_len[j]) - 1))
        out[s] = (cands, cuts)
    return out


#: Relative difference of two parts' dt within which they are one dt (:func:`dt_groups`).
#: DualSPHysics writes a part at the first solver step past each output time, so a part is
#: late by up to one step and two intervals of one series differ by up to two steps: on
#: CaseOpenFtMove (110 steps an interval of 0.01 s, Run.out) the 20 intervals span
#: 0.009915-0.010081 s, 1.7% (the last is 1.05% off the first, which 1% split off); on the
#: dp 0.002 tank 0.01%. 5% holds that jitter down to 40 steps an output interval, and stays
#: far below the factor (2, 10) between two output series.
DT_RTOL = 0.05


def dt_groups(rows: dict[int, dict]) -> dict[float, list[int]]:
    """Parts grouped by their movement dt (``movement_dt`` of the summary row), each sorted.

    Parts whose dt differ are never pooled (METHOD.md section 6: delta grows with dt^2 and
    D with dt); dts within ``DT_RTOL`` (5%) of a group's smallest are that group:
    DualSPHysics writes a part at the first solver step past each output time, so the
    intervals of one output series differ by up to a step (0.099994-0.100012 s on the dp
    0.002 tank), while two series differ by a factor (0.02 and 0.2 s). A part without a
    finite dt is left out. The groups, in increasing dt, are keyed by their median dt, and
    neither they nor their keys depend on the order of ``rows`` (a ``-j 2`` batch's parts
    come in the order they finish).
    """
    dts = {}
    for n, row in rows.items():
        dt = row.get("movement_dt")
        if isinstance(dt, int | float) and math.isfinite(dt) and dt > 0:
            dts[n] = float(dt)
    groups: list[list[int]] = []
    for n in sorted(dts, key=lambda k: (dts[k], k)):
        if groups and dts[n] - dts[groups[-1][0]] <= DT_RTOL * dts[groups[-1][0]]:
            groups[-1].append(n)
        else:
            groups.append([n])
    return {float(np.median([dts[n] for n in g])): sorted(g) for g in groups}


def _median(values: np.ndarray) -> float:
    return quantile_stats(values, "q", {"median": 50})["q_median"]


def _ratio(a: float, b: float) -> float:
    return a / b if math.isfinite(a) and math.isfinite(b) and b > 0 else math.nan


def _not_computed(ctx: PartContext) -> StageOutput:
    """NaN arrays (region -1) and NaN statistics: a part whose movement has no time scale."""
    n = ctx.frame.n
    arrays = {
        "acc": np.full((n, 3), np.nan),
        "acc_segment": np.full((n, 3), np.nan),
        "movement_delta": np.full(n, np.nan),
        "movement_rel": np.full(n, np.nan),
        "region": np.full(n, NOT_SELECTED, dtype=np.int8),
    }
    return StageOutput(arrays=arrays, stats={"n_selected": 0})


def _time_step(ctx: PartContext, timeline, same: bool):
    """``(dt, next part or None, its (idp, pos) or None)``; ``dt`` NaN when there is none.

    The next part gives dt and the reference movement; when it cannot be read, D falls back
    to ``|v| dt``; without a usable next part (the run's last, or its time unknown) dt is
    the previous interval. Every fallback is a note on the part, never a failed part: the
    other stages' results of this part stand.
    """
    frame = ctx.frame
    nxt_part = timeline.adjacent(+1, same)
    dt, nxt = math.nan, None
    if nxt_part is not None:
        dt = timeline.time(nxt_part) - frame.time
        if math.isfinite(dt) and dt > 0:
            try:
                nxt = timeline.positions(nxt_part)
            except InputError as exc:
                frame.notes.append(
                    f"movement of part {frame.part}: next part {nxt_part} unreadable ({exc}); "
                    "reference movement |v| dt"
                )
            return dt, nxt_part, nxt
        frame.notes.append(
            f"movement of part {frame.part}: next part {nxt_part} has no usable time "
            f"(dt = {dt!r} s); the previous interval and |v| dt are used"
        )
    prev = timeline.adjacent(-1, same)
    if prev is None and nxt_part is None:
        frame.notes.append(
            f"movement not computed for part {frame.part}: the run has no other part "
            "(it needs the time to the next part)"
        )
        return math.nan, None, None
    if prev is not None:
        dt = frame.time - timeline.time(prev)
    if not (math.isfinite(dt) and dt > 0):
        frame.notes.append(
            f"movement not computed for part {frame.part}: no usable time step to an "
            f"adjacent part (t = {frame.time!r} s; part times must increase)"
        )
        return math.nan, None, None
    return dt, None, None


def momentum_inputs(ctx: PartContext, opts: MovementOptions | None = None) -> dict[str, Any]:
    """The keyword arguments of both accelerations (sph/operators.py) for this part.

    Fields and particle types of the frame, the kernel, the case's constants, ``alpha``
    (the case's ``Visco`` when ``opts.alpha`` is negative) and ``opts.tensile``; ``opts``
    defaults to the section's defaults.
    """
    opts = opts or MovementOptions()
    frame, const = ctx.frame, ctx.constants
    return dict(
        vel=frame.vel,
        press=frame.press,
        mass=frame.mass,
        rho=frame.rho,
        boundary=frame.ptype != FLUID,
        kernel=ctx.results["kernel"],
        cs0=const.cs0,
        alpha=const.visco if opts.alpha < 0 else opts.alpha,
        visco_bound_factor=const.visco_bound_factor,
        gravity=const.gravity,
        tensile=opts.tensile,
    )


def segment_rows(lists, list_rows: np.ndarray, disc, rows: np.ndarray, first: np.ndarray):
    """Segment 1 of the part's rows ``rows`` without its spikes, and the entry after it.

    ``lists`` holds the rows at ``list_rows`` (the part's lists, or those of ``rows``
    searched again), ``first`` their cuts (neighbours in segment 1, spikes counted).
    Returns lists of the cut's entries and the first one after it, the spikes dropped
    (:func:`~dsph_post.detector.step.segment_lists`: a spike is excluded from the sums,
    never the cut), and the cuts counted without spikes: what
    :func:`~dsph_post.sph.operators.segment_acceleration` reads of a row, so the same
    ``h1`` and sums bit for bit as on the rows' whole spike-free lists
    (:func:`segment_rows_reference`), in one compiled pass over the few entries needed
    (:func:`~dsph_post.sph._numba_sums.segment_entries`) instead of copying the rows'
    whole lists and then dropping the spikes. A row whose segment has no entry after it
    takes the reference, whose ``segment_h`` raises its error.
    """
    from ..sph import _numba_sums
    from ..sph._compiled import call

    first = np.asarray(first)
    spike = getattr(disc, "spike", None)
    starts = np.zeros(disc.seq_len.size + 1, dtype=np.int64)
    np.cumsum(disc.seq_len, out=starts[1:])
    entries, offsets, cut, bad = call(
        _numba_sums.segment_entries, lists.offsets, np.asarray(list_rows, dtype=np.int64),
        np.zeros(0, bool) if spike is None else spike, starts[rows],
        first.astype(np.int64), spike is not None,
    )  # fmt: skip
    if bad >= 0:
        return segment_rows_reference(lists, list_rows, disc, rows, first)
    disp = lists.displacements
    out = type(lists)(
        offsets, lists.indices[entries], lists.distances[entries], lists.centres[list_rows],
        lists.support, None if disp is None else disp[entries],
    )  # fmt: skip
    return out, cut.astype(first.dtype)


def segment_rows_reference(lists, list_rows, disc, rows, first):
    """:func:`segment_rows` the obvious way: the rows' whole lists, then their spikes dropped."""
    sub = lists.take_rows(np.asarray(list_rows, dtype=np.int64))[0]
    return segment_lists(sub, _rows_result(disc, rows, sub), slice(0, rows.size), first)


def _rows_result(disc, rows: np.ndarray, lists):
    """The detector's result on the centre rows ``rows`` alone, whose lists are ``lists``.

    What :func:`segment_lists` reads of a part's result, for a part made of these rows
    alone (``seq_len``, ``disc_first``, the entries' ``spike``, found from the rows' offsets
    in the part's sequences), so the spike-free segment lists are built for the rows whose
    segmentwise acceleration is computed, not the whole part (the same rows, entries and
    bits: every row is summed on its own).
    """
    spike = getattr(disc, "spike", None)
    if spike is not None:
        starts = np.zeros(disc.seq_len.size + 1, dtype=np.int64)
        np.cumsum(disc.seq_len, out=starts[1:])
        counts = lists.counts
        entry = np.arange(int(counts.sum()), dtype=np.int64)
        entry += np.repeat(starts[rows] - lists.offsets[:-1], counts)
        spike = spike[entry]
    return SimpleNamespace(
        seq_len=disc.seq_len[rows], disc_first=disc.disc_first[rows], spike=spike
    )


def block_pass(ctx: PartContext):
    """The per-block function of the full acceleration of every row (None: no next part)."""
    if ctx.timeline is None:
        return None
    common = momentum_inputs(ctx, ctx.settings.movement)
    h = ctx.constants.h

    def block(lists, _rows):
        return acceleration(lists, h=h, **common)

    return block


def run(ctx: PartContext) -> StageOutput:
    """Full and segmentwise accelerations, the movement change and its statistics."""
    opts = ctx.settings.movement
    frame = ctx.frame
    neigh = ctx.results["neighbours"]
    disc = ctx.results["discontinuities"]
    centres = neigh.centres
    n = frame.n
    timeline = ctx.timeline
    if timeline is None:
        frame.notes.append(
            "movement not computed: a lone frame has no next part (its time and positions); "
            "analyse a run"
        )
        return _not_computed(ctx)
    dt, nxt_part, nxt = _time_step(ctx, timeline, opts.next_part == "same_series")
    if not math.isfinite(dt):
        return _not_computed(ctx)
    note = next_part_note(ctx, dt, nxt, nxt_part)
    if note:
        ctx.frame.notes.append(note)
    common = momentum_inputs(ctx, opts)
    chosen = disc.disc_count >= 1
    if opts.select == "coherent":
        coherent = ctx.results["coherent"].coherent
        chosen &= coherent == 1
    rows = np.flatnonzero(chosen)

    z = frame.pos[centres, 2]
    if opts.split == "median":  # relative to the local origin: the same split wherever the case is
        z0 = float(local_origin(frame.pos)[2])
        split_rel = float(np.median(z - z0))
        upper, split = z - z0 >= split_rel, z0 + split_rel
    else:
        split = opts.split_height
        upper = z >= split
    region_fluid = np.where(upper, UPPER, LOWER).astype(np.int8)

    # the control (METHOD.md section 6): unflagged particles of the same region and
    # sequence-length band, cut at the same relative rank, through the same computation
    control, cut, _ = control_particles(
        rows, disc.disc_count == 0, region_fluid, disc.seq_len, disc.disc_first, opts.control_seed
    )
    first = disc.disc_first.copy()
    first[control] = cut
    computed = chosen.copy()
    computed[control] = True

    acc = concat_rows(ctx.blocks(block_pass(ctx), "movement"))
    every_computed = np.flatnonzero(computed)

    def segment_a1(lists, list_rows: np.ndarray, mine: np.ndarray) -> np.ndarray:
        """The segmentwise acceleration of the computed rows ``mine`` (``list_rows`` of ``lists``).

        Segment 1 and the entry after it, without spikes (segment 1 never holds one).
        """
        seg, cut1 = segment_rows(lists, list_rows, disc, mine, first[mine])
        every = np.arange(mine.size, dtype=np.int64)
        a1, _ = segment_acceleration(
            seg, cut1, rows=every, segment_norm=opts.segment_norm, **common
        )
        return a1

    def segment_block(lists, part: slice):
        """The computed rows ``every_computed[part]``, whose lists ``lists`` are."""
        mine = every_computed[part]
        return segment_a1(lists, np.arange(mine.size, dtype=np.int64), mine)

    if isinstance(neigh, NeighbourBlocks):  # the computed rows searched again, in blocks
        a1_all = concat_rows(each_block(neigh.rows(every_computed), segment_block))
    else:  # read in the part's lists
        a1_all = segment_a1(neigh, every_computed, every_computed)
    is_sel = chosen[every_computed]
    a1, a1_control = a1_all[is_sel], a1_all[~is_sel]  # control rows in increasing order
    control = np.flatnonzero(computed & ~chosen)
    undefined = int(np.count_nonzero(np.isnan(a1[:, 0])))
    if undefined:
        frame.notes.append(
            f"movement of part {frame.part}: {undefined} selected particles have a segment 1 "
            "of neighbours coincident with them (h1 = 0: particles collapsed onto a point); "
            "their segmentwise acceleration and movement change are not computed (NaN)"
        )
    delta_rows = 0.5 * np.sqrt(np.sum((a1 - acc[rows]) ** 2, axis=1)) * dt * dt
    moved = reference_movement(ctx, centres[rows], dt, nxt)
    with np.errstate(divide="ignore", invalid="ignore"):
        rel_rows = np.where(moved > 0, delta_rows / moved, np.nan)
    delta_control = 0.5 * np.sqrt(np.sum((a1_control - acc[control]) ** 2, axis=1)) * dt * dt
    moved_control = reference_movement(ctx, centres[control], dt, nxt)
    with np.errstate(divide="ignore", invalid="ignore"):
        rel_control = np.where(moved_control > 0, delta_control / moved_control, np.nan)

    # No discontinuity: segment 1 is the whole neighbourhood, nothing moves (exactly 0).
    # Discontinuous but not selected: not computed (NaN).
    smooth = disc.disc_count == 0
    delta = np.where(smooth, 0.0, np.nan)
    rel = np.where(smooth, 0.0, np.nan)
    acc_seg = np.where(smooth[:, None], acc, np.nan)
    delta[rows], rel[rows], acc_seg[rows] = delta_rows, rel_rows, a1
    region_sel = np.where(chosen, region_fluid, NOT_SELECTED)

    stats: dict[str, float | int] = {
        "n_selected": int(rows.size),
        "movement_dt": float(dt),
        "movement_next_part": -1 if nxt_part is None else int(nxt_part),
        "split_height": split,
        "n_not_moving": int(np.count_nonzero(moved <= 0)),
        "n_segment_undefined": undefined,
    }
    stats.update(quantile_stats(delta_rows, "delta", QUANTILES))
    stats.update(quantile_stats(rel_rows, "movement_rel", QUANTILES))
    for code, name in REGION_NAMES.items():
        in_region = region_fluid[rows] == code
        stats[f"n_selected_{name}"] = int(np.count_nonzero(in_region))
        stats[f"movement_rel_median_{name}"] = _median(rel_rows[in_region])
    stats["n_control"] = int(control.size)
    stats.update(quantile_stats(delta_control, "control_delta", QUANTILES))
    stats.update(quantile_stats(rel_control, "control_rel", QUANTILES))
    for code, name in REGION_NAMES.items():
        mine, theirs = region_fluid[rows] == code, region_fluid[control] == code
        stats[f"n_control_{name}"] = int(np.count_nonzero(theirs))
        sel_delta, ctl_delta = _median(delta_rows[mine]), _median(delta_control[theirs])
        sel_rel, ctl_rel = _median(rel_rows[mine]), _median(rel_control[theirs])
        stats[f"delta_median_{name}"] = sel_delta
        stats[f"control_delta_median_{name}"] = ctl_delta
        stats[f"delta_ratio_{name}"] = _ratio(sel_delta, ctl_delta)
        stats[f"control_rel_median_{name}"] = ctl_rel
        stats[f"movement_rel_ratio_{name}"] = _ratio(sel_rel, ctl_rel)
    arrays = {
        "acc": fluid_fill(n, centres, acc, np.nan),
        "acc_segment": fluid_fill(n, centres, acc_seg, np.nan),
        "movement_delta": fluid_fill(n, centres, delta, np.nan),
        "movement_rel": fluid_fill(n, centres, rel, np.nan),
        "region": fluid_fill(n, centres, region_sel.astype(np.int8), NOT_SELECTED),
    }
    tables = {"movement_hist": _histograms(delta_rows, region_fluid[rows], opts)}
    result = MovementResult(
        selected=rows, control=control, control_cut=first[control], region=region_fluid
    )
    return StageOutput(result=result, arrays=arrays, stats=stats, tables=tables)


@dataclass
class MovementResult:
    """Centre rows of the selected particles and of their control, and every row's region."""

    selected: np.ndarray
    control: np.ndarray
    control_cut: np.ndarray
    region: np.ndarray


def _selected(arrays: dict[str, np.ndarray]) -> np.ndarray:
    """A part's flag for the particles followed across parts: selected (``region != -1``)."""
    return np.asarray(arrays["region"]) != -1


def _moved(arrays: dict[str, np.ndarray]) -> np.ndarray:
    """A part's movement for the particles followed across parts: 0 where not selected."""
    selected = _selected(arrays)
    delta = np.asarray(arrays["movement_delta"], dtype=np.float64)
    return np.where(selected & np.isfinite(delta), delta, 0.0)


def _closing(rows: list[dict]) -> list[str]:
    """The closing line's movement change: a median per dt, never pooled (METHOD.md 6).

    Delta grows with dt^2 and the movement with dt, so parts of different dt get one phrase
    each, with the median ratio of the selected particles' change to the control's.
    """
    numbered = dict(enumerate(rows))
    phrases = []
    for dt, members in dt_groups(numbered).items():
        mine = [numbered[i] for i in members]
        value = median_over_parts(mine, "movement_rel_median")
        if not math.isfinite(value):
            continue
        ratios = [median_over_parts(mine, f"movement_rel_ratio_{r}") for r in ("lower", "upper")]
        ratio = "/".join("n/a" if not math.isfinite(v) else f"{v:.2f}" for v in ratios)
        phrases.append(
            f"movement change {value:.0%} of the step's movement at dt {dt:.4g} s "
            f"({len(mine)} part{'' if len(mine) == 1 else 's'}; lower/upper {ratio} x the "
            "control's)"
        )
    return phrases


STAGE = Stage(
    name="movement",
    needs=("neighbours", "kernel", "discontinuities", "coherent"),
    arrays=("acc", "acc_segment", "movement_delta", "movement_rel", "region"),
    run=run,
    block_pass=block_pass,
    block_needs=("neighbours", "kernel"),
    options=MovementOptions,
    reads_adjacent=True,
    closing=(_closing,),
    track=(
        TrackField(
            "selected",
            ("region",),
            _selected,
            "count",
            "selected_parts",
        ),
        TrackField(
            "delta", ("region", "movement_delta"), _moved, "sum", "movement_cumulative", vtp=True
        ),
    ),
    stats=(
        "n_selected",
        "movement_dt",
        "movement_next_part",
        "split_height",
        "n_not_moving",
        "n_segment_undefined",
        *(f"delta_{q}" for q in QUANTILES),
        *(f"movement_rel_{q}" for q in QUANTILES),
        *(f"n_selected_{r}" for r in REGION_NAMES.values()),
        *(f"movement_rel_median_{r}" for r in REGION_NAMES.values()),
        "n_control",
        *(f"control_delta_{q}" for q in QUANTILES),
        *(f"control_rel_{q}" for q in QUANTILES),
        *(
            f"{stat}_{r}"
            for r in REGION_NAMES.values()
            for stat in (
                "n_control",
                "delta_median",
                "control_delta_median",
                "delta_ratio",
                "control_rel_median",
                "movement_rel_ratio",
            )
        ),
    ),
    doc="full vs segmentwise acceleration of the selected particles; delta = 0.5 |a1 - a| dt^2",
)
