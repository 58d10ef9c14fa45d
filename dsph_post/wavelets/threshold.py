"""The iterative coherent-vorticity threshold (paper eqn 5, METHOD.md section 5).

Given the ``N`` detail coefficients ``d`` of a transform (scalar, or the three components
of a 3D vorticity, thresholded by their magnitude ``|d|``):

* ``eps = sqrt(c sigma^2 ln N)`` (eqn 5), ``c = 2/3`` as printed in the paper (option ``2``,
  the Donoho-Johnstone / Farge value);
* ``sigma_0^2 = mean(|d|^2)`` over all details gives ``eps_0``, the **high cut**;
* ``sigma_(k+1)^2 = sum(|d|^2 over |d| < eps_k) / M`` with ``M`` the number of those
  coefficients (``variance="subset"``, the paper) or ``M = N`` (``variance="all"``, as
  Azzalini, Farge and Schneider 2005), until the relative change of ``sigma^2`` is below
  ``tol`` (1e-3) or the incoherent set stops changing; the last ``eps`` is the **low cut**.
  At most ``max_iter`` (50) re-estimations.

Coefficients with ``|d| > low cut`` are ``coherent``, with ``|d| > high cut``
``coherent_high``.

**Collapse.** When the estimate of the noise variance vanishes the iteration stops with
``collapsed = True`` instead of dividing by zero or looping:

* ``sigma_0^2 <= 1e-24 * energy`` (``energy`` the mean energy per coefficient of the whole
  field, scaling coefficients included; ``sigma_0^2`` itself when not given), fewer than
  two details (``ln N <= 0``), or all details zero: there is no noise to separate, both cuts
  are 0 and *every* coefficient is coherent (the coherent part is the whole field);
* ``sigma_(k+1)^2 <= 1e-24 * energy`` later (the coefficients below ``eps_k`` carry no
  energy, or there are none): the low cut is 0, the coefficients ``|d| > 0`` are coherent,
  the high cut stays ``eps_0``.

:func:`iterative_threshold` runs the iterations compiled
(:mod:`dsph_post.wavelets._numba_threshold`: one pass over the coefficients an iteration,
numpy's summation bit for bit); :func:`iterative_threshold_reference` loops over the
coefficients in Python, for the tests.

:func:`coherent_vorticity` is the call of the ``coherent`` stage: the transform
(``scattered``, :mod:`dsph_post.wavelets.lifting`, or ``grid``,
:mod:`dsph_post.wavelets.grid`), this threshold, and the inverse transform of the kept
coefficients, returning a :class:`CoherentResult` of per-particle arrays and per-frame
statistics (``docs/coherent.md``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError, SettingsError
from ..frame import relative_positions

__all__ = [
    "C_PAPER",
    "C_DONOHO",
    "COLLAPSE_RTOL",
    "ThresholdResult",
    "CoherentResult",
    "coherent_vorticity",
    "iterative_threshold",
    "iterative_threshold_reference",
    "threshold_eps",
    "BACKENDS",
]

#: ``c`` of eqn 5 as printed in the paper.
C_PAPER = 2.0 / 3.0
#: ``c`` of Donoho and Johnstone's universal threshold (Farge's CVS).
C_DONOHO = 2.0
#: ``sigma^2 <= COLLAPSE_RTOL * energy``: the noise estimate has collapsed.
COLLAPSE_RTOL = 1e-24

_VARIANCE = ("subset", "all")


@dataclass
class ThresholdResult:
    """Outcome of the iterative threshold (paper eqn 5).

    Attributes
    ----------
    high_cut : float
        ``eps_0`` from the variance of all details.
    low_cut : float
        The last ``eps`` (the converged threshold).
    iterations : int
        Number of re-estimations of ``sigma^2`` after ``sigma_0^2``.
    converged : bool
        The relative change fell below ``tol`` or the incoherent set stopped changing.
    collapsed : bool
        The noise estimate vanished (see the module docstring); ``converged`` is False.
    sigma2 : ndarray of float64
        ``sigma_0^2, sigma_1^2, ...``: the variance history (``low_cut`` uses the last).
    coherent : ndarray of bool, shape (N,)
        ``|d| > low_cut``.
    coherent_high : ndarray of bool, shape (N,)
        ``|d| > high_cut``.
    options : dict
        ``c``, ``variance``, ``tol``, ``max_iter``.
    """

    high_cut: float
    low_cut: float
    iterations: int
    converged: bool
    collapsed: bool
    sigma2: np.ndarray
    coherent: np.ndarray
    coherent_high: np.ndarray
    options: dict = field(default_factory=dict)

    @property
    def n(self) -> int:
        """Number ``N`` of detail coefficients."""
        return int(self.coherent.size)

    @property
    def noise_variance(self) -> float:
        """The final estimate of the noise variance ``sigma^2`` (of ``|d|``)."""
        return float(self.sigma2[-1]) if self.sigma2.size else 0.0


def threshold_eps(sigma2: float, n: int, c: float) -> float:
    """``eps = sqrt(c sigma^2 ln N)`` (paper eqn 5)."""
    return math.sqrt(c * sigma2 * math.log(n)) if n > 1 and sigma2 > 0 else 0.0


def _check(details, c, variance, tol, max_iter, energy):
    if variance not in _VARIANCE:
        raise SettingsError(f"variance must be one of {_VARIANCE}, got {variance!r}")
    try:
        c, tol, max_iter = float(c), float(tol), int(max_iter)
    except (TypeError, ValueError) as exc:
        raise SettingsError(f"c, tol and max_iter must be numbers: {exc}") from exc
    if not c > 0:
        raise SettingsError(f"threshold constant c must be positive, got {c}")
    if not tol > 0:
        raise SettingsError(f"tol must be positive, got {tol}")
    if max_iter < 1:
        raise SettingsError(f"max_iter must be at least 1, got {max_iter}")
    d = np.asarray(details, dtype=np.float64)
    if d.ndim not in (1, 2):
        raise InputError(None, f"details must have shape (N,) or (N, k), got {d.shape}")
    if not np.all(np.isfinite(d)):
        raise InputError(None, "wavelet coefficients hold NaN or infinite values")
    d2 = d * d if d.ndim == 1 else np.sum(d * d, axis=1)
    if energy is not None and not (np.isfinite(energy) and energy >= 0):
        raise InputError(None, f"energy must be finite and non-negative, got {energy}")
    return d2, c, tol, max_iter


def _result(d2, hist, eps0, eps, it, converged, collapsed, all_coherent, options):
    if all_coherent:
        coh = np.ones(d2.size, dtype=bool)
        high = coh.copy()
    else:
        coh = d2 > eps * eps
        high = d2 > eps0 * eps0
    return ThresholdResult(
        high_cut=float(eps0),
        low_cut=float(eps),
        iterations=int(it),
        converged=bool(converged),
        collapsed=bool(collapsed),
        sigma2=np.asarray(hist, dtype=np.float64),
        coherent=coh,
        coherent_high=high,
        options=options,
    )


def iterative_threshold(
    details: np.ndarray,
    *,
    c: float = C_PAPER,
    variance: str = "subset",
    tol: float = 1e-3,
    max_iter: int = 50,
    energy: float | None = None,
) -> ThresholdResult:
    """Iterate the threshold of paper eqn 5 to the low cut (compiled iterations).

    Parameters
    ----------
    details : ndarray, shape (N,) or (N, k)
        Detail coefficients; with ``k`` components the magnitude is thresholded.
    c : float
        Constant of eqn 5 (2/3, the paper; 2, Donoho-Johnstone).
    variance : {"subset", "all"}
        Divide the sum of ``|d|^2`` below the cut by the number of those coefficients
        (paper) or by ``N`` (Azzalini, Farge and Schneider 2005).
    tol : float
        Relative change of ``sigma^2`` that ends the iteration.
    max_iter : int
        Most re-estimations of ``sigma^2``.
    energy : float, optional
        Mean energy per coefficient of the whole field (sets the collapse test's scale).

    Returns
    -------
    ThresholdResult

    Raises
    ------
    SettingsError
        Invalid ``c``, ``variance``, ``tol`` or ``max_iter``.
    InputError
        Malformed or non-finite coefficients.
    """
    d2, c, tol, max_iter = _check(details, c, variance, tol, max_iter, energy)
    options = dict(c=c, variance=variance, tol=tol, max_iter=max_iter)
    n = d2.size
    s2 = float(np.mean(d2)) if n else 0.0
    scale = s2 if energy is None else float(energy)
    if n < 2 or s2 <= COLLAPSE_RTOL * scale or s2 == 0.0:
        # Nothing to separate: a noise-free field is all coherent, but a field that is zero
        # everywhere (a fluid at rest) has no coherent vorticity at all.
        return _result(d2, [s2], 0.0, 0.0, 0, False, True, scale > 0.0, options)
    lnn = math.log(n)
    eps0 = math.sqrt(c * s2 * lnn)
    from ..sph._compiled import call
    from ._numba_threshold import COLLAPSED, CONVERGED, threshold_iterations

    outcome, it, eps, hist = call(
        threshold_iterations, np.ascontiguousarray(d2), s2, eps0, lnn, c,
        variance == "subset", tol, max_iter, COLLAPSE_RTOL * scale,
    )  # fmt: skip
    hist = [s2, *hist.tolist()]
    return _result(
        d2, hist, eps0, eps, it, outcome == CONVERGED, outcome == COLLAPSED, False, options
    )


def iterative_threshold_reference(
    details: np.ndarray,
    *,
    c: float = C_PAPER,
    variance: str = "subset",
    tol: float = 1e-3,
    max_iter: int = 50,
    energy: float | None = None,
) -> ThresholdResult:
    """The threshold of :func:`iterative_threshold` with plain loops over the coefficients.

    Same parameters and result; written out from the paper's description (reference).
    """
    d2, c, tol, max_iter = _check(details, c, variance, tol, max_iter, energy)
    options = dict(c=c, variance=variance, tol=tol, max_iter=max_iter)
    values = [float(v) for v in d2]
    n = len(values)
    s2 = sum(values) / n if n else 0.0
    scale = s2 if energy is None else float(energy)
    if n < 2 or s2 <= COLLAPSE_RTOL * scale or s2 == 0.0:
        # Nothing to separate: a noise-free field is all coherent, but a field that is zero
        # everywhere (a fluid at rest) has no coherent vorticity at all.
        return _result(d2, [s2], 0.0, 0.0, 0, False, True, scale > 0.0, options)
    hist = [s2]
    eps = threshold_eps(s2, n, c)
    eps0 = eps
    for it in range(1, max_iter + 1):
        below = [v for v in values if v < eps * eps]
        total = 0.0
        for v in below:
            total += v
        m = n if variance == "all" else len(below)
        s2_new = total / m if m else 0.0
        hist.append(s2_new)
        if s2_new <= COLLAPSE_RTOL * scale:
            return _result(d2, hist, eps0, 0.0, it, False, True, False, options)
        new_eps = threshold_eps(s2_new, n, c)
        same_set = all((v < eps * eps) == (v < new_eps * new_eps) for v in values)
        eps = new_eps
        if abs(s2_new - s2) < tol * s2 or same_set:
            return _result(d2, hist, eps0, eps, it, True, False, False, options)
        s2 = s2_new
    return _result(d2, hist, eps0, eps, max_iter, False, False, False, options)


#: Backends by name, so tests can compare the fast and the reference threshold.
BACKENDS = {"fast": iterative_threshold, "reference": iterative_threshold_reference}


# --------------------------------------------------------------------------------------
# the coherent / incoherent split of a frame's vorticity (METHOD.md section 5)
# --------------------------------------------------------------------------------------

_TRANSFORMS = ("scattered", "grid")
_GRID_DETAILS = ("all", "occupied")


@dataclass
class CoherentResult:
    """Per-particle and per-frame output of :func:`coherent_vorticity`.

    Attributes
    ----------
    wavelet_coeff : ndarray, shape (n,) or (n, 3)
        The coefficient assigned to each particle (vorticity units, see ``docs/coherent.md``);
        NaN for uncaptured particles (grid).
    wavelet_level : ndarray of int64
        Level of that coefficient: 0 the scaling (approximation) coefficient, 1 the coarsest
        details, higher finer; -1 uncaptured.
    wavelet_scale : ndarray of float64
        Its scale [m] (NaN uncaptured).
    coherent, coherent_high : ndarray of bool
        ``|coefficient| > low cut`` / ``> high cut``; the scaling (approximation)
        coefficients are always coherent; uncaptured particles are neither.
    vorticity_coherent, vorticity_incoherent : ndarray, shaped like the vorticity
        Inverse transform of the coherent coefficients, and the rest.
    captured : ndarray of bool
        The particle has its own coefficient (always true for ``scattered``).
    iterations, high_cut, low_cut, converged, collapsed, sigma2
        From :class:`ThresholdResult`.
    n_details : int
        Number ``N`` of detail coefficients thresholded.
    n_coherent, n_coherent_high : int
        Coherent particles (per the masks above).
    n_coherent_coeffs : int
        Coherent detail coefficients (on the grid, also those of empty cells).
    captured_fraction : float
        Fraction of the particles captured.
    noise_sigma : float
        Recovered noise level per vorticity component [1/s]: ``sqrt(sigma^2 / k)`` of the
        last variance estimate (``k`` components).
    transform : str
        ``"scattered"`` or ``"grid"``.
    options : dict
        Every setting used.
    """

    wavelet_coeff: np.ndarray
    wavelet_level: np.ndarray
    wavelet_scale: np.ndarray
    coherent: np.ndarray
    coherent_high: np.ndarray
    vorticity_coherent: np.ndarray
    vorticity_incoherent: np.ndarray
    captured: np.ndarray
    iterations: int
    high_cut: float
    low_cut: float
    converged: bool
    collapsed: bool
    sigma2: np.ndarray
    n_details: int
    n_coherent: int
    n_coherent_high: int
    n_coherent_coeffs: int
    captured_fraction: float
    noise_sigma: float
    transform: str
    options: dict = field(default_factory=dict)

    @property
    def n(self) -> int:
        """Number of particles."""
        return int(self.captured.size)

    def columns(self) -> dict[str, np.ndarray]:
        """Per-particle output arrays under their output names (METHOD.md section 5)."""
        return {
            "wavelet_coeff": self.wavelet_coeff,
            "wavelet_level": self.wavelet_level,
            "coherent": self.coherent,
            "coherent_high": self.coherent_high,
            "vorticity_coherent": self.vorticity_coherent,
            "vorticity_incoherent": self.vorticity_incoherent,
            "captured": self.captured,
        }

    def stats(self) -> dict[str, float | int | bool | str]:
        """Per-frame statistics (for the summary CSV)."""
        return {
            "transform": self.transform,
            "iterations": self.iterations,
            "high_cut": self.high_cut,
            "low_cut": self.low_cut,
            "converged": self.converged,
            "collapsed": self.collapsed,
            "n_details": self.n_details,
            "n_coherent": self.n_coherent,
            "n_coherent_high": self.n_coherent_high,
            "captured_fraction": self.captured_fraction,
            "noise_sigma": self.noise_sigma,
        }


def _coherent_inputs(pos, volume, vorticity, dim):
    if dim not in (2, 3):
        raise SettingsError(f"dim must be 2 or 3, got {dim!r}")
    pos = np.asarray(pos, dtype=np.float64)
    if pos.ndim != 2 or pos.shape[1] not in (dim, 3):
        raise InputError(None, f"positions must have shape (n, {dim}) or (n, 3), got {pos.shape}")
    if dim == 2 and pos.shape[1] == 3:
        pos = pos[:, [0, 2]]  # 2D runs live in the x-z plane
    n = pos.shape[0]
    volume = np.asarray(volume, dtype=np.float64)
    if volume.shape != (n,):
        raise InputError(None, f"volume must have shape ({n},), got {volume.shape}")
    vort = np.asarray(vorticity, dtype=np.float64)
    if dim == 2 and vort.shape == (n, 3):
        vort = vort[:, 1]  # the 2D scalar is the y component (METHOD.md section 4)
    want = (n,) if dim == 2 else (n, 3)
    if vort.shape != want:
        raise InputError(None, f"vorticity must have shape {want} for dim {dim}, got {vort.shape}")
    if not np.all(np.isfinite(vort)):
        raise InputError(None, "vorticity holds NaN or infinite values")
    if n and (not np.all(np.isfinite(volume)) or np.any(volume <= 0)):
        raise InputError(None, "particle volumes must be finite and positive")
    if not np.all(np.isfinite(pos)):
        raise InputError(None, "particle positions hold NaN or infinite values")
    # relative to a local origin: tree centroids and grid cells do not move with the case
    return relative_positions(pos), volume, vort


def coherent_vorticity(
    pos: np.ndarray,
    volume: np.ndarray,
    vorticity: np.ndarray,
    dim: int,
    *,
    transform: str = "scattered",
    dp: float | None = None,
    wavelet: str | None = None,
    level: int | None = None,
    grid_details: str = "occupied",
    cell: float | str = 1.0,
    c: float = C_PAPER,
    variance: str = "subset",
    tol: float = 1e-3,
    max_iter: int = 50,
) -> CoherentResult:
    """Split a frame's vorticity into coherent and incoherent parts (METHOD.md section 5).

    Parameters
    ----------
    pos : ndarray, shape (n, 3) or (n, dim)
        Fluid particle positions; in 2D the x and z columns of an ``(n, 3)`` array are used.
    volume : ndarray, shape (n,)
        Particle volumes ``V_i = m_i / rho_i`` (the weights of the scattered transform).
    vorticity : ndarray
        2D: ``(n,)`` (or ``(n, 3)``, of which the y component is used); 3D: ``(n, 3)``.
    dim : {2, 3}
        Spatial dimension of the run.
    transform : {"scattered", "grid"}
        The scattered lifting transform (default) or the paper's grid transform.
    dp : float, optional
        Particle spacing: the grid's cell size (required for ``grid``).
    wavelet : str, optional
        ``grid``: ``"sym3"`` (default) or ``"bior1.3"`` (or any pywt wavelet);
        ``scattered``: only ``"haar"`` (the default).
    level : int, optional
        ``grid``: number of decomposition levels (default pywt's maximum for the grid).
    grid_details : {"occupied", "all"}
        ``grid``: threshold only the detail coefficients whose dyadic block holds a
        particle (the default, as the stage's: the exact zeros of the empty cells otherwise
        drag sigma^2 to 0 and the iteration collapses on a partly filled tank), or every
        detail of the grid, the empty cells' included (the paper's literal reading).
    cell : float or "auto"
        ``grid``: the cell edge in units of ``dp`` (1, the default), or ``"auto"``, a
        power-of-two grid fitted to the domain (:func:`dsph_post.wavelets.grid.grid_cell_size`).
    c, variance, tol, max_iter
        The threshold's settings (:func:`iterative_threshold`).

    Returns
    -------
    CoherentResult

    Raises
    ------
    SettingsError
        An invalid option.
    InputError
        Malformed or non-finite positions, volumes or vorticity.

    Notes
    -----
    ``scattered``: :mod:`dsph_post.wavelets.lifting` with weights ``V_i / mean(V)``, so the
    coefficients are in vorticity units and i.i.d. noise of standard deviation ``sigma``
    gives coefficients of standard deviation ``sigma`` (for equal volumes); orthonormality
    and Parseval hold in ``sum V_i f_i g_i`` up to that constant factor. ``grid``: see
    :mod:`dsph_post.wavelets.grid`.
    """
    if transform not in _TRANSFORMS:
        raise SettingsError(f"transform must be one of {_TRANSFORMS}, got {transform!r}")
    pos, volume, vort = _coherent_inputs(pos, volume, vorticity, dim)
    options = dict(
        transform=transform,
        dp=dp,
        wavelet=wavelet,
        level=level,
        c=c,
        variance=variance,
        tol=tol,
        max_iter=max_iter,
    )
    if grid_details not in _GRID_DETAILS:
        raise SettingsError(f"grid_details must be one of {_GRID_DETAILS}, got {grid_details!r}")
    if transform == "grid":
        options["grid_details"] = grid_details
        options["cell"] = cell
        return _grid_coherent(
            pos,
            vort,
            dim,
            dp=dp,
            cell=cell,
            wavelet=wavelet,
            level=level,
            details=grid_details,
            threshold_options=dict(c=c, variance=variance, tol=tol, max_iter=max_iter),
            options=options,
        )
    if wavelet not in (None, "haar"):
        raise SettingsError(
            f"the scattered transform is an unbalanced Haar lifting; wavelet {wavelet!r} "
            "applies to transform = grid only"
        )
    from .lifting import build_tree, forward, inverse, per_particle

    n = pos.shape[0]
    k = 1 if vort.ndim == 1 else vort.shape[1]
    if n == 0:
        return _empty_coherent(
            vort, "scattered", options, c=c, variance=variance, tol=tol, max_iter=max_iter
        )
    tree = build_tree(pos, volume / np.mean(volume))
    scaling, details = forward(tree, vort)
    energy = (float(np.sum(np.square(scaling))) + float(np.sum(details * details))) / n
    thr = iterative_threshold(
        details, c=c, variance=variance, tol=tol, max_iter=max_iter, energy=energy
    )
    keep = thr.coherent if details.ndim == 1 else thr.coherent[:, None]
    vort_coh = inverse(tree, scaling, np.where(keep, details, 0.0))
    coeff = per_particle(tree, scaling, details)
    lev = np.zeros(n, dtype=np.int64)
    lev[tree.detail_particle] = tree.detail_level
    scale = np.empty(n)
    scale[tree.detail_particle] = tree.detail_scale
    scale[tree.scaling_particle] = (tree.total_weight * np.mean(volume)) ** (1.0 / dim)
    scale[tree.detail_particle] *= np.mean(volume) ** (1.0 / dim)
    # the scaling (coarsest) coefficient is always kept, unless the field is zero everywhere
    nonzero = energy > 0.0
    coh = np.full(n, nonzero)
    coh[tree.detail_particle] = thr.coherent
    high = np.full(n, nonzero)
    high[tree.detail_particle] = thr.coherent_high
    return _assemble_coherent(
        thr,
        coeff,
        lev,
        scale,
        coh,
        high,
        vort_coh,
        vort,
        np.ones(n, dtype=bool),
        k,
        "scattered",
        options,
    )


def _empty_coherent(vort, transform, options, **threshold_options) -> CoherentResult:
    """The result for a frame without fluid particles (either transform)."""
    k = 1 if vort.ndim == 1 else vort.shape[1]
    thr = iterative_threshold(np.zeros((0, k)), **threshold_options)
    none = np.zeros(0, bool)
    return _assemble_coherent(
        thr, np.zeros_like(vort), np.zeros(0, np.int64), np.zeros(0), none, none,
        vort.copy(), vort, none, k, transform, options,
    )  # fmt: skip


def _assemble_coherent(
    thr, coeff, lev, scale, coh, high, vort_coh, vort, captured, k, transform, options
):
    n = captured.size
    return CoherentResult(
        wavelet_coeff=coeff,
        wavelet_level=lev,
        wavelet_scale=scale,
        coherent=coh,
        coherent_high=high,
        vorticity_coherent=vort_coh,
        vorticity_incoherent=vort - vort_coh,
        captured=captured,
        iterations=thr.iterations,
        high_cut=thr.high_cut,
        low_cut=thr.low_cut,
        converged=thr.converged,
        collapsed=thr.collapsed,
        sigma2=thr.sigma2,
        n_details=thr.n,
        n_coherent=int(np.count_nonzero(coh)),
        n_coherent_high=int(np.count_nonzero(high)),
        n_coherent_coeffs=int(np.count_nonzero(thr.coherent)),
        captured_fraction=float(np.count_nonzero(captured)) / n if n else 0.0,
        noise_sigma=math.sqrt(max(thr.noise_variance, 0.0) / k),
        transform=transform,
        options=options,
    )


def _grid_coherent(
    pos, vort, dim, *, dp, cell, wavelet, level, details, threshold_options, options
):
    """The ``grid`` branch of :func:`coherent_vorticity` (:mod:`dsph_post.wavelets.grid`).

    Bins the particles, transforms the grid, thresholds the detail coefficients, and reads
    back per particle: a captured particle gets its cell's coefficient and classification;
    every particle (captured or not) gets the coherent field of the cell it lies in (inverse
    transform of the kept coefficients). ``details="all"`` thresholds every detail of the
    grid, the empty cells' included (METHOD.md); ``"occupied"`` only those whose dyadic block
    holds a captured particle (the others are kept, like the approximation).
    """
    from .grid import (
        _check_level,
        _wavelet,
        bin_particles,
        block_occupied,
        coefficient_cells,
        grid_cell_size,
        grid_forward,
        grid_inverse,
    )

    n = pos.shape[0]
    k = 1 if vort.ndim == 1 else vort.shape[1]
    wav = _wavelet(wavelet)
    if n == 0:
        return _empty_coherent(vort, "grid", options, **threshold_options)
    size = grid_cell_size(pos, dp, cell)
    binning = bin_particles(pos, size)
    lev = _check_level(binning.shape, wav, level)
    ncell = int(np.prod(binning.shape))
    field = np.zeros((ncell, k))
    cap = np.flatnonzero(binning.captured)
    field[binning.cell[cap]] = vort[cap].reshape(cap.size, k)
    coeffs = grid_forward(field.reshape(binning.shape + (k,)), dim, wav, lev)
    cells = coefficient_cells(binning.shape, lev)

    # every detail coefficient, flattened in one order with its cell and level
    occupied = np.zeros(ncell, dtype=bool)
    occupied[binning.cell[cap]] = True
    occupied = occupied.reshape(binning.shape)
    blocks, where, levels, keys, tested = [], [], [], [], []
    for depth, (cdict, cellsd) in enumerate(zip(coeffs[1:], cells[1:], strict=True), start=1):
        occ = block_occupied(occupied, lev + 1 - depth).ravel()
        for key in sorted(cdict):
            blocks.append(cdict[key].reshape(-1, k))
            where.append(cellsd[key].ravel())
            levels.append(np.full(where[-1].size, depth, dtype=np.int64))
            keys.append((depth, key))
            tested.append(occ if details == "occupied" else np.ones(occ.size, dtype=bool))
    dcoef = np.concatenate(blocks)
    tested = np.concatenate(tested)
    approx = coeffs[0].reshape(-1, k)
    energy = (float(np.sum(approx * approx)) + float(np.sum(dcoef * dcoef))) / ncell
    sub = dcoef[tested]
    thr = iterative_threshold(sub if k > 1 else sub[:, 0], energy=energy, **threshold_options)
    # untested details (and the approximation) are kept, unless the field is zero everywhere
    nonzero = energy > 0.0
    coherent = np.full(dcoef.shape[0], nonzero)
    coherent_high = np.full(dcoef.shape[0], nonzero)
    coherent[tested], coherent_high[tested] = thr.coherent, thr.coherent_high

    # coherent field: inverse transform of the approximation and the coherent details
    kept = np.where(coherent[:, None], dcoef, 0.0)
    off = 0
    for (depth, key), blk in zip(keys, blocks, strict=True):
        coeffs[depth][key] = kept[off : off + blk.shape[0]].reshape(coeffs[depth][key].shape)
        off += blk.shape[0]
    coh_field = grid_inverse(coeffs, dim, wav).reshape(ncell, k)

    # per-cell tables, then per particle through its cell
    cell_coeff = np.empty((ncell, k))
    cell_level = np.empty(ncell, dtype=np.int64)
    cell_coh = np.full(ncell, nonzero)
    cell_high = np.full(ncell, nonzero)
    acells = cells[0].ravel()
    cell_coeff[acells], cell_level[acells] = approx, 0
    dcells = np.concatenate(where)
    cell_coeff[dcells] = dcoef
    cell_level[dcells] = np.concatenate(levels)  # 1 the coarsest details
    cell_coh[dcells], cell_high[dcells] = coherent, coherent_high
    pc = binning.cell
    coeff = np.full((n, k), np.nan)
    coeff[cap] = cell_coeff[pc[cap]]
    plev = np.full(n, -1, dtype=np.int64)
    plev[cap] = cell_level[pc[cap]]
    scale = np.full(n, np.nan)
    scale[cap] = size * np.power(2.0, np.where(plev[cap] == 0, lev, lev + 1 - plev[cap]))
    coh = np.zeros(n, dtype=bool)
    high = np.zeros(n, dtype=bool)
    coh[cap], high[cap] = cell_coh[pc[cap]], cell_high[pc[cap]]
    vort_coh = coh_field[pc]
    if vort.ndim == 1:
        coeff, vort_coh = coeff[:, 0], vort_coh[:, 0]
    origin = tuple(float(v) for v in binning.origin)
    options = dict(
        options, grid_shape=binning.shape, grid_level=lev, grid_origin=origin, grid_cell_size=size
    )
    return _assemble_coherent(
        thr, coeff, plev, scale, coh, high, vort_coh, vort, binning.captured, k, "grid", options
    )
