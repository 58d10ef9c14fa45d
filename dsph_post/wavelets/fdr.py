"""Stage ``discontinuities`` (METHOD.md section 3; paper sections 2.1 and 3.1).

Each fluid particle's sequence (paper eqn 3, :mod:`dsph_post.sph.sequences`) is tested for
discontinuities with one level of the coiflet transform and the false discovery rate (FDR)
threshold of Abramovich, Benjamini, Donoho and Johnstone (2006):

1. ``L < 8``: status ``too_short``, no flags (``L = 0``: ``isolated``).
2. Pad to ``n`` = the next power of two ``>= L`` by repeating the last value, then one level
   ``pywt.dwt(x, 'coif1', mode='periodization')`` -- one batched call per padded length.
3. Detail coefficients taking part (``coefficients``):

   - ``"inside"`` (default, the **Decision** of METHOD.md): only those whose filter support
     lies inside the ``L`` real samples. pywt's periodization aligns detail ``d_k`` of a
     filter of length ``F`` (6 for coif1) on the samples ``2k + 1 - F/2 ... 2k + F/2``
     (modulo ``n``; pinned by an impulse test), so ``d_k`` is inside for
     ``F//4 <= k <= (L - 1 - F/2) // 2``: ``m = floor((L - 4) / 2)`` coefficients for coif1.
   - ``"all"``: the paper's literal reading, all ``n/2`` details (breaks that land in the
     padding or on the periodic wrap are dropped).

4. Noise ``sigma = median(|d|) / 0.6745`` per particle (``sigma="particle"``, the paper) or
   pooled over the coefficients of every tested particle of the frame (``sigma="pooled"``).
   ``sigma <= 1e-12 * scale`` with the sequence *scale* ``median_j |s_ij|`` over the ``L``
   real values: status ``degenerate``, no flags (a constant or all-zero sequence). The scale
   is a median so that one extreme neighbour (a particle at 1e26 Pa) does not make an
   otherwise normal sequence degenerate (METHOD.md 3.4).
5. FDR with ``m`` coefficients: sort ``|d|`` descending, ``t_k = sigma z(q k / (2 m))``
   (``z`` the upper standard-normal quantile, or Student-t with ``m - 1`` degrees of
   freedom for ``fdr_quantile="t"``); ``k_F`` = the largest ``k`` with ``|d|_(k) >= t_k``;
   the top ``k_F`` coefficients are significant, ``disc_threshold = t_kF``. Ties in
   ``|d|`` are ordered by coefficient index. ``fdr_quantile="calibrated"`` (not in
   METHOD.md; docs/detector.md) scales the normal thresholds by a factor ``c(m)`` that
   makes the false-alarm rate ``q`` under a Student-t null fitted to the frame
   (:func:`fit_null`).
6. Location: a significant ``d_k`` points at the break ``b`` of its support window where
   ``|x_(b+1) - x_b|`` is largest (the first one on ties); the discontinuity lies between
   neighbours ``b`` and ``b + 1`` (1-based), and breaks found by several coefficients count
   once. ``disc_first`` is the smallest ``b``: the number of neighbours in segment 1.

:func:`detect` is the fast path: the compiled per-sequence kernel :func:`detect_compiled`
(:mod:`dsph_post.wavelets._numba_fdr`) for per-particle sigma with the normal or Student-t
quantile, else :func:`detect_numpy`, the vectorised implementation (grouped by padded
length, no loop over particles); both give the same bits. :func:`detect_reference` is the
obvious per-particle loop, for the tests.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
import pywt
from scipy.special import ndtri, stdtrit

from ..detector import DEGENERATE, ISOLATED, OK, STATUS, STATUS_NAMES, TOO_SHORT, FlagCounts
from ..errors import InputError, SettingsError

__all__ = [
    "STATUS",
    "STATUS_NAMES",
    "OK",
    "TOO_SHORT",
    "DEGENERATE",
    "ISOLATED",
    "WAVELET",
    "MIN_LENGTH",
    "DiscontinuityResult",
    "detect",
    "detect_compiled",
    "detect_numpy",
    "detect_reference",
    "inside_range",
    "support_start",
    "fdr_quantiles",
    "fit_null",
    "null_multiplier",
    "NullFit",
    "BACKENDS",
]


#: The wavelet of the detector (coiflet, 2 vanishing moments, 6 taps).
WAVELET = "coif1"
#: Shortest sequence tested; shorter ones are ``too_short``.
MIN_LENGTH = 8
#: Median absolute deviation of a standard normal variable (``sigma = median|d| / MAD``).
MAD_NORMAL = 0.6745
#: ``sigma <= DEGENERATE_RTOL * median|s|``: the sequence is ``degenerate``.
DEGENERATE_RTOL = 1e-12

_SIGMA = ("particle", "pooled")
_QUANTILE = ("normal", "t", "calibrated")

#: Calibrated null: grid of ``1 / nu`` of the Student-t fit (0 is the Gaussian, 1 Cauchy).
NULL_INV_DOF = tuple(np.round(np.linspace(0.0, 1.0, 21), 6))
#: Calibrated null: the quantile of ``|d| / sigma`` the fit matches (the body, robust to a
#: few percent of coefficients carrying a real jump).
NULL_FIT_LEVEL = 0.9
#: Calibrated null: Monte-Carlo null sequences per ``m`` (fit table, multiplier).
NULL_FIT_ROWS = 4000
NULL_ROWS = 10000
#: Calibrated null: ``c(m)`` is computed exactly up to this ``m``, beyond on the nodes
#: ``NULL_EXACT_M * NULL_M_RATIO**j`` and interpolated in ``log m``.
NULL_EXACT_M = 16
NULL_M_RATIO = 1.25
#: Calibrated null: seed of the Monte-Carlo null (results are deterministic).
NULL_SEED = 2006
_COEFFS = ("inside", "all")


@dataclass
class DiscontinuityResult(FlagCounts):
    """Per-particle output of the discontinuity detector (METHOD.md section 3).

    Attributes
    ----------
    seq_len : ndarray of int64
        Sequence length ``L`` (number of neighbours).
    disc_count : ndarray of int64
        Number of distinct discontinuities (breaks).
    disc_first : ndarray of int64
        Number of neighbours in segment 1 (before the first break); 0 when no break.
    disc_sigma : ndarray of float64
        Noise level used (NaN when the sequence was not tested).
    disc_threshold : ndarray of float64
        ``t_kF`` of the FDR step, NaN when no coefficient is significant.
    disc_status : ndarray of uint8
        :data:`STATUS_NAMES` codes.
    n_coeffs : ndarray of int64
        Number ``m`` of detail coefficients that took part (0 when not tested).
    break_offsets : ndarray of int64, shape (n + 1,)
        CSR offsets into ``breaks``.
    breaks : ndarray of int64
        Breaks of each particle in increasing order: ``b`` means the discontinuity lies
        between neighbours ``b`` and ``b + 1`` (1-based), i.e. ``b`` neighbours precede it.
    options : dict
        The settings used (``q``, ``sigma``, ``fdr_quantile``, ``coefficients``).
    null : NullFit or None
        The fitted null of ``fdr_quantile="calibrated"`` (None otherwise).
    """

    seq_len: np.ndarray
    disc_count: np.ndarray
    disc_first: np.ndarray
    disc_sigma: np.ndarray
    disc_threshold: np.ndarray
    disc_status: np.ndarray
    n_coeffs: np.ndarray
    break_offsets: np.ndarray
    breaks: np.ndarray
    options: dict = field(default_factory=dict)
    null: NullFit | None = None

    def breaks_of(self, c: int) -> np.ndarray:
        """Return the breaks of particle (row) ``c``."""
        return self.breaks[self.break_offsets[c] : self.break_offsets[c + 1]]

    def break_table(self) -> dict[str, np.ndarray]:
        """One row per break: ``row`` (particle row) and ``break`` (for the flagged CSV)."""
        rows = np.repeat(np.arange(self.n, dtype=np.int64), np.diff(self.break_offsets))
        return {"row": rows, "break": self.breaks}

    def columns(self) -> dict[str, np.ndarray]:
        """Return the per-particle output arrays under their output names."""
        return {
            "seq_len": self.seq_len,
            "disc_count": self.disc_count,
            "disc_first": self.disc_first,
            "disc_sigma": self.disc_sigma,
            "disc_threshold": self.disc_threshold,
            "disc_status": self.disc_status,
        }


def support_start(k: np.ndarray | int, filter_len: int) -> np.ndarray | int:
    """First sample of the support of detail ``d_k`` under pywt's periodization.

    ``d_k`` of a filter of length ``F`` combines the samples ``2k + 1 - F/2`` to
    ``2k + F/2`` (modulo the padded length ``n``); pinned by the impulse test in
    ``tests/test_wavelets_fdr.py``.
    """
    return 2 * np.asarray(k) + 1 - filter_len // 2


def inside_range(length: np.ndarray | int, filter_len: int) -> tuple:
    """Range ``[k_lo, k_hi)`` of the detail coefficients whose support is inside ``L`` samples.

    Support ``[2k + 1 - F/2, 2k + F/2]`` inside ``[0, L - 1]`` gives
    ``k_lo = F // 4`` and ``k_hi = (L - 1 - F/2) // 2 + 1`` (``k_hi <= k_lo``: none).
    """
    length = np.asarray(length, dtype=np.int64)
    k_lo = filter_len // 4
    k_hi = np.maximum((length - 1 - filter_len // 2) // 2 + 1, k_lo)
    return k_lo, k_hi


def norm_isf(p):
    """Upper standard-normal quantile, ``scipy.stats.norm.isf(p)`` bit for bit (0 < p < 1).

    From :mod:`scipy.special` (what ``scipy.stats`` computes it with), so that a run does
    not import ``scipy.stats`` (its cost: docs/performance.md).
    """
    return -ndtri(p) + 0.0  # + 0.0: as scipy.stats' loc, so -0.0 is 0.0


def t_isf(p, df):
    """Upper Student-t quantile, ``scipy.stats.t.isf(p, df)`` bit for bit (0 < p < 1, df > 0)."""
    return -stdtrit(df, p) + 0.0


def fdr_quantiles(m: int, q: float, kind: str) -> np.ndarray:
    """``z(q k / (2 m))`` for ``k = 1..m``: the FDR threshold multipliers of sigma.

    ``kind="normal"``: upper standard-normal quantile; ``"t"``: upper Student-t quantile with
    ``m - 1`` degrees of freedom (NaN for ``m = 1``: nothing can be significant).
    """
    k = np.arange(1, m + 1, dtype=np.float64)
    p = q * k / (2 * m)
    if kind == "normal":
        return norm_isf(p)
    if m < 2:
        return np.full(m, np.nan)
    return t_isf(p, m - 1)


@dataclass(frozen=True)
class NullFit:
    """The Student-t null of ``fdr_quantile="calibrated"``, fitted to one frame.

    Attributes
    ----------
    dof : float
        Degrees of freedom ``nu`` of the fitted null (``inf``: Gaussian).
    fit_m : int
        The number of coefficients ``m`` of the particles the fit used (per-particle sigma:
        the most common ``m``; pooled sigma: 0, every particle).
    fit_quantile : float
        The frame's ``NULL_FIT_LEVEL`` quantile of ``|d| / sigma`` that the fit matched.
    multipliers : dict
        ``m -> c(m)``: the factor on the normal FDR thresholds for ``m`` coefficients.
    """

    dof: float
    fit_m: int
    fit_quantile: float
    multipliers: dict


def _null_draw(inv_dof: float, shape: tuple, seed: tuple) -> np.ndarray:
    """``|e|`` for Student-t noise ``e`` with ``1 / inv_dof`` degrees of freedom (0: normal)."""
    rng = np.random.default_rng([NULL_SEED, *seed])
    if inv_dof == 0.0:
        return np.abs(rng.standard_normal(shape))
    return np.abs(rng.standard_t(1.0 / inv_dof, shape))


def _null_scale(inv_dof: float) -> float:
    """``median |e| / MAD_NORMAL``: the sigma the detector estimates for the null noise."""
    if inv_dof == 0.0:
        return float(norm_isf(0.25)) / MAD_NORMAL
    return float(t_isf(0.25, 1.0 / inv_dof)) / MAD_NORMAL


def _row_median(absd: np.ndarray) -> np.ndarray:
    """Median of each row (the mean of the two middle values for even lengths)."""
    return np.median(absd, axis=1)


@lru_cache(maxsize=256)
def _fit_table(m: int, per_particle: bool) -> np.ndarray:
    """Model ``NULL_FIT_LEVEL`` quantile of ``|d| / sigma`` for every :data:`NULL_INV_DOF`.

    Per-particle sigma: Monte-Carlo over :data:`NULL_FIT_ROWS` null sequences of ``m``
    coefficients, each standardised by its own median (the ratio's law depends on ``m``).
    Pooled sigma: the exact quantile of ``|t_nu|`` over its own median.
    """
    out = np.empty(len(NULL_INV_DOF))
    upper = (1.0 - NULL_FIT_LEVEL) / 2
    for i, a in enumerate(NULL_INV_DOF):
        if per_particle:
            absd = _null_draw(a, (NULL_FIT_ROWS, m), (m, i, 0))
            z = absd / (_row_median(absd)[:, None] / MAD_NORMAL)
            out[i] = np.quantile(z, NULL_FIT_LEVEL)
        else:
            tail = norm_isf(upper) if a == 0.0 else t_isf(upper, 1.0 / a)
            out[i] = tail / _null_scale(a)
    return out


@lru_cache(maxsize=4096)
def null_multiplier(m: int, q: float, inv_dof: float, per_particle: bool) -> float:
    """Factor ``c(m)`` on the normal FDR thresholds that gives a false-alarm rate ``q``.

    :data:`NULL_ROWS` null sequences of ``m`` Student-t coefficients (``1 / inv_dof``
    degrees of freedom, 0 the Gaussian) are standardised as the detector does (their own
    median, or the noise's exact sigma for pooled sigma). A sequence is flagged at factor
    ``c`` when some ``|d|_(k) >= c sigma z(q k / 2m)``, i.e. when
    ``c <= max_k |d|_(k) / (sigma z(q k / 2m))``; ``c(m)`` is the ``1 - q`` quantile of that
    maximum, so a fraction ``q`` of null sequences is flagged (the FDR of an all-null
    sequence is its false-alarm rate). ``m < 2`` with per-particle sigma: ``inf``.
    """
    if m < 1 or (per_particle and m < 2):
        return float("inf")
    idx = NULL_INV_DOF.index(inv_dof)
    absd = _null_draw(inv_dof, (NULL_ROWS, m), (m, idx, 1))
    sig = _row_median(absd)[:, None] / MAD_NORMAL if per_particle else _null_scale(inv_dof)
    z = -np.sort(-absd / sig, axis=1)
    ratio = np.max(z / fdr_quantiles(m, q, "normal")[None, :], axis=1)
    return float(np.quantile(ratio, 1.0 - q))


def _m_nodes(m: int) -> tuple[int, int]:
    """The two nodes of the geometric ``m`` grid around ``m`` (``m`` itself up to 16)."""
    if m <= NULL_EXACT_M:
        return m, m
    j = np.floor(np.log(m / NULL_EXACT_M) / np.log(NULL_M_RATIO))
    lo = int(round(NULL_EXACT_M * NULL_M_RATIO**j))
    hi = int(round(NULL_EXACT_M * NULL_M_RATIO ** (j + 1)))
    if lo > m:  # rounding
        lo, hi = int(round(NULL_EXACT_M * NULL_M_RATIO ** (j - 1))), lo
    if hi <= m:
        lo, hi = hi, int(round(NULL_EXACT_M * NULL_M_RATIO ** (j + 2)))
    return lo, hi


def _multiplier(m: int, q: float, inv_dof: float, per_particle: bool) -> float:
    """:func:`null_multiplier`, exact up to ``m = 16``, beyond interpolated in ``log m``.

    ``c(m)`` varies slowly with ``m``; the nodes ``16 * 1.25**j`` keep a 3D frame (``m``
    from about 40 to 90) to five Monte-Carlo tables instead of fifty.
    """
    lo, hi = _m_nodes(m)
    c_lo = null_multiplier(lo, q, inv_dof, per_particle)
    if hi == lo or m == lo:
        return c_lo
    c_hi = null_multiplier(hi, q, inv_dof, per_particle)
    w = np.log(m / lo) / np.log(hi / lo)
    return float((1 - w) * c_lo + w * c_hi)


def fit_null(z: np.ndarray, m: np.ndarray, q: float, per_particle: bool) -> NullFit:
    """Fit the Student-t null of ``fdr_quantile="calibrated"`` to one frame (docs/detector.md).

    Parameters
    ----------
    z : ndarray of float
        ``|d| / sigma`` of every tested coefficient of the frame (degenerate particles left
        out), in any order.
    m : ndarray of int
        The number of coefficients of the particle each ``z`` belongs to (same length).
    q : float
        FDR rate.
    per_particle : bool
        Whether sigma is each particle's own median (True) or pooled over the frame.

    Returns
    -------
    NullFit
        The fitted ``nu`` (the grid :data:`NULL_INV_DOF` node whose model quantile at
        :data:`NULL_FIT_LEVEL` is closest to the frame's) and ``c(m)`` for every ``m``.

    Notes
    -----
    Efron's empirical null in spirit: only the body of the frame's ``|d| / sigma`` (its 90%
    quantile) is fitted, so a few percent of coefficients carrying real jumps barely move
    it; the tail then follows the fitted Student-t law instead of the Gaussian.
    """
    z = np.asarray(z, dtype=np.float64)
    m = np.asarray(m, dtype=np.int64)
    if z.size == 0:
        return NullFit(dof=float("nan"), fit_m=0, fit_quantile=float("nan"), multipliers={})
    if per_particle:
        values, counts = np.unique(m, return_counts=True)
        fit_m = int(values[np.argmax(counts)])  # the m holding most coefficients
        sample = z[m == fit_m]
    else:
        fit_m, sample = 0, z
    level = float(np.quantile(sample, NULL_FIT_LEVEL))
    table = _fit_table(max(fit_m, 1), per_particle)
    inv_dof = NULL_INV_DOF[int(np.argmin(np.abs(table - level)))]
    dof = float("inf") if inv_dof == 0.0 else 1.0 / inv_dof
    mult = {int(k): _multiplier(int(k), q, inv_dof, per_particle) for k in np.unique(m)}
    return NullFit(dof=dof, fit_m=fit_m, fit_quantile=level, multipliers=mult)


def _check_options(values, offsets, q, sigma, fdr_quantile, coefficients):
    if sigma not in _SIGMA:
        raise SettingsError(f"sigma must be one of {_SIGMA}, got {sigma!r}")
    if fdr_quantile not in _QUANTILE:
        raise SettingsError(f"fdr_quantile must be one of {_QUANTILE}, got {fdr_quantile!r}")
    if coefficients not in _COEFFS:
        raise SettingsError(f"coefficients must be one of {_COEFFS}, got {coefficients!r}")
    if fdr_quantile == "calibrated" and coefficients != "inside":
        raise SettingsError(
            "fdr_quantile 'calibrated' models the inside coefficients only: "
            f"it needs coefficients 'inside', got {coefficients!r}"
        )
    try:
        q = float(q)
    except (TypeError, ValueError) as exc:
        raise SettingsError(f"FDR rate q must be a number, got {q!r}") from exc
    if not 0.0 < q < 1.0:
        raise SettingsError(f"FDR rate q must lie in (0, 1), got {q}")
    values = np.asarray(values, dtype=np.float64).reshape(-1)
    offsets = np.asarray(offsets)
    if offsets.ndim != 1 or offsets.size < 1 or offsets.dtype.kind not in "iu":
        raise SettingsError("offsets must be a 1D integer CSR offset array")
    offsets = offsets.astype(np.int64)
    if offsets[0] != 0 or offsets[-1] != values.size or np.any(np.diff(offsets) < 0):
        raise SettingsError("offsets must rise from 0 to the number of sequence values")
    if not np.all(np.isfinite(values)):
        raise InputError(None, "sequence values hold NaN or infinite values")
    return values, offsets, q


def _result(n, lengths, status, sigma_out, thr, m_out, rows, brk, options, null=None):
    """Assemble the result from per-particle arrays and (row, break) pairs."""
    if rows.size:
        base = int(lengths.max()) + 1
        key = np.unique(rows * base + brk)
        rows, brk = key // base, key % base
    count = np.bincount(rows, minlength=n).astype(np.int64)
    boff = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(count, out=boff[1:])
    first = np.zeros(n, dtype=np.int64)
    has = count > 0
    first[has] = brk[boff[:-1][has]]
    return DiscontinuityResult(
        seq_len=lengths.astype(np.int64),
        disc_count=count,
        disc_first=first,
        disc_sigma=sigma_out,
        disc_threshold=thr,
        disc_status=status.astype(np.uint8),
        n_coeffs=m_out,
        break_offsets=boff,
        breaks=brk.astype(np.int64),
        options=options,
        null=null,
    )


def sequence_scale(values: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """The robust scale of each sequence: ``median_j |s_ij|`` (0 for an empty one).

    The ``degenerate`` test compares the noise level with it (METHOD.md 3.4). Vectorised
    by sequence length: the rows of one length form a 2D block, whose two middle order
    statistics :func:`numpy.partition` finds exactly (bit-identical to a sort of each
    row, :func:`sequence_scale_reference`; a few dozen lengths per frame).
    """
    lengths = np.diff(offsets)
    scale = np.zeros(lengths.size)
    absv = np.abs(values)
    for length in np.unique(lengths[lengths > 0]):
        rows = np.flatnonzero(lengths == length)
        block = absv[offsets[rows][:, None] + np.arange(length)]
        mid = sorted({(length - 1) // 2, length // 2})
        part = np.partition(block, mid, axis=1)
        lo, hi = part[:, (length - 1) // 2], part[:, length // 2]
        scale[rows] = np.where(lo == hi, lo, (lo + hi) / 2)
    return scale


def sequence_scale_reference(values: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """:func:`sequence_scale` the obvious way: ``np.median`` of each row (tests only)."""
    lengths = np.diff(offsets)
    scale = np.zeros(lengths.size)
    for c in np.flatnonzero(lengths > 0):
        scale[c] = np.median(np.abs(values[offsets[c] : offsets[c + 1]]))
    return scale


def _padded_length(lengths: np.ndarray) -> np.ndarray:
    n = np.ones_like(lengths)
    pos = lengths > 1
    n[pos] = 1 << np.ceil(np.log2(lengths[pos])).astype(np.int64)
    return n


#: The options :func:`detect_compiled` covers (per-particle sigma, a fixed quantile table).
COMPILED_SIGMA = ("particle",)
COMPILED_QUANTILE = ("normal", "t")


@lru_cache(maxsize=4096)
def _quantiles_cached(m: int, q: float, kind: str) -> np.ndarray:
    """:func:`fdr_quantiles`, computed once per ``(m, q, kind)`` (read-only)."""
    z = fdr_quantiles(m, q, kind)
    z.flags.writeable = False
    return z


def _quantile_table(lengths: np.ndarray, q: float, kind: str, inside: bool, flen: int):
    """The quantiles of every ``m`` the tested sequences have, flat: ``z_flat, z_start, z_low``.

    ``z_flat[z_start[m] : z_start[m] + m]`` are ``z(q k / 2m)`` for ``k = 1..m`` (``-1`` in
    ``z_start`` for an ``m`` no sequence has), ``z_low[m]`` their minimum (NaN for a
    Student-t table of ``m = 1``: nothing passes). One table per distinct ``m``, as the numpy
    path builds them (not one per possible ``m``, quadratic in the longest sequence).
    """
    present = np.flatnonzero(np.bincount(lengths))
    present = present[present >= MIN_LENGTH]
    if inside:
        ms = np.unique(inside_range(present, flen)[1] - inside_range(present, flen)[0])
    else:
        ms = np.unique(_padded_length(present) // 2)
    z_start = np.full(int(ms.max()) + 1 if ms.size else 1, -1, dtype=np.int64)
    z_low = np.full(z_start.size, np.nan)
    chunks, pos = [], 0
    for m in ms:
        z = _quantiles_cached(int(m), q, kind)
        z_start[m], z_low[m] = pos, np.min(z)
        chunks.append(z)
        pos += int(m)
    z_flat = np.concatenate(chunks) if chunks else np.zeros(0)
    return z_flat, z_start, z_low


def _use_threads() -> bool:
    """Whether :func:`detect` splits the sequences over numba's threads.

    With more than one thread by :func:`dsph_post.sph._compiled.threads`, the rule every
    threaded kernel follows: the main thread only, numba's fork-safe threading layer (a
    ``--jobs`` worker forked after the parent ran threaded code is safe; the workers run
    one thread each anyway).
    """
    from ..sph._compiled import threads

    return threads() > 1


def detect(
    values: np.ndarray,
    offsets: np.ndarray,
    *,
    q: float = 0.025,
    sigma: str = "particle",
    fdr_quantile: str = "normal",
    coefficients: str = "inside",
) -> DiscontinuityResult:
    """Find the discontinuities of every sequence (METHOD.md section 3): the fast path.

    The compiled per-sequence kernel (:func:`detect_compiled`) for per-particle sigma with
    the normal or Student-t quantile (either ``coefficients``), the vectorised numpy
    :func:`detect_numpy` for the rest; both give the same result bit for bit. Same
    parameters, returns and errors as :func:`detect_numpy`.
    """
    values, offsets, q = _check_options(values, offsets, q, sigma, fdr_quantile, coefficients)
    if sigma in COMPILED_SIGMA and fdr_quantile in COMPILED_QUANTILE:
        return _detect_compiled(values, offsets, q, fdr_quantile, coefficients, None)
    return _detect_numpy(values, offsets, q, sigma, fdr_quantile, coefficients)


def detect_compiled(
    values: np.ndarray,
    offsets: np.ndarray,
    *,
    q: float = 0.025,
    sigma: str = "particle",
    fdr_quantile: str = "normal",
    coefficients: str = "inside",
    parallel: bool | None = None,
) -> DiscontinuityResult:
    """:func:`detect` by the compiled kernel (:mod:`dsph_post.wavelets._numba_fdr`).

    One pass per sequence (pad, DWT, median, FDR, location), bit-identical to
    :func:`detect_numpy`. ``parallel``: split the sequences over numba's threads (None:
    :func:`_use_threads`, i.e. with more than one thread on the main thread); the
    result is the same for any thread count.
    Only ``sigma="particle"`` with ``fdr_quantile`` ``"normal"`` or ``"t"``
    (:data:`COMPILED_SIGMA`, :data:`COMPILED_QUANTILE`): a pooled sigma or a fitted null
    depends on the whole frame.

    Raises
    ------
    SettingsError
        An invalid option, one the kernel does not cover, or malformed offsets.
    InputError
        NaN or infinite sequence values.
    """
    values, offsets, q = _check_options(values, offsets, q, sigma, fdr_quantile, coefficients)
    if sigma not in COMPILED_SIGMA or fdr_quantile not in COMPILED_QUANTILE:
        raise SettingsError(
            f"the compiled detector covers sigma {COMPILED_SIGMA} with fdr_quantile "
            f"{COMPILED_QUANTILE}; got sigma {sigma!r}, fdr_quantile {fdr_quantile!r} "
            "(use detect or detect_numpy)"
        )
    return _detect_compiled(values, offsets, q, fdr_quantile, coefficients, parallel)


def _detect_compiled(values, offsets, q, fdr_quantile, coefficients, parallel):
    """:func:`detect_compiled` on checked arguments."""
    from ..sph._compiled import call as compiled_call
    from ..sph._compiled import forksafe_layer
    from . import _numba_fdr

    options = dict(q=q, sigma="particle", fdr_quantile=fdr_quantile, coefficients=coefficients)
    wav = pywt.Wavelet(WAVELET)
    filt = np.asarray(wav.dec_hi, dtype=np.float64)
    lengths = np.diff(offsets)
    inside = coefficients == "inside"
    z_flat, z_start, z_low = _quantile_table(lengths, q, fdr_quantile, inside, wav.dec_len)
    if parallel is None:
        parallel = _use_threads()
    if parallel:
        forksafe_layer()  # before numba starts its threads (an explicit parallel=True)
    kernel = _numba_fdr.detect_rows_parallel if parallel else _numba_fdr.detect_rows
    status, sig, thr, m_out, count, first, boff, brk = compiled_call(
        kernel,
        values,
        offsets,
        filt,
        inside,
        MIN_LENGTH,
        MAD_NORMAL,
        DEGENERATE_RTOL,
        z_flat,
        z_start,
        z_low,
    )
    return DiscontinuityResult(
        seq_len=lengths.astype(np.int64),
        disc_count=count,
        disc_first=first,
        disc_sigma=sig,
        disc_threshold=thr,
        disc_status=status,
        n_coeffs=m_out,
        break_offsets=boff,
        breaks=brk,
        options=options,
        null=None,
    )


def detect_numpy(
    values: np.ndarray,
    offsets: np.ndarray,
    *,
    q: float = 0.025,
    sigma: str = "particle",
    fdr_quantile: str = "normal",
    coefficients: str = "inside",
) -> DiscontinuityResult:
    """Find the discontinuities of every sequence (METHOD.md section 3), vectorised numpy.

    Every option; :func:`detect` uses it for those the compiled kernel does not cover
    (``sigma="pooled"``, ``fdr_quantile="calibrated"``: one noise level or null per frame).

    Parameters
    ----------
    values : ndarray of float
        Sequence values in CSR order (paper eqn 3, :func:`dsph_post.sph.sequences.sequences`).
    offsets : ndarray of int, shape (n + 1,)
        CSR offsets: sequence ``c`` is ``values[offsets[c]:offsets[c + 1]]``.
    q : float
        FDR rate (0.025).
    sigma : {"particle", "pooled"}
        Noise level per particle (paper) or pooled over all tested particles.
    fdr_quantile : {"normal", "t", "calibrated"}
        Quantile of the FDR thresholds: standard normal, Student-t with ``m - 1`` dof, or
        the normal one scaled to a false-alarm rate ``q`` under the frame's fitted Student-t
        null (:func:`fit_null`; needs ``coefficients="inside"``).
    coefficients : {"inside", "all"}
        Only the details whose support is inside the real samples (default), or all ``n/2``.

    Returns
    -------
    DiscontinuityResult

    Raises
    ------
    SettingsError
        An invalid option or malformed offsets.
    InputError
        NaN or infinite sequence values.

    Notes
    -----
    One batched ``pywt.dwt(..., axis=-1)`` per padded length; the median, the FDR step and
    the location use sorts and gathers over the padded ``(P, n/2)`` coefficient blocks.
    """
    values, offsets, q = _check_options(values, offsets, q, sigma, fdr_quantile, coefficients)
    return _detect_numpy(values, offsets, q, sigma, fdr_quantile, coefficients)


def _detect_numpy(values, offsets, q, sigma, fdr_quantile, coefficients) -> DiscontinuityResult:
    """:func:`detect_numpy` on checked arguments."""
    options = dict(q=q, sigma=sigma, fdr_quantile=fdr_quantile, coefficients=coefficients)
    wav = pywt.Wavelet(WAVELET)
    flen = wav.dec_len
    lengths = np.diff(offsets)
    n_seq = lengths.size
    status = np.full(n_seq, OK, dtype=np.uint8)
    status[lengths < MIN_LENGTH] = TOO_SHORT
    status[lengths == 0] = ISOLATED
    sigma_out = np.full(n_seq, np.nan)
    thr = np.full(n_seq, np.nan)
    m_out = np.zeros(n_seq, dtype=np.int64)
    scale = sequence_scale(values, offsets)
    tested = np.nonzero(status == OK)[0]
    npad = _padded_length(lengths)

    # pass 1: the coefficients of every padded length (one batched dwt each)
    groups = []
    for n in np.unique(npad[tested]):
        rows = tested[npad[tested] == n]
        length = lengths[rows]
        col = np.minimum(np.arange(n)[None, :], length[:, None] - 1)
        x = values[offsets[rows][:, None] + col]
        _, d = pywt.dwt(x, wav, mode="periodization", axis=-1)
        k = np.arange(n // 2)[None, :]
        if coefficients == "inside":
            k_lo, k_hi = inside_range(length, flen)
            use = (k >= k_lo) & (k < k_hi[:, None])
        else:
            use = np.ones(d.shape, dtype=bool)
        groups.append((int(n), rows, length, x, np.abs(d), use))

    if sigma == "pooled" and groups:
        pooled = np.median(np.concatenate([a[u] for *_, a, u in groups])) / MAD_NORMAL

    # noise level and degenerate test of every group (the calibrated null needs all of them)
    sigmas = []
    for _, rows, _, _, absd, use in groups:
        m = use.sum(axis=1)
        m_out[rows] = m
        if sigma == "pooled":
            sig = np.full(rows.size, pooled)
        else:
            srt = np.sort(np.where(use, absd, np.inf), axis=1)
            lo = np.take_along_axis(srt, ((m - 1) // 2)[:, None], axis=1)[:, 0]
            hi = np.take_along_axis(srt, (m // 2)[:, None], axis=1)[:, 0]
            sig = (lo + hi) / 2 / MAD_NORMAL
        sigma_out[rows] = sig
        degenerate = sig <= DEGENERATE_RTOL * scale[rows]
        status[rows[degenerate]] = DEGENERATE
        sigmas.append((m, sig, degenerate))

    null = None
    if fdr_quantile == "calibrated":
        z_all, m_all = [], []
        for (*_, absd, use), (m, sig, degenerate) in zip(groups, sigmas, strict=True):
            keep = use & ~degenerate[:, None]
            z_all.append((absd / np.where(degenerate, 1.0, sig)[:, None])[keep])
            m_all.append(np.broadcast_to(m[:, None], use.shape)[keep])
        cat_or_empty = (lambda a: np.concatenate(a)) if z_all else (lambda a: np.zeros(0))
        null = fit_null(cat_or_empty(z_all), cat_or_empty(m_all), q, sigma == "particle")

    brk_rows, brk_vals = [], []
    for (n, rows, length, x, absd, use), (m, sig, degenerate) in zip(groups, sigmas, strict=True):
        half = n // 2
        # FDR step: |d| sorted descending (ties by index), thresholds t_k = sigma z(qk/2m)
        order = np.argsort(np.where(use, -absd, np.inf), axis=1, kind="stable")
        dsort = np.take_along_axis(absd, order, axis=1)
        # one table row per distinct m (not per particle, and not one per possible m, which
        # would be quadratic in the padded length)
        m_values, m_row = np.unique(m, return_inverse=True)
        ztab = np.full((m_values.size, half), np.nan)
        for i, mm in enumerate(m_values):
            if null is None:
                ztab[i, :mm] = fdr_quantiles(int(mm), q, fdr_quantile)
            else:
                c = null.multipliers.get(int(mm), np.inf)  # a degenerate-only m: never used
                ztab[i, :mm] = c * fdr_quantiles(int(mm), q, "normal")
        t = sig[:, None] * ztab[m_row]
        kk = np.arange(1, half + 1)[None, :]
        crit = (dsort >= t) & ~degenerate[:, None]  # NaN thresholds (k > m) compare False
        k_f = np.max(np.where(crit, kk, 0), axis=1)
        has = k_f > 0
        thr[rows[has]] = t[has, k_f[has] - 1]

        # location: the largest |x_(b+1) - x_b| inside each significant support window
        r_sig, c_sig = np.nonzero(kk <= k_f[:, None])
        if r_sig.size == 0:
            continue
        k_sig = order[r_sig, c_sig]
        cand = (support_start(k_sig, flen)[:, None] + np.arange(flen - 1)[None, :]) % n
        xr = x[r_sig]
        jump = np.abs(
            np.take_along_axis(xr, (cand + 1) % n, axis=1) - np.take_along_axis(xr, cand, axis=1)
        )
        b0 = cand[np.arange(cand.shape[0]), np.argmax(jump, axis=1)]
        valid = b0 <= length[r_sig] - 2  # a break into the padding or the wrap is dropped
        brk_rows.append(rows[r_sig[valid]])
        brk_vals.append(b0[valid] + 1)

    cat = (lambda a: np.concatenate(a)) if brk_rows else (lambda a: np.zeros(0, np.int64))
    return _result(
        n_seq, lengths, status, sigma_out, thr, m_out, cat(brk_rows), cat(brk_vals), options, null
    )


def detect_reference(
    values: np.ndarray,
    offsets: np.ndarray,
    *,
    q: float = 0.025,
    sigma: str = "particle",
    fdr_quantile: str = "normal",
    coefficients: str = "inside",
) -> DiscontinuityResult:
    """Detect as :func:`detect` does, with a plain loop over the particles (reference).

    Each sequence gets its own ``pywt.dwt``; the median, the FDR step and the location
    are written out directly from METHOD.md section 3. Same parameters, same outputs.
    """
    values, offsets, q = _check_options(values, offsets, q, sigma, fdr_quantile, coefficients)
    options = dict(q=q, sigma=sigma, fdr_quantile=fdr_quantile, coefficients=coefficients)
    wav = pywt.Wavelet(WAVELET)
    flen = wav.dec_len
    n_seq = offsets.size - 1
    lengths = np.diff(offsets)
    status = np.zeros(n_seq, dtype=np.uint8)
    sigma_out = np.full(n_seq, np.nan)
    thr = np.full(n_seq, np.nan)
    m_out = np.zeros(n_seq, dtype=np.int64)

    details = {}
    for c in range(n_seq):  # reference implementation: loop over particles on purpose
        seq = values[offsets[c] : offsets[c + 1]]
        L = seq.size
        if L == 0:
            status[c] = ISOLATED
            continue
        if L < MIN_LENGTH:
            status[c] = TOO_SHORT
            continue
        n = 1
        while n < L:
            n *= 2
        x = np.concatenate([seq, np.full(n - L, seq[-1])])
        _, d = pywt.dwt(x, wav, mode="periodization")
        if coefficients == "inside":
            ks = np.arange(flen // 4, (L - 1 - flen // 2) // 2 + 1)
        else:
            ks = np.arange(n // 2)
        details[c] = (x, ks, np.abs(d[ks]))
    if sigma == "pooled" and details:
        pooled = np.median(np.concatenate([v[2] for v in details.values()])) / MAD_NORMAL

    for c, (x, ks, absd) in details.items():
        m_out[c] = ks.size
        sigma_out[c] = pooled if sigma == "pooled" else np.median(absd) / MAD_NORMAL
        if sigma_out[c] <= DEGENERATE_RTOL * np.median(np.abs(x[: lengths[c]])):
            status[c] = DEGENERATE
    null = None
    if fdr_quantile == "calibrated":
        z_all, m_all = [], []
        for c, (_, ks, absd) in details.items():
            if status[c] != DEGENERATE:
                z_all.extend(absd / sigma_out[c])
                m_all.extend([ks.size] * ks.size)
        null = fit_null(np.array(z_all), np.array(m_all, dtype=np.int64), q, sigma == "particle")

    brk_rows, brk_vals = [], []
    for c, (x, ks, absd) in details.items():
        L, n, m = int(lengths[c]), x.size, ks.size
        sig = sigma_out[c]
        if status[c] == DEGENERATE:
            continue
        order = np.argsort(-absd, kind="stable")
        if null is None:
            t = sig * fdr_quantiles(m, q, fdr_quantile)
        else:
            t = sig * (null.multipliers[m] * fdr_quantiles(m, q, "normal"))
        above = np.nonzero(absd[order] >= t)[0]
        if above.size == 0:
            continue
        k_f = int(above[-1]) + 1
        thr[c] = t[k_f - 1]
        for k in ks[order[:k_f]]:
            window = [(int(support_start(k, flen)) + j) % n for j in range(flen - 1)]
            jumps = [abs(x[(b + 1) % n] - x[b]) for b in window]
            b0 = window[int(np.argmax(jumps))]
            if b0 <= L - 2:
                brk_rows.append(c)
                brk_vals.append(b0 + 1)
    return _result(
        n_seq,
        lengths,
        status,
        sigma_out,
        thr,
        m_out,
        np.asarray(brk_rows, dtype=np.int64),
        np.asarray(brk_vals, dtype=np.int64),
        options,
        null,
    )


#: Backends by name, so tests and benchmarks can compare the fast and the reference detector.
BACKENDS = {
    "fast": detect,
    "compiled": detect_compiled,
    "numpy": detect_numpy,
    "reference": detect_reference,
}
