"""Compiled (numba) SPH sums over the CSR neighbour lists (vorticity, eqn-1 acceleration).

The kernel factor ``F_ij`` is evaluated in the loop, from ``q = r_ij / h`` and the row's
``Kernel.grad_scale(h)`` (``b_D / h^(D+2)``, taken from numpy: ``pow`` there, which
numba's integer power does not round the same way), by :func:`grad_factor`: the same
operations in the same order as the vectorised :meth:`dsph_post.sph.kernels.Kernel.grad_factor`,
which stays the one definition of every kernel; ``tests/test_sph_operators_numba.py`` pins the
two equal bit for bit for every kernel, dimension and set of constants (int64 views, the
support's edge and q = 0 included). No fastmath, so no contraction into fused
multiply-adds.

The loops index with unsigned integers: numba adds a negative-index wrap-around to every
load through a signed one (what it costs: docs/performance.md, "Why the compiled kernels
are written as they are").

A loop over the rows, each summed in list order (single-threaded: docs/performance.md).
The numpy versions in :mod:`dsph_post.sph.operators` are the reference: the vorticity
equals it bit for bit (the same terms in the same order), the accelerations to round-off
(their viscous term is arranged otherwise, :func:`momentum_sum`). Compiled on first call
and cached on disk (``cache=True``).
"""

from __future__ import annotations

import numpy as np
from numba import njit

#: Kernel codes of :func:`grad_factor` (``Kernel.name`` -> code).
KERNEL_CODES = {"wendland": 0, "cubic": 1, "quadratic": 2}


@njit(cache=True, nogil=True)
def grad_factor(kind, q, a, scale):
    """``F = (1/r) dW/dr`` of one pair, ``q = r / h``, ``scale = Kernel.grad_scale(h)``.

    ``kind`` a :data:`KERNEL_CODES` value, ``a`` the kernel's ``a_D``. Written as
    :meth:`~dsph_post.sph.kernels.Kernel.grad_factor` evaluates it, operation by operation.
    """
    if kind == 0:  # Wendland: (1 - q/2) clipped at 0 is the support test
        t = q * -0.5 + 1.0
        if t < 0.0:
            t = 0.0
        return t * t * t * scale
    if not q <= 2.0:
        return 0.0
    if kind == 1:  # cubic spline
        if q <= 1.0:
            return a * (2.25 * q - 3.0) * scale
        t = 2.0 - q
        return a * (-0.75 * t * t / q) * scale
    if q > 0.0:  # quadratic (0 at the cusp r = 0)
        return a * (0.375 - 0.75 / q) * scale
    return 0.0


@njit(cache=True, nogil=True)
def grad_factors(kind, r, h, a, scale):
    """:func:`grad_factor` of every ``r[e]`` with ``h[e]`` and ``scale[e]`` (tests)."""
    out = np.empty(r.shape[0])
    for e in range(r.shape[0]):
        out[e] = grad_factor(kind, r[e] / h[e], a, scale[e])
    return out


@njit(cache=True, nogil=True)
def vorticity_sum(
    offsets, indices, centres, distances, disp, vel, mass, rho, h_row, scale_row, kind, a,
    dim, centre_volume,
):  # fmt: skip
    """``omega_c = sum_e V_j F_ij (v_i - v_j) x r_ij`` of every row (2D: y component only).

    ``V_j = m_j / rho_i`` with ``centre_volume`` (the ``1 / rho_i`` applied after the sum),
    else ``m_j / rho_j``; ``h_row`` and ``scale_row`` the row's h and ``grad_scale(h)``.
    """
    n = centres.shape[0]
    out = np.zeros((n, 3))
    for c in range(n):
        i = np.uint64(centres[c])  # unsigned indices: see the module docstring
        h = h_row[c]
        scale = scale_row[c]
        vx = vel[i, 0]
        vy = vel[i, 1]
        vz = vel[i, 2]
        s0 = 0.0
        s1 = 0.0
        s2 = 0.0
        for e in range(np.uint64(offsets[c]), np.uint64(offsets[c + 1])):
            j = np.uint64(indices[e])
            w = grad_factor(kind, distances[e] / h, a, scale) * mass[j]
            if not centre_volume:
                w /= rho[j]
            dvx = vx - vel[j, 0]
            dvz = vz - vel[j, 2]
            rx = disp[e, 0]
            rz = disp[e, 2]
            if dim == 2:
                s1 += w * (dvz * rx - dvx * rz)
            else:
                dvy = vy - vel[j, 1]
                ry = disp[e, 1]
                s0 += w * (dvy * rz - dvz * ry)
                s1 += w * (dvz * rx - dvx * rz)
                s2 += w * (dvx * ry - dvy * rx)
        if centre_volume:
            rs = 1.0 / rho[i]
            s0 *= rs
            s1 *= rs
            s2 *= rs
        out[c, 0] = s0
        out[c, 1] = s1
        out[c, 2] = s2
    return out


@njit(cache=True, nogil=True)
def momentum_sum(
    rows, stops, offsets, indices, centres, distances, disp, h_row, scale_row, kind, a, vel,
    press, mass, rho, boundary, cs0, alpha, visco_bound_factor, eps_visco, dim,
):  # fmt: skip
    """``sum_j m_j [(p_i + p_j)/(rho_i rho_j) + Pi_ij] F_ij r_ij`` of the rows ``rows`` (eqn 1).

    Row k sums the entries ``offsets[rows[k]]`` to ``stops[k] - 1`` (the whole row, or its
    segment 1) with ``h_row[k]`` in ``F_ij`` and ``mu_ij`` (``scale_row[k]`` its
    ``grad_scale``). ``Pi_ij = -alpha_ij cs0 mu_ij / rho_bar_ij`` when ``v_ij . r_ij < 0``,
    ``mu_ij = h v_ij . r_ij / (r_ij^2 + eps h^2)``; ``alpha_ij = alpha visco_bound_factor``
    for a boundary neighbour.

    Without a branch on the sign of ``v_ij . r_ij`` (half the pairs approach, at random,
    so the branch is mispredicted; docs/performance.md), the
    viscous term is ``Pi_ij`` of ``min(v_ij . r_ij, 0)``, exactly 0 for receding pairs, in
    one division: ``alpha_ij cs0 h min(.) / ((r^2 + eps h^2) rho_bar)``.
    """
    n = rows.shape[0]
    out = np.zeros((n, 3))
    for k in range(n):
        c = rows[k]
        i = np.uint64(centres[c])
        h = h_row[k]
        scale = scale_row[k]
        eta2 = eps_visco * h * h
        vx = vel[i, 0]
        vy = vel[i, 1]
        vz = vel[i, 2]
        p_i = press[i]
        rho_i = rho[i]
        sx = 0.0
        sy = 0.0
        sz = 0.0
        for e in range(np.uint64(offsets[c]), np.uint64(stops[k])):
            j = np.uint64(indices[e])
            r = distances[e]
            rx = disp[e, 0]
            ry = disp[e, 1]
            rz = disp[e, 2]
            dot = (vx - vel[j, 0]) * rx + (vz - vel[j, 2]) * rz
            if dim == 3:
                dot += (vy - vel[j, 1]) * ry
            rho_j = rho[j]
            al = alpha * visco_bound_factor if boundary[j] else alpha
            prs = (p_i + press[j]) / (rho_i * rho_j)
            prs -= al * cs0 * h * min(dot, 0.0) / ((r * r + eta2) * 0.5 * (rho_i + rho_j))
            coef = grad_factor(kind, r / h, a, scale) * mass[j] * prs
            sx += coef * rx
            sy += coef * ry
            sz += coef * rz
        out[k, 0] = sx
        out[k, 1] = sy if dim == 3 else 0.0
        out[k, 2] = sz
    return out


@njit(cache=True, nogil=True)
def sequence_values(offsets, indices, centres, mass, press, rho):
    """Paper eqn 3 over the lists: ``m_j (p_j + p_i) / (rho_j rho_i)``, one value an entry.

    The expression of :func:`dsph_post.sph.sequences.sequences`'s numpy reference, in the
    same order, so the same bits; one pass instead of numpy's row-index repeat and five
    gathers of the entries.
    """
    out = np.empty(indices.shape[0])
    for c in range(offsets.shape[0] - 1):
        i = np.uint64(centres[c])
        pi = press[i]
        ri = rho[i]
        for e in range(np.uint64(offsets[c]), np.uint64(offsets[c + 1])):
            j = np.uint64(indices[e])
            out[e] = mass[j] * (press[j] + pi) / (rho[j] * ri)
    return out


@njit(cache=True, nogil=True)
def segment_entries(offsets, rows, spike, spike_start, first, spiked):
    """Segment 1 of each row without its spikes, and the entry after it (the movement stage).

    Row ``k`` is the lists' row ``rows[k]``; its segment 1 is its first ``first[k]``
    entries, of which those with ``spike[spike_start[k] + i]`` set (``spiked``; none
    otherwise) are dropped, then the first entry after them that is not a spike (the
    break's far side, which sets ``h1``). Returns the entries kept (indices into the
    lists, row after row), each row's offsets into them, its cut counted without spikes
    and ``bad``: the first row with a cut of at least 1 and no entry after it (the
    caller's reference path then raises its error), or -1.
    """
    n = rows.shape[0]
    cut = np.zeros(n, np.int64)
    out_off = np.zeros(n + 1, np.int64)
    for k in range(n):  # count
        lo = offsets[rows[k]]
        m = offsets[rows[k] + 1] - lo
        f = min(first[k], m)
        c = 0
        for i in range(f):
            if not (spiked and spike[spike_start[k] + i]):
                c += 1
        after = 0
        if c > 0:
            for i in range(f, m):
                if not (spiked and spike[spike_start[k] + i]):
                    after = 1
                    break
            if after == 0:
                return np.zeros(0, np.int64), out_off, cut, k
        cut[k] = c
        out_off[k + 1] = out_off[k] + c + after
    entries = np.empty(out_off[n], np.int64)
    for k in range(n):  # fill
        lo = offsets[rows[k]]
        m = offsets[rows[k] + 1] - lo
        at = out_off[k]
        stop = out_off[k + 1]
        i = 0
        while at < stop and i < m:
            if not (spiked and spike[spike_start[k] + i]):
                entries[at] = lo + i
                at += 1
            i += 1
    return entries, out_off, cut, -1
