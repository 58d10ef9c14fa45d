"""The ``step`` discontinuity detector (METHOD.md 3.1; docs/detector.md): a rank test per sequence.

A *break* is a change of level along a particle's distance-ordered sequence ``s_ij``. Per
sequence (fluid particle i, ``L`` neighbours in rank order):

1. **Residuals.** Least squares ``s_ij ~ a + b . r_ij`` (option ``quadratic``: ``+ c
   |r_ij|^2``) over the fluid neighbours, ``e_j`` the residuals in rank order. A linear
   function of the displacement vector is what a smooth pressure field gives over the
   kernel support (the hydrostatic gradient included), and it is nearly orthogonal to a
   function of the distance alone, so it keeps a step along the ranks.
2. **Spikes.** The residuals farther than ``spike_k`` robust scales (``1.4826 MAD``) from
   their median, when there are at most ``max_spikes`` of them: single neighbours far off
   the others (typically a DBC wall particle). They are counted (``disc_spikes``), flagged
   per entry (``spike``), refitted without, and take no part in the test, so a spike is
   never a break and never a cut. The rule looks at the residuals' values only, not at
   their order, so under the order null the kept residuals stay exchangeable.
3. **Statistic.** The Mann-Whitney / Pettitt CUSUM of the mid-ranks ``R_j`` of the kept
   residuals (``L'`` of them): ``U_k = 2 sum_(j<=k) R_j - k (L' + 1)``, standardised by its
   permutation standard deviation ``sqrt(k (L' - k) (L' + 1) / 3)``, maximised over ``k``
   in ``[kmin, L' - kmin]``; the break is the first argmax (``k`` kept neighbours before
   it).
4. **Null.** Under the order null the ranks are a uniform random permutation of ``1..L'``
   whatever the residuals' distribution and scale, so the statistic's null distribution
   depends on ``L'`` alone. It is tabulated once per length by Monte Carlo
   (:data:`NULL_DRAWS` permutations, a fixed generator, :func:`null_table`), kept in
   memory and on disk, and the p-value is ``(1 + #{T_null >= T}) / (NULL_DRAWS + 1)``:
   exact up to the Monte-Carlo error (about 0.001 at a level of 0.01). Ties (mid-ranks)
   make the test conservative.
5. **Flag** when ``p <= level`` (a per-particle test level, not a false-discovery rate)
   and ``|step| >= floor``, the step the mean difference of the kept residuals across the
   break. The floor (METHOD.md 3.1 item 4) is the hydrostatic change over one spacing,
   ``rho0 |g| dp`` in pressure, ``massfluid |g| dp / rho0`` in the units of ``s``
   (:func:`physical_floor`); without the case constants, :func:`data_floor`: the frame's
   median of ``|b| x`` the nearest-neighbour distance, which is the same number in a
   hydrostatic column.

:func:`detect` is the compiled path (:mod:`._numba_step`); :func:`detect_reference` the
plain per-particle loop, for the tests (same flags, breaks and spikes; the continuous
outputs to round-off).
"""

from __future__ import annotations

import hashlib
import logging
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError, SettingsError
from . import FlagCounts

log = logging.getLogger(__name__)

__all__ = [
    "StepResult",
    "detect",
    "detect_reference",
    "null_table",
    "physical_floor",
    "data_floor",
    "LEVEL",
    "NULL_DRAWS",
]

#: Default per-particle test level.
LEVEL = 0.01
#: Monte-Carlo permutations per sequence length of the null table.
NULL_DRAWS = 10000
#: Seed of the null tables (results are deterministic).
NULL_SEED = 2024
#: Smallest segment on either side of a break.
KMIN = 3
#: Shortest sequence tested (as the paper method).
MIN_LENGTH = 8
#: Spike rule: farther than SPIKE_K robust scales from the median, at most MAX_SPIKES.
SPIKE_K = 6.0
MAX_SPIKES = 2
#: Version of the null tables' definition (part of the disk cache's file names).
_NULL_VERSION = 1
#: The tables held in memory: (length, draws, kmin, standardised, seed) -> sorted draws.
_TABLES: dict[tuple, np.ndarray] = {}

OK, TOO_SHORT, DEGENERATE, ISOLATED = 0, 1, 2, 3
MAD_SCALE = 1.4826
COLUMN_RTOL = 1e-12
DEGENERATE_RTOL = 1e-12


@dataclass
class StepResult(FlagCounts):
    """Per-particle (and per-entry) output of :func:`detect`.

    Attributes
    ----------
    seq_len, disc_count, disc_first, disc_status : ndarray
        As the paper method's (``disc_count`` is 0 or 1: the test finds the most
        significant break; ``disc_first`` the number of neighbours before it, 0 when none).
    disc_sigma : ndarray of float64
        Robust scale ``1.4826 MAD`` of the kept residuals (NaN untested).
    disc_threshold : ndarray of float64
        The statistic's critical value at ``level`` for the particle's ``L'``.
    disc_stat, disc_pvalue, disc_step : ndarray of float64
        The statistic ``T``, its p-value and the step size at the break (units of ``s``).
    disc_spikes : ndarray of int64
        Spikes removed before the test.
    spike : ndarray of bool, shape (nnz,)
        Per entry: a spike.
    gradient : ndarray of float64
        ``|b|`` of the fit (for :func:`data_floor`).
    floor : float
        The step floor used.
    options : dict
        The settings used.
    """

    seq_len: np.ndarray
    disc_count: np.ndarray
    disc_first: np.ndarray
    disc_sigma: np.ndarray
    disc_threshold: np.ndarray
    disc_status: np.ndarray
    disc_stat: np.ndarray
    disc_pvalue: np.ndarray
    disc_step: np.ndarray
    disc_spikes: np.ndarray
    spike: np.ndarray
    gradient: np.ndarray
    floor: float
    options: dict = field(default_factory=dict)

    @property
    def break_offsets(self) -> np.ndarray:
        """CSR offsets into :attr:`breaks` (as the paper method's result)."""
        return np.concatenate([[0], np.cumsum(self.disc_count)]).astype(np.int64)

    @property
    def breaks(self) -> np.ndarray:
        """The break of each flagged particle (``b``: b neighbours precede it)."""
        return self.disc_first[self.flagged].astype(np.int64)

    def breaks_of(self, c: int) -> np.ndarray:
        """Return the breaks of particle (row) ``c`` (none or one)."""
        return self.disc_first[c : c + 1] if self.disc_count[c] else self.disc_first[:0]

    def status_counts(self) -> dict[str, int]:
        """Count the particles per status name."""
        from ..wavelets.fdr import STATUS_NAMES

        counts = np.bincount(self.disc_status, minlength=len(STATUS_NAMES))
        return {name: int(counts[code]) for code, name in STATUS_NAMES.items()}


def physical_floor(constants) -> float:
    """``massfluid |g| dp / rho0``: ``rho0 |g| dp`` of pressure in the units of ``s_ij``.

    ``s_ij = m_j (p_i + p_j) / (rho_i rho_j)``, so a pressure step ``dp_p`` of neighbour j
    moves ``s_ij`` by about ``m dp_p / rho0^2``.
    """
    g = float(np.linalg.norm(np.asarray(constants.gravity, dtype=float)))
    return float(constants.massfluid) * g * float(constants.dp) / float(constants.rho0)


def data_floor(gradient: np.ndarray, nearest: np.ndarray) -> float:
    """The frame's median of ``|b| x`` nearest-neighbour distance (no case constants).

    ``|b|`` is the fitted gradient of ``s`` along ``r``; in a hydrostatic column it is
    ``massfluid |g| / rho0``, and the nearest distance is about ``dp``, so this is
    :func:`physical_floor` measured from the data. 0 when nothing was tested.
    """
    ok = np.isfinite(gradient) & np.isfinite(nearest)
    if not ok.any():
        return 0.0
    return float(np.median(gradient[ok] * nearest[ok]))


def _cache_dir() -> Path | None:
    root = os.environ.get("DSPH_POST_CACHE")
    if root == "":
        return None
    base = Path(root) if root else Path.home() / ".cache" / "dsph-post"
    return base / "step-null"


def _cache_name(key: tuple) -> str:
    text = f"v{_NULL_VERSION}-" + "-".join(str(k) for k in key)
    return hashlib.sha1(text.encode()).hexdigest()[:16] + f"-L{key[0]}.npy"


def null_table(
    lengths,
    kmin: int = KMIN,
    standardised: bool = True,
    draws: int = NULL_DRAWS,
    seed: int = NULL_SEED,
) -> dict[int, np.ndarray]:
    """The sorted null draws of the statistic for each length (memory, then disk, then MC).

    The draws of a length depend only on ``(length, draws, kmin, standardised, seed)``,
    never on which other lengths a frame has, so a cached table is the one that would be
    computed. The disk cache is ``$DSPH_POST_CACHE/step-null`` (default
    ``~/.cache/dsph-post``; ``DSPH_POST_CACHE=""`` turns it off); a cache that cannot be
    written is only logged.
    """
    from . import _numba_step as k

    out: dict[int, np.ndarray] = {}
    missing = []
    folder = _cache_dir()
    for length in sorted({int(x) for x in lengths}):
        key = (length, draws, kmin, bool(standardised), seed)
        if key in _TABLES:
            out[length] = _TABLES[key]
            continue
        path = folder / _cache_name(key) if folder is not None else None
        if path is not None and path.is_file():
            try:
                table = np.load(path, allow_pickle=False)
                if table.shape == (draws,):
                    _TABLES[key] = out[length] = table
                    continue
            except (OSError, ValueError):
                pass
        missing.append(length)
    if missing:
        tables = k.null_tables(np.asarray(missing, np.int64), draws, kmin, standardised, seed)
        for length, table in zip(missing, tables, strict=True):
            key = (length, draws, kmin, bool(standardised), seed)
            _TABLES[key] = out[length] = table
            if folder is None:
                continue
            try:
                folder.mkdir(parents=True, exist_ok=True)
                tmp = folder / f".{os.getpid()}-{_cache_name(key)}"
                np.save(tmp, table)
                os.replace(tmp, folder / _cache_name(key))
            except OSError as err:  # the cache is a convenience
                log.debug("step null table not cached: %s", err)
    return out


def _pvalues(stat: np.ndarray, kept: np.ndarray, tested: np.ndarray, level: float, opts):
    """p-values and critical values of the tested rows from the null tables of their L'."""
    pvalue = np.full(stat.shape, np.nan)
    crit = np.full(stat.shape, np.nan)
    if not tested.any():
        return pvalue, crit
    tables = null_table(np.unique(kept[tested]), opts["kmin"], opts["standardised"])
    draws = NULL_DRAWS
    # smallest number of exceedances allowed at the level: (1 + c) / (draws + 1) <= level
    allowed = int(np.floor(level * (draws + 1) - 1))
    for length, table in tables.items():  # a loop over lengths, not particles
        rows = np.flatnonzero(tested & (kept == length))
        exceed = draws - np.searchsorted(table, stat[rows], side="left")
        pvalue[rows] = (1.0 + exceed) / (draws + 1.0)
        # critical value: flagged iff T > table[draws - allowed - 1] (T >= it for ties)
        crit[rows] = table[draws - allowed - 1] if allowed >= 0 else np.inf
    return pvalue, crit


def _check(values, offsets, displacements, fluid):
    values = np.ascontiguousarray(values, dtype=np.float64)
    offsets = np.ascontiguousarray(offsets, dtype=np.int64)
    if offsets.ndim != 1 or offsets.size < 1 or offsets[0] != 0 or offsets[-1] != values.size:
        raise SettingsError(
            "offsets must start at 0 and end at the number of values "
            f"({values.size}); got {offsets.size} offsets ending at "
            f"{offsets[-1] if offsets.size else 'none'}"
        )
    if np.any(np.diff(offsets) < 0):
        raise SettingsError("offsets must not decrease")
    disp = np.ascontiguousarray(displacements, dtype=np.float64)
    if disp.shape != (values.size, 3):
        raise SettingsError(
            f"displacements must have shape ({values.size}, 3) (r_j - r_i of every entry); "
            f"got {disp.shape}"
        )
    if not np.all(np.isfinite(values)):
        raise InputError(
            None,
            f"{int(np.count_nonzero(~np.isfinite(values)))} sequence values are NaN or infinite",
        )
    if fluid is None:
        fluid = np.ones(values.size, dtype=bool)
    fluid = np.ascontiguousarray(fluid, dtype=bool)
    if fluid.shape != (values.size,):
        raise SettingsError(
            f"fluid must have one value per entry ({values.size}); got shape {fluid.shape}"
        )
    return values, offsets, disp, fluid


def _options(level, fit, kmin, spike_k, max_spikes, statistic) -> dict:
    if not 0 < level < 1:
        raise SettingsError(f"level must be in (0, 1), got {level}")
    if fit not in ("linear", "quadratic"):
        raise SettingsError(f"fit must be 'linear' or 'quadratic', got {fit!r}")
    if statistic not in ("standardised", "pettitt"):
        raise SettingsError(f"statistic must be 'standardised' or 'pettitt', got {statistic!r}")
    if not int(kmin) >= 1:
        raise SettingsError(f"kmin must be >= 1, got {kmin}")
    if not spike_k > 0 or int(max_spikes) < 0:
        raise SettingsError(f"spike_k must be > 0 and max_spikes >= 0; got {spike_k}, {max_spikes}")
    return dict(
        level=float(level),
        fit=fit,
        kmin=int(kmin),
        spike_k=float(spike_k),
        max_spikes=int(max_spikes),
        statistic=statistic,
        standardised=statistic == "standardised",
    )


def _finish(raw, values, offsets, disp, opts, floor) -> StepResult:
    status, stat, kept, first, sigma, step, n_spikes, grad, spike = raw
    tested = status == OK
    pvalue, crit = _pvalues(stat, kept, tested, opts["level"], opts)
    if floor is None:
        starts = offsets[:-1][tested]
        nearest = np.full(status.shape, np.nan)
        nearest[tested] = np.linalg.norm(disp[starts], axis=1)
        floor = data_floor(np.where(tested, grad, np.nan), nearest)
    flag = tested & (pvalue <= opts["level"]) & (np.abs(step) >= floor)
    lengths = np.diff(offsets)
    return StepResult(
        seq_len=lengths.astype(np.int64),
        disc_count=flag.astype(np.int64),
        disc_first=np.where(flag, first, 0).astype(np.int64),
        disc_sigma=np.where(tested | (status == DEGENERATE), sigma, np.nan),
        disc_threshold=crit,
        disc_status=status.astype(np.uint8),
        disc_stat=np.where(tested, stat, np.nan),
        disc_pvalue=pvalue,
        disc_step=np.where(tested, step, np.nan),
        disc_spikes=n_spikes.astype(np.int64),
        spike=spike,
        gradient=np.where(tested, grad, np.nan),
        floor=float(floor),
        options={**opts, "floor": float(floor)},
    )


def detect(
    values,
    offsets,
    displacements,
    fluid=None,
    *,
    level: float = LEVEL,
    fit: str = "linear",
    floor: float | None = None,
    kmin: int = KMIN,
    spike_k: float = SPIKE_K,
    max_spikes: int = MAX_SPIKES,
    statistic: str = "standardised",
) -> StepResult:
    """Test every sequence of a CSR block for a step (module docstring; compiled).

    Parameters
    ----------
    values : ndarray, shape (nnz,)
        The sequences in rank order.
    offsets : ndarray of int, shape (n + 1,)
        Sequence c is ``values[offsets[c]:offsets[c + 1]]``.
    displacements : ndarray, shape (nnz, 3)
        The neighbours' displacements (either sign convention; the fit is linear).
    fluid : ndarray of bool, shape (nnz,), optional
        Neighbours that are fluid (the fit uses them); None: all.
    level : float
        Per-particle test level.
    fit : {"linear", "quadratic"}
        The residuals' fit.
    floor : float, optional
        Smallest step flagged (units of the values); None: :func:`data_floor`.
    kmin, spike_k, max_spikes, statistic
        Module docstring.
    """
    opts = _options(level, fit, kmin, spike_k, max_spikes, statistic)
    values, offsets, disp, fluid = _check(values, offsets, displacements, fluid)
    from . import _numba_step as k

    raw = k.step_rows(
        values,
        disp,
        fluid,
        offsets,
        fit == "quadratic",
        opts["spike_k"],
        opts["max_spikes"],
        opts["kmin"],
        opts["standardised"],
        MIN_LENGTH,
    )
    return _finish(raw, values, offsets, disp, opts, floor)


def _reference_row(s, r, fl, opts):
    """One sequence the obvious way (numpy per particle); the kernel's tuple."""
    L = s.size
    if L == 0:
        return ISOLATED, np.nan, 0, 0, np.nan, np.nan, 0, np.nan, np.zeros(0, bool)
    if L < MIN_LENGTH:
        return TOO_SHORT, np.nan, 0, 0, np.nan, np.nan, 0, np.nan, np.zeros(L, bool)
    cols = [r[:, 0], r[:, 1], r[:, 2]]
    if opts["fit"] == "quadratic":
        cols.append((r**2).sum(axis=1))
    x = np.stack(cols, axis=1)
    use = fl.copy() if fl.sum() >= x.shape[1] + 3 else np.ones(L, bool)

    def fit(use):
        xc = x - x[use].mean(axis=0)
        yc = s - s[use].mean()
        var = (xc[use] ** 2).sum(axis=0)
        big = var[:3].max()
        keepcol = var > COLUMN_RTOL * big
        coef = np.zeros(x.shape[1])
        coef[keepcol] = np.linalg.lstsq(xc[use][:, keepcol], yc[use], rcond=None)[0]
        return yc - xc @ coef, coef

    e, coef = fit(use)
    med = np.median(e)
    scale = MAD_SCALE * np.median(np.abs(e - med))
    out = np.abs(e - med) > opts["spike_k"] * scale
    spike = np.zeros(L, bool)
    if 1 <= out.sum() <= opts["max_spikes"] and scale > 0:
        spike = out
        e, coef = fit(use & ~spike)
    kept_pos = np.flatnonzero(~spike)
    ek = e[kept_pos]
    m = ek.size
    med = np.median(ek)
    sigma = MAD_SCALE * np.median(np.abs(ek - med))
    grad = float(np.sqrt((coef[:3] ** 2).sum()))
    spread = np.max(np.abs(ek - med))
    if m < 2 * opts["kmin"] or not spread > DEGENERATE_RTOL * np.median(np.abs(s)):
        return DEGENERATE, np.nan, 0, 0, sigma, np.nan, int(spike.sum()), grad, spike
    # mid-ranks
    ranks = np.empty(m)
    order = np.argsort(ek, kind="mergesort")
    sorted_e = ek[order]
    i = 0
    while i < m:
        j = i
        while j + 1 < m and sorted_e[j + 1] == sorted_e[i]:
            j += 1
        ranks[order[i : j + 1]] = 0.5 * (i + j) + 1.0
        i = j + 1
    best, arg = -1.0, 0
    for k in range(opts["kmin"], m - opts["kmin"] + 1):
        u = abs(2.0 * ranks[:k].sum() - k * (m + 1.0))
        if opts["standardised"]:
            t = u / np.sqrt(k * (m - k) * (m + 1.0) / 3.0)
        else:
            t = u / m**1.5
        if t > best:
            best, arg = t, k
    step = ek[arg:].mean() - ek[:arg].mean()
    return OK, best, arg, int(kept_pos[arg]), sigma, step, int(spike.sum()), grad, spike


def detect_reference(
    values,
    offsets,
    displacements,
    fluid=None,
    *,
    level: float = LEVEL,
    fit: str = "linear",
    floor: float | None = None,
    kmin: int = KMIN,
    spike_k: float = SPIKE_K,
    max_spikes: int = MAX_SPIKES,
    statistic: str = "standardised",
) -> StepResult:
    """:func:`detect` one particle at a time in plain numpy (tests only)."""
    opts = _options(level, fit, kmin, spike_k, max_spikes, statistic)
    values, offsets, disp, fluid = _check(values, offsets, displacements, fluid)
    n = offsets.size - 1
    cols = [[] for _ in range(8)]
    spikes = np.zeros(values.size, bool)
    for c in range(n):  # reference implementation: a loop over particles on purpose
        lo, hi = offsets[c], offsets[c + 1]
        row = _reference_row(values[lo:hi], disp[lo:hi], fluid[lo:hi], opts)
        for col, v in zip(cols, row[:8], strict=True):
            col.append(v)
        spikes[lo:hi] = row[8]
    status = np.asarray(cols[0], np.int8)
    ns = np.asarray(cols[6], np.int64)
    raw = (
        status,
        np.asarray(cols[1], float),
        np.diff(offsets) - ns,
        np.asarray(cols[3], np.int64),
        np.asarray(cols[4], float),
        np.asarray(cols[5], float),
        ns,
        np.asarray(cols[7], float),
        spikes,
    )
    return _finish(raw, values, offsets, disp, opts, floor)


def segment_lists(lists, disc, rows: slice, first=None):
    """A block's lists without its spike entries, and the cuts counted without them.

    For the movement stage's segment 1 (METHOD.md 3.0, 6: a spike is excluded from the
    sums and never the cut): ``lists`` are the neighbour lists of the centre rows ``rows``
    (a slice of the part's rows), ``disc`` the part's detector result, ``first`` the
    block's cuts (neighbours in segment 1; default ``disc.disc_first[rows]``). A result
    without spikes (the paper method's) gives the lists and the cuts unchanged.
    """
    first = np.asarray(disc.disc_first[rows] if first is None else first)
    spike = getattr(disc, "spike", None)
    if spike is None:
        return lists, first
    start = int(np.sum(disc.seq_len[: rows.start]))
    mine = spike[start : start + int(lists.offsets[-1])]
    if not mine.any():
        return lists, first
    keep = ~mine
    kept = np.concatenate([[0], np.cumsum(keep)])
    offsets = kept[lists.offsets]
    cut = np.where(first > 0, kept[lists.offsets[:-1] + first] - offsets[:-1], 0)
    out = type(lists)(
        offsets=offsets.astype(np.int64),
        indices=lists.indices[keep],
        distances=lists.distances[keep],
        centres=lists.centres,
        support=lists.support,
        displacements=None if lists.displacements is None else lists.displacements[keep],
    )
    return out, cut.astype(first.dtype)
