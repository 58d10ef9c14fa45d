"""The ``step`` discontinuity detector (METHOD.md 3.1; docs/detector.md): a permutation test.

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
3. **Statistic.** The standardised CUSUM of the kept residuals' Huber-clipped scores
   ``u_j = clip((e_j - median) / (HUBER x scale), -1, 1)`` (``HUBER = 6``, the scale the
   kept residuals' ``1.4826 MAD``; ``huber = 0``: the residuals themselves), ``L'`` of
   them, centred ``d_j = u_j - mean``: ``T = max_k |sum_(j<=k) d_j| / sqrt(k (L' - k) /
   L')`` over ``k`` in ``[kmin, L' - kmin]``, reported divided by the scores' standard
   deviation (``disc_stat``); the break is the first argmax (``k`` kept neighbours before
   it). It is the likelihood-ratio statistic of one mean shift of the scores, and uses
   the values, not their ranks, so a step three ranks from an end is seen (a rank
   statistic is capped there: a perfect separation at ``k = 3`` of 19 gives a rank ``z``
   of 2.68); the clipping keeps the heavy-tailed residuals of 3D flow from pulling the
   argmax off the break. The scores are a function of the values alone, so the null below
   stays exact. The step (``disc_step``) is the residuals' own.
4. **Null.** The particle's own kept residuals in a uniformly random order (the order
   null, conditional on the values: distribution-free, whatever the tails or scale).
   Sequential Monte Carlo (Besag & Clifford 1991) over a fixed list of ``permutations``
   (99) permutations per kept length ``L'``: forward Fisher-Yates shuffles drawn from a
   splitmix64 stream seeded by :data:`SEED` and ``L'``, not by the values, so every row of
   that length is tested against the same independent uniform permutations (tabulated
   once per process and length: ``_TABLES``). A permutation "reaches" ``T`` when its
   CUSUM does at some ``k``; the p-value is 1 / (index of the first reaching one, from
   1), else 1 / 100. So the test is exact at the level 0.01 (flagged iff none of the 99
   reaches ``T``), a particle far from significance stops after a few permutations, and
   the result is the same for any split of a part into blocks and for the same sequences
   at another scale. Ties count as reaching (conservative).
5. **Flag** when ``p <= level`` (a per-particle test level, not a false-discovery rate)
   and ``|step| >= floor``, the step the mean difference of the kept residuals across the
   break. The floor is :data:`FLOOR_FACTOR` ``= 0.01`` times the hydrostatic change over
   one spacing, ``rho0 |g| dp`` in pressure (METHOD.md 3.1 item 4 has the factor 1; the
   smaller one is a measured deviation, docs/detector.md), ``massfluid |g| dp / rho0`` in
   the units of ``s`` (:func:`physical_floor`); without the case constants the same
   factor times :func:`data_floor`: the frame's median of ``|b| x`` the nearest-neighbour
   distance, which is the same number in a hydrostatic column.

:func:`detect` is the compiled path (:mod:`._numba_step`); :func:`detect_reference` the
plain per-particle loop, for the tests (same flags, breaks, spikes, p-values and draws;
the continuous outputs to round-off).
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError, SettingsError
from . import FlagCounts

log = logging.getLogger(__name__)

__all__ = [
    "StepResult",
    "detect",
    "detect_reference",
    "physical_floor",
    "data_floor",
    "profile",
    "LEVEL",
    "PERMUTATIONS",
    "FLOOR_FACTOR",
]

#: Default per-particle test level.
LEVEL = 0.01
#: Largest number of permutations drawn per sequence (sequential Monte Carlo).
PERMUTATIONS = 99
#: The floor is this times ``rho0 |g| dp`` (docs/detector.md: measured at rest and in flow).
FLOOR_FACTOR = 0.01
#: Seed of the permutations (results are deterministic).
SEED = 2024
#: Smallest segment on either side of a break.
KMIN = 3
#: Shortest sequence tested (as the paper method).
MIN_LENGTH = 8
#: The CUSUM of the kept residuals' Huber-clipped scores ``clip((e - median) / (HUBER x
#: scale), -1, 1)`` (0: of the residuals themselves). 6 by default: docs/detector.md has the
#: measurements it was decided on (3D recall, the wall flags it adds and what they are).
HUBER = 6.0
#: Spike rule: farther than SPIKE_K robust scales from the median, at most MAX_SPIKES.
SPIKE_K = 6.0
MAX_SPIKES = 2

OK, TOO_SHORT, DEGENERATE, ISOLATED = 0, 1, 2, 3
MAD_SCALE = 1.4826
COLUMN_RTOL = 1e-12
DEGENERATE_RTOL = 1e-12
TIE_RTOL = 1e-9
_MASK = (1 << 64) - 1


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
        NaN: the null is each particle's own permutation distribution, drawn sequentially,
        so there is no fixed critical value (``disc_pvalue`` carries the test).
    disc_stat, disc_pvalue, disc_step : ndarray of float64
        The statistic ``T``, its p-value and the step size at the break (units of ``s``).
    disc_spikes : ndarray of int64
        Spikes removed before the test.
    spike : ndarray of bool, shape (nnz,)
        Per entry: a spike.
    gradient : ndarray of float64
        ``|b|`` of the fit (for :func:`data_floor`).
    draws : ndarray of int64
        Permutations drawn for the particle's p-value (0 untested).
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
    draws: np.ndarray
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


def _options(level, fit, kmin, spike_k, max_spikes, permutations, huber=HUBER) -> dict:
    if not huber >= 0:
        raise SettingsError(f"huber must be >= 0 (0: off), got {huber}")
    if not 0 < level < 1:
        raise SettingsError(f"level must be in (0, 1), got {level}")
    if fit not in ("linear", "quadratic"):
        raise SettingsError(f"fit must be 'linear' or 'quadratic', got {fit!r}")
    if not int(kmin) >= 1:
        raise SettingsError(f"kmin must be >= 1, got {kmin}")
    if not spike_k > 0 or int(max_spikes) < 0:
        raise SettingsError(f"spike_k must be > 0 and max_spikes >= 0; got {spike_k}, {max_spikes}")
    permutations = int(permutations)
    # flagged iff (1 + exceedances) / (permutations + 1) <= level: at most `allowed`
    allowed = int(np.floor(level * (permutations + 1) * (1 + 1e-12))) - 1
    if allowed < 0:
        raise SettingsError(
            f"permutations must be at least 1 / level - 1 = {int(np.ceil(1 / level - 1))} "
            f"for a p-value of {level} to be reachable; got {permutations}"
        )
    return dict(
        level=float(level),
        fit=fit,
        kmin=int(kmin),
        spike_k=float(spike_k),
        max_spikes=int(max_spikes),
        permutations=permutations,
        stop=allowed + 1,
        huber=float(huber),
    )


def _finish(raw, values, offsets, disp, opts, floor, floor_factor) -> StepResult:
    status, stat, kept, first, sigma, step, n_spikes, grad, spike, pvalue, made = raw
    tested = status == OK
    if floor is None:
        starts = offsets[:-1][tested]
        nearest = np.full(status.shape, np.nan)
        nearest[tested] = np.linalg.norm(disp[starts], axis=1)
        floor = floor_factor * data_floor(np.where(tested, grad, np.nan), nearest)
    flag = tested & (pvalue <= opts["level"] * (1 + 1e-12)) & (np.abs(step) >= floor)
    lengths = np.diff(offsets)
    return StepResult(
        seq_len=lengths.astype(np.int64),
        disc_count=flag.astype(np.int64),
        disc_first=np.where(flag, first, 0).astype(np.int64),
        disc_sigma=np.where(tested | (status == DEGENERATE), sigma, np.nan),
        disc_threshold=np.full(status.shape, np.nan),
        disc_status=status.astype(np.uint8),
        disc_stat=np.where(tested, stat, np.nan),
        disc_pvalue=np.where(tested, pvalue, np.nan),
        disc_step=np.where(tested, step, np.nan),
        disc_spikes=n_spikes.astype(np.int64),
        spike=spike,
        gradient=np.where(tested, grad, np.nan),
        draws=np.where(tested, made, 0).astype(np.int64),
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
    floor_factor: float = FLOOR_FACTOR,
    kmin: int = KMIN,
    spike_k: float = SPIKE_K,
    max_spikes: int = MAX_SPIKES,
    permutations: int = PERMUTATIONS,
    huber: float = HUBER,
    parallel: bool | None = None,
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
        Smallest step flagged (units of the values); None: ``floor_factor`` times
        :func:`data_floor`.
    floor_factor : float
        Only with ``floor=None``.
    kmin, spike_k, max_spikes
        Module docstring.
    permutations : int
        Largest number of permutations drawn per sequence (at least ``1 / level - 1``).
    huber : float
        The CUSUM of the kept residuals' Huber-clipped scores ``clip((e - median) / (huber
        x scale), -1, 1)`` (default :data:`HUBER`; the null stays exact: a function of the
        values alone); 0: of the residuals themselves.
    parallel : bool, optional
        Split the rows over numba's threads; None: :func:`_use_threads`. The result is the
        same either way.
    """
    opts = _options(level, fit, kmin, spike_k, max_spikes, permutations, huber)
    values, offsets, disp, fluid = _check(values, offsets, displacements, fluid)
    raw = _compiled(values, offsets, disp, fluid, opts, parallel)
    return _finish(raw, values, offsets, disp, opts, floor, floor_factor)


def _compiled(values, offsets, disp, fluid, opts, parallel=None):
    """The kernel's outputs as :func:`_finish` takes them.

    ``parallel``: the threaded kernel; None: :func:`_use_threads`.
    """
    from ..sph._compiled import call, forksafe_layer
    from . import _numba_step as k

    if parallel is None:
        parallel = _use_threads(offsets.size - 1)
    if parallel:
        forksafe_layer()  # before numba starts its threads
    n = offsets.size - 1
    out_i = np.zeros((5, n), dtype=np.int64)
    out_f = np.empty((5, n))
    spike = np.zeros(values.size, dtype=bool)
    longest = max(1, int(np.diff(offsets).max())) if n else 1
    tab_off, tab = _tables(np.diff(offsets), opts)
    common = (
        values,
        disp,
        fluid,
        offsets,
        opts["fit"] == "quadratic",
        opts["spike_k"],
        opts["max_spikes"],
        opts["kmin"],
        MIN_LENGTH,
        opts["permutations"],
        opts["stop"],
        SEED,
        opts["huber"],
        longest,
        tab_off,
        tab,
    )
    if parallel:
        call(k.step_rows_parallel, *common, out_i, out_f, spike)
    else:
        call(k.step_block, *common, 0, n, out_i, out_f, spike)
    status, kept, first, n_spikes, made = out_i
    stat, sigma, step, grad, pvalue = out_f
    return (
        status.astype(np.int8),
        stat,
        kept,
        first,
        sigma,
        step,
        n_spikes,
        grad,
        spike,
        pvalue,
        made,
    )


#: The permutation tables built so far in this process, per ``(kmin, permutations)``:
#: ``(tab_off, tab)`` (:func:`_tables`). They depend on those two and the kept length only,
#: so the parts of a run (and every later call) reuse them.
_TABLES: dict = {}
_TABLES_LOCK = threading.Lock()


def _tables(lengths, opts):
    """The permutation tables of every kept length the rows can have (``_numba_step``).

    A row of ``L`` entries keeps ``L - s`` of them, ``s <= max_spikes`` spikes; tested when
    at least ``2 kmin``. Returns ``tab_off`` (per kept length ``m``, the offset of its table
    in ``tab``, -1 without one: longer than ``TABLE_MAX_M``, generated per row) and ``tab``,
    at least ``max(lengths) + 1`` offsets long. Built once per ``m`` in a process
    (:data:`_TABLES`), the new lengths appended.
    """
    from . import _numba_step as k

    longest = max(1, int(lengths.max())) if lengths.size else 1
    kmin, draws = opts["kmin"], opts["permutations"]
    tested = np.unique(lengths[lengths >= max(MIN_LENGTH, 2 * kmin)])
    ms = np.unique((tested[:, None] - np.arange(opts["max_spikes"] + 1)[None, :]).ravel())
    ms = ms[(ms >= 2 * kmin) & (ms <= k.TABLE_MAX_M)].astype(np.int64)
    with _TABLES_LOCK:
        tab_off, tab = _TABLES.get(
            (kmin, draws), (np.full(1, -1, np.int64), np.empty(0, np.uint16))
        )
        if tab_off.size < longest + 1:
            tab_off = np.concatenate([tab_off, np.full(longest + 1 - tab_off.size, -1, np.int64)])
        new = ms[tab_off[ms] < 0]
        if new.size:
            sizes = (new - kmin) * k.table_width(draws)
            tab_off = tab_off.copy()
            tab_off[new] = tab.size + np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
            tab = np.concatenate([tab, np.empty(int(sizes.sum()), dtype=np.uint16)])
            k.build_tables(new, kmin, draws, SEED, tab_off, tab)
        _TABLES[(kmin, draws)] = (tab_off, tab)
    return tab_off, tab


#: Fewest rows for which :func:`detect` splits the rows over numba's threads: the neighbour
#: search's threshold (``PARALLEL_MIN_CENTRES``). Below it the serial kernel alone runs, so a
#: first run on parts of that size compiles only it (the threaded one took 15-16 s more of
#: first compile, docs/detector.md, and saved 0.01-0.12 s of wall time a part on the 3D dam
#: break's 9,600 rows, load 8-10), and a serial batch does not compile both (its first
#: part has no writer beside it, the later ones do).
PARALLEL_MIN_ROWS = 200_000


def _use_threads(rows: int) -> bool:
    """Threads for ``rows`` sequences: :func:`dsph_post.sph._compiled.threads` > 1 and enough rows.

    The rule of the other threaded kernels: the main thread only, not beside the serial
    batch's writer, numba's fork-safe threading layer; and :data:`PARALLEL_MIN_ROWS`.
    """
    from ..sph._compiled import threads

    return rows >= PARALLEL_MIN_ROWS and threads() > 1


def _splitmix(state):
    state = (state + 0x9E3779B97F4A7C15) & _MASK
    z = state
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & _MASK
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & _MASK
    return state, z ^ (z >> 31)


def _reference_seed(m):
    state = (SEED * 0x9E3779B97F4A7C15 + m) & _MASK
    state, z = _splitmix(state)
    return state ^ z


def _design(r, fit):
    """The fit's columns: the displacement (and ``|r|^2`` for the quadratic fit)."""
    cols = [r[:, 0], r[:, 1], r[:, 2]]
    if fit == "quadratic":
        cols.append((r**2).sum(axis=1))
    return np.stack(cols, axis=1)


def _fit_rows(fl, x):
    """The entries the fit uses: the fluid neighbours, or all when too few are fluid."""
    return fl.copy() if fl.sum() >= x.shape[1] + 3 else np.ones(fl.size, bool)


def _fit(s, x, use):
    """Least squares of ``s`` on the columns ``x`` over ``use``: the residuals and coefficients."""
    xc = x - x[use].mean(axis=0)
    yc = s - s[use].mean()
    var = (xc[use] ** 2).sum(axis=0)
    big = var[:3].max()
    keepcol = var > COLUMN_RTOL * big
    coef = np.zeros(x.shape[1])
    coef[keepcol] = np.linalg.lstsq(xc[use][:, keepcol], yc[use], rcond=None)[0]
    return yc - xc @ coef, coef


def _cusum_curve(ek, kmin):
    """The statistic's curve over the kept residuals ``ek``.

    Returns ``d`` (``ek`` centred, summed in order as the kernel does), ``sum d^2``, the
    splits ``k`` in ``[kmin, m - kmin]`` and ``|sum_(j<=k) d_j| / sqrt(k (m - k) / m)``.
    """
    m = ek.size
    total = 0.0
    for v in ek:
        total += v
    d = ek - total / m
    ss = 0.0
    for v in d:
        ss += v * v
    ks = np.arange(kmin, m - kmin + 1)
    wts = 1.0 / np.sqrt(ks * (m - ks) / m)
    t = np.abs(np.cumsum(d)[ks - 1]) * wts
    return d, ss, ks, t


def _scores(ek, med, sigma, huber):
    """The values the CUSUM tests: ``ek``, or with ``huber > 0`` its Huber-clipped scores."""
    if huber > 0 and sigma > 0:
        return np.minimum(np.maximum((ek - med) / (huber * sigma), -1.0), 1.0)
    return ek


def profile(values, displacements, fluid, spike, *, fit="linear", kmin=KMIN, huber=HUBER) -> dict:
    """What the test sees on one sequence, for figures (``dsph-post plot sequence``).

    ``spike`` is the detector's per-entry spike mask of the sequence. The residuals of the
    fit without the spikes, in rank order, and the statistic against the split, computed as
    :func:`detect_reference` computes them (its maximum is the detector's ``disc_stat``).

    Returns
    -------
    dict
        ``residual`` (L,); ``kept`` (positions of the kept entries); ``split`` (neighbours
        of the whole sequence before each split); ``stat`` (the statistic per split, over
        the residuals' standard deviation); ``centred`` (the kept residuals less their
        mean) and ``weights``, with ``stat = |cumsum(centred)[k - 1]| x weights``.
    """
    s = np.asarray(values, dtype=np.float64)
    r = np.asarray(displacements, dtype=np.float64)
    spike = np.asarray(spike, bool)
    x = _design(r, fit)
    residual, _ = _fit(s, x, _fit_rows(np.asarray(fluid, bool), x) & ~spike)
    kept = np.flatnonzero(~spike)
    ek = residual[kept]
    med = np.median(ek) if ek.size else 0.0
    sigma = MAD_SCALE * np.median(np.abs(ek - med)) if ek.size else 0.0
    d, ss, ks, t = _cusum_curve(_scores(ek, med, sigma, huber), kmin)
    m = kept.size
    if ks.size == 0 or not ss > 0:
        empty = np.zeros(0)
        return dict(residual=residual, kept=kept, split=ks, stat=empty, centred=d, weights=empty)
    sd = np.sqrt(ss / (m - 1.0))
    split = np.where(ks < m, kept[np.minimum(ks, m - 1)], s.size)
    weights = 1.0 / (np.sqrt(ks * (m - ks) / m) * sd)
    return dict(residual=residual, kept=kept, split=split, stat=t / sd, centred=d, weights=weights)


def _reference_table(m, kmin, permutations):
    """Permutations ``0 .. permutations - 1`` of ``m`` elements (their first ``m - kmin``).

    Forward Fisher-Yates shuffles of ``0 .. m - 1``, one after the other, drawing from one
    splitmix64 stream seeded by :data:`SEED` and ``m``: 32-bit draws, the high half of each
    64-bit output first, ``j = i + (draw x (m - i)) >> 32``.
    """
    m = int(m)
    state = _reference_seed(m)
    halves = []
    out = np.empty((permutations, m - kmin), dtype=np.int64)
    for p in range(permutations):
        perm = np.arange(m)
        for i in range(m - kmin):
            if not halves:
                state, z = _splitmix(state)
                halves = [z & 0xFFFFFFFF, z >> 32]  # popped from the end: high first
            j = i + ((halves.pop() * (m - i)) >> 32)
            perm[i], perm[j] = perm[j], perm[i]
        out[p] = perm[: m - kmin]
    return out


def _reference_row(s, r, fl, opts, tables):
    """One sequence the obvious way (numpy per particle); the kernel's tuple.

    ``tables``: the permutation tables made so far in this call, by kept length.
    """
    L = s.size
    if L == 0:
        return ISOLATED, np.nan, 0, 0, np.nan, np.nan, 0, np.nan, np.nan, 0, np.zeros(0, bool)
    if L < MIN_LENGTH:
        return TOO_SHORT, np.nan, 0, 0, np.nan, np.nan, 0, np.nan, np.nan, 0, np.zeros(L, bool)
    x = _design(r, opts["fit"])
    use = _fit_rows(fl, x)
    e, coef = _fit(s, x, use)
    med = np.median(e)
    scale = MAD_SCALE * np.median(np.abs(e - med))
    out = np.abs(e - med) > opts["spike_k"] * scale
    spike = np.zeros(L, bool)
    if 1 <= out.sum() <= opts["max_spikes"] and scale > 0:
        spike = out
        e, coef = _fit(s, x, use & ~spike)
    kept_pos = np.flatnonzero(~spike)
    ek = e[kept_pos]
    m = ek.size
    med = np.median(ek)
    sigma = MAD_SCALE * np.median(np.abs(ek - med))
    grad = float(np.sqrt((coef[:3] ** 2).sum()))
    spread = np.max(np.abs(ek - med))
    ns = int(spike.sum())
    none = (np.nan, 0)
    if m < 2 * opts["kmin"] or not spread > DEGENERATE_RTOL * np.median(np.abs(s)):
        return DEGENERATE, np.nan, 0, 0, sigma, np.nan, ns, grad, *none, spike
    kmin = opts["kmin"]
    d, ss, ks, t = _cusum_curve(_scores(ek, med, sigma, opts["huber"]), kmin)
    if not ss > 0:
        return DEGENERATE, np.nan, 0, 0, sigma, np.nan, ns, grad, *none, spike
    arg = int(ks[np.argmax(t)])
    best = float(t.max())
    step = ek[arg:].mean() - ek[:arg].mean()
    # sequential Monte Carlo (Besag & Clifford): the fixed permutations of length m, in
    # order, until `stop` of them reach T
    thr = best * (1.0 - TIE_RTOL)
    lim = thr * np.sqrt(ks * (m - ks) / m)
    if m not in tables:
        tables[m] = _reference_table(m, kmin, opts["permutations"])
    g = 0
    pval = made = None
    for p, perm in enumerate(tables[m]):
        c = np.cumsum(d[perm])  # sequential, as the kernel adds
        if np.any(np.abs(c[ks - 1]) >= lim):
            g += 1
            if g >= opts["stop"]:
                pval, made = opts["stop"] / (p + 1.0), p + 1
                break
    if pval is None:
        pval, made = (g + 1.0) / (opts["permutations"] + 1.0), opts["permutations"]
    stat = best / np.sqrt(ss / (m - 1.0))
    return OK, stat, arg, int(kept_pos[arg]), sigma, step, ns, grad, pval, made, spike


def detect_reference(
    values,
    offsets,
    displacements,
    fluid=None,
    *,
    level: float = LEVEL,
    fit: str = "linear",
    floor: float | None = None,
    floor_factor: float = FLOOR_FACTOR,
    kmin: int = KMIN,
    spike_k: float = SPIKE_K,
    max_spikes: int = MAX_SPIKES,
    permutations: int = PERMUTATIONS,
    huber: float = HUBER,
) -> StepResult:
    """:func:`detect` one particle at a time in plain numpy (tests only)."""
    opts = _options(level, fit, kmin, spike_k, max_spikes, permutations, huber)
    values, offsets, disp, fluid = _check(values, offsets, displacements, fluid)
    n = offsets.size - 1
    cols = [[] for _ in range(10)]
    spikes = np.zeros(values.size, bool)
    tables = {}
    for c in range(n):  # reference implementation: a loop over particles on purpose
        lo, hi = offsets[c], offsets[c + 1]
        row = _reference_row(values[lo:hi], disp[lo:hi], fluid[lo:hi], opts, tables)
        for col, v in zip(cols, row[:10], strict=True):
            col.append(v)
        spikes[lo:hi] = row[10]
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
        np.asarray(cols[8], float),
        np.asarray(cols[9], np.int64),
    )
    return _finish(raw, values, offsets, disp, opts, floor, floor_factor)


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
