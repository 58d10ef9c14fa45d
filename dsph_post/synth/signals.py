"""Synthetic 1D signals with known discontinuities (scene 1): tests and accuracy tables.

Every generator is seeded through a ``numpy.random.Generator`` and returns arrays, with
the true break positions in the convention of :mod:`dsph_post.wavelets.fdr`: a break ``b``
means the jump lies between samples ``b`` and ``b + 1`` (1-based), i.e. ``b`` samples
precede it.

- :func:`segmentwise_cosine`: a smooth cosine made of segments, with jumps of chosen size
  at chosen places, plus white noise.
- :func:`irregular_cosine`: the same on an irregular sampling (a fraction of 512 regular
  samples removed at random).
- :func:`sod_solution` / :func:`sod_pressure`: the exact solution of Sod's shock tube from
  an exact Riemann solve (Toro, *Riemann Solvers and Numerical Methods for Fluid
  Dynamics*, ch. 4): a rarefaction fan (continuous), a contact (pressure continuous) and a
  shock (pressure discontinuous).
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import SettingsError

__all__ = [
    "segmentwise_cosine",
    "irregular_cosine",
    "sod_star_state",
    "sod_solution",
    "sod_pressure",
    "SOD_LEFT",
    "SOD_RIGHT",
]

#: Sod's standard states (rho, u, p), gamma 1.4, diaphragm at x = 0.5.
SOD_LEFT = (1.0, 0.0, 1.0)
SOD_RIGHT = (0.125, 0.0, 0.1)
SOD_GAMMA = 1.4
SOD_X0 = 0.5


def _cosine_with_jumps(t, n, breaks, jumps, cycles, amplitude, phase):
    breaks = np.asarray(breaks, dtype=np.int64).reshape(-1)
    jumps = np.asarray(jumps, dtype=np.float64).reshape(-1)
    if jumps.size == 1 and breaks.size > 1:
        jumps = np.full(breaks.size, jumps[0])
    if breaks.size != jumps.size:
        raise SettingsError(f"{breaks.size} breaks but {jumps.size} jump sizes")
    if np.any((breaks < 1) | (breaks > n - 1)):
        raise SettingsError(f"breaks must lie in 1..{n - 1}, got {breaks}")
    x = amplitude * np.cos(2 * np.pi * cycles * t / n + phase)
    for b, j in zip(breaks, jumps, strict=True):
        x = x + j * (t >= b)
    return x, breaks


def segmentwise_cosine(
    n: int,
    breaks,
    jumps,
    noise_sigma: float,
    rng: np.random.Generator,
    *,
    cycles: float = 1.0,
    amplitude: float = 1.0,
    phase: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Cosine segments with jumps plus white noise, on ``n`` regular samples.

    ``x_t = amplitude cos(2 pi cycles t / n + phase) + sum_k jump_k [t >= b_k] + e_t``,
    ``t = 0..n-1``, ``e_t ~ N(0, noise_sigma^2)``.

    Parameters
    ----------
    n : int
        Number of samples (a sequence length).
    breaks : sequence of int
        Break positions ``b`` in ``1..n-1``: the jump lies between samples ``b`` and ``b + 1``
        (1-based).
    jumps : float or sequence of float
        Jump size at each break (one value for all).
    noise_sigma : float
        Standard deviation of the white noise.
    rng : numpy.random.Generator
        Source of the noise (seeded by the caller).
    cycles, amplitude, phase : float
        The smooth part.

    Returns
    -------
    signal : ndarray, shape (n,)
    breaks : ndarray of int64
        The true break positions.
    """
    t = np.arange(n, dtype=np.float64)
    x, b = _cosine_with_jumps(t, n, breaks, jumps, cycles, amplitude, phase)
    return x + rng.normal(0.0, noise_sigma, n), b


def irregular_cosine(
    drop_fraction: float,
    breaks,
    jumps,
    noise_sigma: float,
    rng: np.random.Generator,
    *,
    n: int = 512,
    cycles: float = 2.0,
    amplitude: float = 1.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`segmentwise_cosine` on an irregular sampling: a random fraction of samples removed.

    Of the ``n`` regular sample positions, ``round(drop_fraction n)`` are removed at random
    (without replacement); the signal is evaluated at the kept positions, so the jumps stay
    between the same physical positions while their sample indices move.

    Parameters
    ----------
    drop_fraction : float
        Fraction of the samples removed, in ``[0, 0.9]`` (the scenes use up to 0.55).
    breaks, jumps, noise_sigma, rng, cycles, amplitude
        As for :func:`segmentwise_cosine` (breaks refer to the regular sampling).
    n : int
        Number of regular samples (512).

    Returns
    -------
    t : ndarray
        Kept sample positions (increasing).
    signal : ndarray
        Signal at those positions.
    breaks : ndarray of int64
        True break positions in the kept sampling (breaks that no longer separate two kept
        samples are left out).
    """
    if not 0.0 <= drop_fraction <= 0.9:
        raise SettingsError(f"drop_fraction must lie in [0, 0.9], got {drop_fraction}")
    n_drop = int(round(drop_fraction * n))
    keep = np.sort(rng.choice(n, size=n - n_drop, replace=False))
    t = keep.astype(np.float64)
    x, b = _cosine_with_jumps(t, n, breaks, jumps, cycles, amplitude, 0.0)
    x = x + rng.normal(0.0, noise_sigma, t.size)
    kept_b = np.searchsorted(keep, b, side="left")  # kept samples before the jump
    kept_b = np.unique(kept_b[(kept_b >= 1) & (kept_b <= t.size - 1)])
    return t, x, kept_b.astype(np.int64)


def _wave(p, rho, pk, gamma):
    """Toro's pressure function f_K(p) and its derivative for one side K (eqns 4.6, 4.7)."""
    a = math.sqrt(gamma * pk / rho)
    if p > pk:  # shock
        ak = 2.0 / ((gamma + 1.0) * rho)
        bk = (gamma - 1.0) / (gamma + 1.0) * pk
        sq = math.sqrt(ak / (p + bk))
        return (p - pk) * sq, sq * (1.0 - 0.5 * (p - pk) / (p + bk))
    # rarefaction
    f = 2.0 * a / (gamma - 1.0) * ((p / pk) ** ((gamma - 1.0) / (2.0 * gamma)) - 1.0)
    df = 1.0 / (rho * a) * (p / pk) ** (-(gamma + 1.0) / (2.0 * gamma))
    return f, df


def sod_star_state(left=SOD_LEFT, right=SOD_RIGHT, gamma: float = SOD_GAMMA):
    """Star-region pressure and velocity of a Riemann problem, by Newton iteration.

    Solves ``f_L(p) + f_R(p) + u_R - u_L = 0`` (Toro eqn 4.5) to 1e-14 relative change,
    starting from the two-rarefaction guess.

    Returns
    -------
    p_star, u_star : float
    """
    rl, ul, pl = left
    rr, ur, pr = right
    al, ar = math.sqrt(gamma * pl / rl), math.sqrt(gamma * pr / rr)
    if 2.0 * (al + ar) / (gamma - 1.0) <= ur - ul:
        raise SettingsError("the Riemann problem creates a vacuum")
    z = (gamma - 1.0) / (2.0 * gamma)
    p = ((al + ar - 0.5 * (gamma - 1.0) * (ur - ul)) / (al / pl**z + ar / pr**z)) ** (1.0 / z)
    for _ in range(100):
        fl, dfl = _wave(p, rl, pl, gamma)
        fr, dfr = _wave(p, rr, pr, gamma)
        p_new = max(p - (fl + fr + ur - ul) / (dfl + dfr), 1e-12)
        if abs(p_new - p) <= 1e-14 * 0.5 * (p_new + p):
            p = p_new
            break
        p = p_new
    fl, _ = _wave(p, rl, pl, gamma)
    fr, _ = _wave(p, rr, pr, gamma)
    return p, 0.5 * (ul + ur) + 0.5 * (fr - fl)


def sod_solution(
    x: np.ndarray,
    t: float = 0.2,
    left=SOD_LEFT,
    right=SOD_RIGHT,
    gamma: float = SOD_GAMMA,
    x0: float = SOD_X0,
) -> dict[str, np.ndarray | float]:
    """Exact solution of the shock tube at time ``t`` (Toro section 4.5, sampling).

    Written for the Sod configuration (left rarefaction, right shock), which
    :func:`sod_star_state` confirms (``p* < p_L`` and ``p* > p_R``).

    Returns
    -------
    dict
        ``rho``, ``u``, ``p`` (arrays like ``x``) and the wave positions ``x_head``,
        ``x_tail`` (rarefaction fan), ``x_contact``, ``x_shock``, plus ``p_star``, ``u_star``.
    """
    if t <= 0:
        raise SettingsError(f"time must be positive, got {t}")
    rl, ul, pl = left
    rr, ur, pr = right
    p_star, u_star = sod_star_state(left, right, gamma)
    if not (pr < p_star < pl):
        raise SettingsError("sod_solution handles a left rarefaction and a right shock only")
    al = math.sqrt(gamma * pl / rl)
    ar = math.sqrt(gamma * pr / rr)
    g1 = (gamma - 1.0) / (gamma + 1.0)
    # left rarefaction
    rho_star_l = rl * (p_star / pl) ** (1.0 / gamma)
    a_star_l = al * (p_star / pl) ** ((gamma - 1.0) / (2.0 * gamma))
    s_head, s_tail = ul - al, u_star - a_star_l
    # right shock
    ratio = p_star / pr
    rho_star_r = rr * (ratio + g1) / (g1 * ratio + 1.0)
    s_shock = ur + ar * math.sqrt(
        (gamma + 1.0) / (2.0 * gamma) * ratio + (gamma - 1.0) / (2 * gamma)
    )

    x = np.asarray(x, dtype=np.float64)
    xi = (x - x0) / t
    rho = np.empty_like(x)
    u = np.empty_like(x)
    p = np.empty_like(x)
    zone_l = xi <= s_head
    fan = (xi > s_head) & (xi <= s_tail)
    star_l = (xi > s_tail) & (xi <= u_star)
    star_r = (xi > u_star) & (xi <= s_shock)
    zone_r = xi > s_shock
    rho[zone_l], u[zone_l], p[zone_l] = rl, ul, pl
    c = 2.0 / (gamma + 1.0) + g1 / al * (ul - xi[fan])
    rho[fan] = rl * c ** (2.0 / (gamma - 1.0))
    u[fan] = 2.0 / (gamma + 1.0) * (al + 0.5 * (gamma - 1.0) * ul + xi[fan])
    p[fan] = pl * c ** (2.0 * gamma / (gamma - 1.0))
    rho[star_l], u[star_l], p[star_l] = rho_star_l, u_star, p_star
    rho[star_r], u[star_r], p[star_r] = rho_star_r, u_star, p_star
    rho[zone_r], u[zone_r], p[zone_r] = rr, ur, pr
    return {
        "rho": rho,
        "u": u,
        "p": p,
        "p_star": p_star,
        "u_star": u_star,
        "x_head": x0 + s_head * t,
        "x_tail": x0 + s_tail * t,
        "x_contact": x0 + u_star * t,
        "x_shock": x0 + s_shock * t,
    }


def sod_pressure(x: np.ndarray, t: float = 0.2) -> np.ndarray:
    """Pressure of Sod's standard shock tube at time ``t`` (exact Riemann solution)."""
    return sod_solution(x, t)["p"]
