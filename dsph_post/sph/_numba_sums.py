"""Compiled (numba) SPH sums over the CSR neighbour lists (vorticity, eqn-1 acceleration).

The kernel factor ``F_ij`` is evaluated by :meth:`dsph_post.sph.kernels.Kernel.grad_factor`
(vectorised numpy, one definition of every kernel); only the gathers and the per-row sums,
the part that numpy does with many temporaries and ``bincount``, are compiled. A loop over
the rows, each summed in list order (single-threaded: docs/performance.md). The numpy
versions in :mod:`dsph_post.sph.operators` are the reference (tests agree to round-off: the sums are
in another order). Compiled on first call and cached on disk (``cache=True``).
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def vorticity_sum(offsets, indices, centres, disp, w, vel, cols, row_scale):
    """``omega_c = s_c sum_e w_e (v_i - v_j) x r_ij`` (2D: the y component only).

    ``cols`` are the used coordinates ((0, 2) in 2D); ``row_scale`` the per-row factor
    (``1 / rho_i``, or ones).
    """
    n = centres.shape[0]
    out = np.zeros((n, 3))
    dim = cols.shape[0]
    for c in range(n):
        i = centres[c]
        s0 = 0.0
        s1 = 0.0
        s2 = 0.0
        for e in range(offsets[c], offsets[c + 1]):
            j = indices[e]
            dvx = vel[i, 0] - vel[j, 0]
            dvy = vel[i, 1] - vel[j, 1]
            dvz = vel[i, 2] - vel[j, 2]
            rx = disp[e, 0]
            ry = disp[e, 1]
            rz = disp[e, 2]
            if dim == 2:
                s1 += w[e] * (dvz * rx - dvx * rz)
            else:
                s0 += w[e] * (dvy * rz - dvz * ry)
                s1 += w[e] * (dvz * rx - dvx * rz)
                s2 += w[e] * (dvx * ry - dvy * rx)
        out[c, 0] = s0 * row_scale[c]
        out[c, 1] = s1 * row_scale[c]
        out[c, 2] = s2 * row_scale[c]
    return out


@njit(cache=True)
def momentum_sum(
    rows, offsets, indices, centres, distances, disp, fac, h_row, vel, press, mass, rho,
    boundary, cs0, alpha, visco_bound_factor, eps_visco, dim,
):  # fmt: skip
    """``sum_j m_j [(p_i + p_j)/(rho_i rho_j) + Pi_ij] F_ij r_ij`` of the rows ``rows`` (eqn 1).

    ``Pi_ij = -alpha_ij cs0 mu_ij / rho_bar_ij`` when ``v_ij . r_ij < 0``, ``mu_ij = h
    v_ij . r_ij / (r_ij^2 + eps h^2)``; ``alpha_ij = alpha visco_bound_factor`` for a
    boundary neighbour. ``fac`` is ``F_ij`` per CSR entry, ``h_row`` the h of each row
    asked for; output row k is centre row ``rows[k]``.
    """
    n = rows.shape[0]
    out = np.zeros((n, 3))
    for k in range(n):
        c = rows[k]
        i = centres[c]
        h = h_row[k]
        sx = 0.0
        sy = 0.0
        sz = 0.0
        for e in range(offsets[c], offsets[c + 1]):
            j = indices[e]
            rx = disp[e, 0]
            ry = disp[e, 1]
            rz = disp[e, 2]
            dot = (vel[i, 0] - vel[j, 0]) * rx + (vel[i, 2] - vel[j, 2]) * rz
            if dim == 3:
                dot += (vel[i, 1] - vel[j, 1]) * ry
            prs = (press[i] + press[j]) / (rho[i] * rho[j])
            if dot < 0.0:
                r = distances[e]
                mu = h * dot / (r * r + eps_visco * h * h)
                a = alpha * visco_bound_factor if boundary[j] else alpha
                prs -= a * cs0 * mu / (0.5 * (rho[i] + rho[j]))
            coef = fac[e] * mass[j] * prs
            sx += coef * rx
            sy += coef * ry
            sz += coef * rz
        out[k, 0] = sx
        out[k, 1] = sy if dim == 3 else 0.0
        out[k, 2] = sz
    return out
