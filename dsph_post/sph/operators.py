"""SPH operators over the CSR neighbour lists: vorticity and the momentum equation.

Conventions shared by every operator here (METHOD.md sections 4 and 6):

* ``r_ij = pos_i - pos_j`` is the pair displacement of the neighbour lists
  (:attr:`~dsph_post.sph.neighbours.Neighbours.displacements`, the period image applied),
  ``r_ij = |r_ij|`` its length, ``v_ij = v_i - v_j``.
* ``grad_i W_ij = F(r_ij, h) r_ij`` with ``F = (1/r) dW/dr`` of the kernel
  (:meth:`~dsph_post.sph.kernels.Kernel.grad_factor`); F < 0, so grad_i W points from i
  towards j, as DualSPHysics's ``frx = fac * drx`` with ``drx = posp1.x - pos[p2].x``.
* Arrays indexed by particle (``vel``, ``mass`` ...) have one row per particle of the frame,
  the neighbour lists' ``centres`` and ``indices`` index them. Results have one row per
  centre row of the lists (or per requested row), always 3 components; in 2D runs (a kernel
  with ``dim = 2``, the x-z plane) the y component of an acceleration is 0 and a vorticity
  has only its y component, ``d vx/dz - d vz/dx``.
* ``h`` is a float or one value per centre row (the segmentwise smoothing rescales it).
* Sums run over the lists as they are: the caller decides which particles may be
  neighbours (boundary particles included when the input has them) and whether the period
  applies (PartVTK does not apply it: ``docs/sph.md``). Coincident pairs (``r_ij = 0``)
  contribute nothing.

The uncorrected vorticity and both accelerations (without the tensile correction) are
summed by default (``backend="fast"``) in the compiled loops of
:mod:`dsph_post.sph._numba_sums`, ``F_ij`` included; ``backend="numpy"`` is the
vectorised form over the CSR entries (``np.bincount`` on the entry's centre row), the one
the corrected vorticity, the tensile correction and the Shepard sum always use. A
``*_reference`` function beside each loops over the centres with the textbook formula,
for the tests.
"""

from __future__ import annotations

import logging

import numpy as np

from ..errors import SettingsError
from .kernels import Kernel, tensile_correction
from .neighbours import Neighbours

log = logging.getLogger(__name__)

__all__ = [
    "vorticity",
    "vorticity_reference",
    "correction_matrices",
    "acceleration",
    "acceleration_reference",
    "segment_acceleration",
    "segment_acceleration_reference",
    "segment_h",
    "VOLUMES",
    "SEGMENT_NORMS",
    "EPS_VISCO",
]

#: ``volume`` choices of :func:`vorticity`: V_j = m_j / rho_i (PartVTK) or m_j / rho_j.
VOLUMES = ("centre", "neighbour")

#: ``segment_norm`` choices of :func:`segment_acceleration`.
SEGMENT_NORMS = ("analytic", "shepard")

#: ``eta^2 = EPS_VISCO h^2`` in the artificial viscosity's ``mu_ij`` (DualSPHysics ``Eta2``).
EPS_VISCO = 0.01

#: Smallest ratio of the smallest to the largest eigenvalue of the correction matrix
#: ``sum_j V_j grad W_ij (x) r_ji`` for which it is inverted (see :func:`correction_matrices`).
MIN_CONDITION = 1e-2


# --------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------


def _cols(kernel: Kernel) -> list[int]:
    return [0, 2] if kernel.dim == 2 else [0, 1, 2]


def _per_particle(name: str, arr, n: int | None, vector: bool = False) -> np.ndarray:
    arr = np.asarray(arr, dtype=np.float64)
    want = 2 if vector else 1
    if arr.ndim != want or (vector and arr.shape[1] != 3) or (n is not None and arr.shape[0] != n):
        shape = "(N, 3)" if vector else "(N,)"
        raise SettingsError(
            f"{name} must have shape {shape} with one row a particle, got {arr.shape}"
        )
    return arr


def _choose_backend(backend: str) -> None:
    if backend not in ("fast", "numpy"):
        raise SettingsError(f"backend must be 'fast' or 'numpy', got {backend!r}")


def _use_compiled(backend: str) -> bool:
    """Whether the compiled sums are used: backend ``fast``."""
    return backend == "fast"


def _check_lists(neigh: Neighbours) -> np.ndarray:
    if neigh.displacements is None:
        raise SettingsError(
            "the neighbour lists have no pair displacements: build them with find_neighbours"
        )
    return neigh.displacements


def _entry_h(h, neigh: Neighbours, row_of_entry: np.ndarray, rows: np.ndarray) -> tuple:
    """Smoothing length per centre row asked for and per entry (float or one value a centre row)."""
    h_rows, scalar = _row_h(h, neigh, rows)
    return h_rows, (float(scalar) if scalar is not None else h_rows[row_of_entry])


def _row_h(h, neigh: Neighbours, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """Smoothing length of each centre row asked for, and h itself when it is one float.

    Raises a SettingsError for a non-positive h, a wrong shape, or a support ``2h`` beyond
    the lists'.
    """
    h = np.asarray(h, dtype=np.float64)
    if h.ndim == 0:
        if not (np.isfinite(h) and h > 0):
            raise SettingsError(f"smoothing length h must be positive, got {float(h)!r}")
        _check_support(float(h), neigh)
        return np.full(rows.size, float(h)), h
    if h.shape != (neigh.n_centres,):
        raise SettingsError(
            f"h must be a float or one value a centre row ({neigh.n_centres}), got {h.shape}"
        )
    if not np.all(np.isfinite(h[rows]) & (h[rows] > 0)):
        raise SettingsError("every smoothing length h must be positive and finite")
    if rows.size:
        _check_support(float(h[rows].max()), neigh)
    return h[rows], None


def _compiled_kernel(kernel: Kernel, h_rows: np.ndarray, scalar) -> tuple:
    """The compiled sums' kernel arguments: its code, ``a_D`` and ``grad_scale`` of each row.

    One h: ``grad_scale`` of that float, as :meth:`Kernel.grad_factor` evaluates it.
    """
    from ._numba_sums import KERNEL_CODES

    if scalar is not None:
        scale = np.full(h_rows.size, float(kernel.grad_scale(scalar)))
    else:
        scale = np.ascontiguousarray(kernel.grad_scale(h_rows), dtype=np.float64)
    return KERNEL_CODES[kernel.name], float(kernel.a), np.ascontiguousarray(h_rows), scale


def _check_support(h_max: float, neigh: Neighbours) -> None:
    """A kernel reaching beyond the lists' support would silently miss neighbours."""
    if np.isfinite(neigh.support) and 2.0 * h_max > neigh.support * (1 + 1e-12):
        raise SettingsError(
            f"kernel support 2h = {2 * h_max:.6g} exceeds the neighbour lists' support "
            f"{neigh.support:.6g}: find the neighbours with 2h"
        )


def _select(neigh: Neighbours, rows) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """CSR entries of the centre rows ``rows`` (all by default).

    Returns the rows, the entry indices into the CSR arrays, and for each entry the
    position of its row in ``rows``.
    """
    if rows is None:
        rows = np.arange(neigh.n_centres, dtype=np.int64)
        return rows, np.arange(neigh.indices.size, dtype=np.int64), neigh.rows()
    rows = _rows(neigh, rows)
    return (rows,) + _entries(neigh.offsets[rows], neigh.counts[rows])


def _rows(neigh: Neighbours, rows) -> np.ndarray:
    """The centre rows ``rows`` (indices or a mask; all by default) as int64 indices."""
    if rows is None:
        return np.arange(neigh.n_centres, dtype=np.int64)
    rows = np.asarray(rows)
    if rows.dtype == bool:
        if rows.shape != (neigh.n_centres,):
            raise SettingsError("a boolean row mask needs one value a centre row")
        rows = np.flatnonzero(rows)
    rows = rows.astype(np.int64)
    if rows.size and (rows.min() < 0 or rows.max() >= neigh.n_centres):
        raise SettingsError("centre rows out of range")
    return rows


def _entries(starts: np.ndarray, lengths: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Entries ``starts[k] .. starts[k] + lengths[k] - 1`` for every k, and their k."""
    lengths = lengths.astype(np.int64)
    local = np.repeat(np.arange(lengths.size, dtype=np.int64), lengths)
    first = np.cumsum(lengths) - lengths
    idx = np.arange(local.size, dtype=np.int64) - first[local] + starts[local]
    return idx, local


# --------------------------------------------------------------------------------------
# vorticity (METHOD.md section 4)
# --------------------------------------------------------------------------------------


def _gather(arr: np.ndarray, index: np.ndarray) -> np.ndarray:
    """``arr[index]`` of a 1D array, a contiguous copy (not (N, 3) rows: docs/performance.md)."""
    return np.ascontiguousarray(arr)[index]


def _vorticity_entries(neigh, vel, mass, rho, kernel, h, volume):
    """Per entry: the weight ``V_j F_ij`` (times rho_i for ``volume = centre``), r_ij, v_ij.

    ``r`` and ``dv`` are lists of 1D arrays, one a used coordinate (x, z in 2D).
    """
    disp = _check_lists(neigh)
    _check_volume(volume)
    n = None if vel is None else vel.shape[0]
    mass = _per_particle("mass", mass, n)
    rho = _per_particle("rho", rho, mass.shape[0])
    rows, _, local = _select(neigh, None)
    _, he = _entry_h(h, neigh, local, rows)
    j = neigh.indices
    w = kernel.grad_factor(neigh.distances, he)
    w *= mass[j]
    if volume == "neighbour":
        w /= rho[j]
    cols = _cols(kernel)
    r = [disp[:, a] for a in cols]
    dv = None
    if vel is not None:
        ci = neigh.centres[local]
        dv = [_gather(vel[:, a], ci) - _gather(vel[:, a], j) for a in cols]
    # the centre's 1 / rho_i (volume = centre) is applied per row, after the sums
    row_scale = 1.0 / rho[neigh.centres] if volume == "centre" else None
    return local, w, r, dv, row_scale


def _check_volume(volume: str) -> None:
    if volume not in VOLUMES:
        raise SettingsError(f"volume must be one of {', '.join(VOLUMES)}, got {volume!r}")


def _invert(m: np.ndarray, min_condition: float) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of each symmetric positive semi-definite matrix; identity where singular."""
    d = m.shape[-1]
    eig = np.linalg.eigvalsh(m) if m.shape[0] else np.zeros((0, d))
    big = np.abs(eig).max(axis=1) if m.shape[0] else np.zeros(0)
    ok = np.isfinite(big) & (big > 0) & (np.abs(eig).min(axis=1) > min_condition * big)
    out = np.broadcast_to(np.eye(d), m.shape).copy()
    if ok.any():
        out[ok] = np.linalg.inv(m[ok])
    return out, ~ok


def _moment(local, weights, a, b, n):
    return np.bincount(local, weights=weights * a * b, minlength=n)


def correction_matrices(
    neigh: Neighbours,
    mass: np.ndarray,
    rho: np.ndarray,
    kernel: Kernel,
    h,
    volume: str = "centre",
    min_condition: float = MIN_CONDITION,
) -> tuple[np.ndarray, np.ndarray]:
    """Kernel-gradient correction (renormalisation) matrices ``L_i`` of every centre row.

    ``L_i = (sum_j V_j grad_i W_ij (x) r_ji)^-1`` (Bonet and Lok 1999), ``r_ji = -r_ij``,
    in the run's dimensions (x-z in 2D). The matrix inverted, ``sum_j V_j |F_ij| r_ij (x)
    r_ij``, is symmetric positive semi-definite. With ``grad~_i W_ij = L_i grad_i W_ij`` the
    SPH gradient ``sum_j V_j (f_j - f_i) (x) grad~_i W_ij`` is exact for every linear
    field f (so is the corrected vorticity, which uses this ``V_j``).

    Parameters
    ----------
    neigh : Neighbours
        Lists with displacements.
    mass, rho : ndarray, shape (N,)
        Masses and densities of the frame's particles.
    kernel : Kernel
        The kernel (its ``dim`` sets 2D or 3D).
    h : float or ndarray, shape (n_centres,)
        Smoothing length.
    volume : {"centre", "neighbour"}
        ``V_j = m_j / rho_i`` or ``m_j / rho_j`` (see :func:`vorticity`).
    min_condition : float
        A matrix whose smallest eigenvalue is below ``min_condition`` times its largest
        (too few neighbours, or all on one line: isolated particles, thin jets, drops) is
        not inverted.

    Returns
    -------
    L : ndarray, shape (n_centres, D, D)
        The correction, the identity where it could not be inverted.
    fallback : ndarray of bool, shape (n_centres,)
        True where the identity was used (the uncorrected gradient).
    """
    local, w, r, _, row_scale = _vorticity_entries(neigh, None, mass, rho, kernel, h, volume)
    return _invert(_matrix_m(local, w, r, row_scale, neigh.n_centres), min_condition)


def _matrix_m(local, w, r, row_scale, n):
    d = len(r)
    m = np.empty((n, d, d))
    for a in range(d):
        for b in range(a, d):
            m[:, a, b] = -_moment(local, w, r[a], r[b], n)
            m[:, b, a] = m[:, a, b]
    if row_scale is not None:
        m *= row_scale[:, None, None]
    return m


def vorticity(
    neigh: Neighbours,
    vel: np.ndarray,
    mass: np.ndarray,
    rho: np.ndarray,
    kernel: Kernel,
    h,
    corrected: bool = False,
    volume: str = "centre",
    return_fallback: bool = False,
    min_condition: float = MIN_CONDITION,
    backend: str = "fast",
):
    """SPH vorticity of every centre row (METHOD.md section 4).

    ``omega_i = sum_j V_j (v_i - v_j) x grad_i W_ij``, the SPH difference form of
    ``curl v`` at particle i, with the sign of DualSPHysics's PartVTK ``Vor``: in 2D the
    y component ``d vx/dz - d vz/dx``, so the solid-body rotation
    ``(vx, vz) = Omega (z - zc, -(x - xc))`` gives ``2 Omega``.

    Parameters
    ----------
    neigh : Neighbours
        Lists with displacements (any kernel support; the kernel is evaluated at ``h``).
    vel : ndarray, shape (N, 3)
        Velocities of the frame's particles.
    mass, rho : ndarray, shape (N,)
        Masses and densities.
    kernel : Kernel
        The kernel; ``kernel.dim == 2`` gives the y component only (x-z plane).
    h : float or ndarray, shape (n_centres,)
        Smoothing length.
    corrected : bool
        Apply the kernel-gradient correction ``L_i`` (:func:`correction_matrices`),
        ``grad~_i W_ij = L_i grad_i W_ij``: exact for linear velocity fields, free surface
        included; where ``L_i`` cannot be inverted the uncorrected gradient is used and the
        row is reported as a fallback.
    volume : {"centre", "neighbour"}
        ``V_j = m_j / rho_i``, what DualSPHysics's PartVTK writes as ``Vor`` (on the real
        v5.0 part, bit for bit after rounding to float32, with every particle type as
        neighbour, the period not applied, and the bi4 head's h; ``docs/sph.md``), the
        default; or
        ``V_j = m_j / rho_j`` as METHOD.md section 4 writes it. The two differ by
        ``rho_i / rho_j - 1``, about 1e-3 relative in a weakly compressible run. The
        corrected vorticity is the same for both when every density is equal.
    return_fallback : bool
        Also return the fallback mask.
    min_condition : float
        See :func:`correction_matrices`.
    backend : {"fast", "numpy"}
        ``fast`` sums the uncorrected form with the compiled loop of
        :mod:`dsph_post.sph._numba_sums` (when numba is installed); ``numpy`` is the
        vectorised reference. They are equal bit for bit (the same terms, each row summed
        in list order: ``np.bincount`` adds in that order too).

    Returns
    -------
    omega : ndarray, shape (n_centres, 3)
        The vorticity [1/s].
    fallback : ndarray of bool, shape (n_centres,)
        Only with ``return_fallback``: rows where the correction was asked for but not
        applied (always False when ``corrected`` is False).

    Notes
    -----
    The corrected form is summed as ``omega_a = eps_acd (G_i L_i^T)_cd`` with the per-row
    moments ``G_cb = sum_j V_j F_ij (v_ij)_c (r_ij)_b``, so ``L_i`` is never gathered per
    pair.
    """
    vel = _per_particle("vel", vel, None, vector=True)
    _choose_backend(backend)
    if not corrected and _use_compiled(backend):
        from . import _numba_sums
        from ._compiled import call as compiled_call

        disp = _check_lists(neigh)
        _check_volume(volume)
        mass = _per_particle("mass", mass, vel.shape[0])
        rho = _per_particle("rho", rho, vel.shape[0])
        rows = np.arange(neigh.n_centres, dtype=np.int64)
        kind, a, h_rows, scale = _compiled_kernel(kernel, *_row_h(h, neigh, rows))
        out = compiled_call(
            _numba_sums.vorticity_sum,
            neigh.offsets, neigh.indices, neigh.centres, neigh.distances, disp,
            np.ascontiguousarray(vel), np.ascontiguousarray(mass), np.ascontiguousarray(rho),
            h_rows, scale, kind, a, kernel.dim, volume == "centre",
        )  # fmt: skip
        fallback = np.zeros(neigh.n_centres, dtype=bool)
        return (out, fallback) if return_fallback else out
    local, w, r, dv, row_scale = _vorticity_entries(neigh, vel, mass, rho, kernel, h, volume)
    n = neigh.n_centres
    out = np.zeros((n, 3))
    fallback = np.zeros(n, dtype=bool)
    if not corrected:
        if kernel.dim == 2:  # (dv x r)_y = dv_z r_x - dv_x r_z
            cy = dv[1] * r[0]
            cy -= dv[0] * r[1]
            cy *= w
            out[:, 1] = np.bincount(local, weights=cy, minlength=n)
        else:
            for a, (b, c) in enumerate(((1, 2), (2, 0), (0, 1))):
                comp = dv[b] * r[c]
                comp -= dv[c] * r[b]
                comp *= w
                out[:, a] = np.bincount(local, weights=comp, minlength=n)
        if row_scale is not None:
            out *= row_scale[:, None]
    else:
        lmat, fallback = _invert(_matrix_m(local, w, r, row_scale, n), min_condition)
        d = len(r)
        g = np.empty((n, d, d))
        for a in range(d):
            for b in range(d):
                g[:, a, b] = _moment(local, w, dv[a], r[b], n)
        if row_scale is not None:
            g *= row_scale[:, None, None]
        gl = np.einsum("ncb,ndb->ncd", g, lmat)  # G L^T
        if kernel.dim == 2:  # coordinates (x, z): omega_y = (G L^T)_zx - (G L^T)_xz
            out[:, 1] = gl[:, 1, 0] - gl[:, 0, 1]
        else:
            out[:, 0] = gl[:, 1, 2] - gl[:, 2, 1]
            out[:, 1] = gl[:, 2, 0] - gl[:, 0, 2]
            out[:, 2] = gl[:, 0, 1] - gl[:, 1, 0]
        if fallback.any():
            log.debug("kernel correction not applied to %d rows", int(fallback.sum()))
    return (out, fallback) if return_fallback else out


def vorticity_reference(
    neigh: Neighbours,
    vel,
    mass,
    rho,
    kernel: Kernel,
    h,
    corrected: bool = False,
    volume: str = "centre",
    min_condition: float = MIN_CONDITION,
) -> np.ndarray:
    """Reference of :func:`vorticity`: a loop over the centres, the formula written out."""
    vel = np.asarray(vel, float)
    mass, rho = np.asarray(mass, float), np.asarray(rho, float)
    hs = np.broadcast_to(np.asarray(h, float), (neigh.n_centres,))
    cols = _cols(kernel)
    out = np.zeros((neigh.n_centres, 3))
    for c in range(neigh.n_centres):  # reference implementation: loop over particles
        i = neigh.centres[c]
        j, r = neigh.of(c)
        rij = neigh.displacements_of(c)
        vol = mass[j] / (rho[j] if volume == "neighbour" else rho[i])
        grad = kernel.grad_factor(r, hs[c])[:, None] * rij
        if corrected and j.size:
            m = np.zeros((len(cols), len(cols)))
            for k in range(j.size):
                m += vol[k] * np.outer(grad[k, cols], -rij[k, cols])
            s = np.linalg.svd(m, compute_uv=False)
            if s[-1] > min_condition * s[0] and s[0] > 0:
                grad[:, cols] = grad[:, cols] @ np.linalg.inv(m).T
        out[c] = np.sum(vol[:, None] * np.cross(vel[i] - vel[j], grad), axis=0)
        if kernel.dim == 2:
            out[c, [0, 2]] = 0.0
    return out


# --------------------------------------------------------------------------------------
# the momentum equation (paper eqn 1, METHOD.md section 6)
# --------------------------------------------------------------------------------------


def _momentum_sum(
    idx,
    i,
    local,
    n_rows,
    neigh,
    vel,
    press,
    mass,
    rho,
    boundary,
    kernel,
    he,
    cs0,
    alpha,
    visco_bound_factor,
    tensile,
):
    """``sum_j m_j [(p_i + p_j)/(rho_i rho_j) + Pi_ij (+ R_ij)] F_ij r_ij`` per row.

    ``idx`` selects the CSR entries (None: all), ``i`` is each entry's centre particle and
    ``local`` its output row. Component-wise 1D gathers, not (N, 3) rows (docs/performance.md).
    """

    def take(arr):
        return arr if idx is None else arr[idx]

    r = take(neigh.distances)
    j = take(neigh.indices)
    cols = _cols(kernel)
    disp = neigh.displacements
    rc = [take(disp[:, a]) for a in cols]
    dot = np.zeros(r.shape[0])
    for a, ra in zip(cols, rc, strict=True):
        comp = _gather(vel[:, a], i)
        comp -= _gather(vel[:, a], j)
        comp *= ra
        dot += comp
    rho_i, rho_j = rho[i], rho[j]
    p_i, p_j = press[i], press[j]
    prs = (p_i + p_j) / (rho_i * rho_j)
    if tensile:
        prs += tensile_correction(kernel, r, he, p_i, rho_i, p_j, rho_j)
    approaching = dot < 0
    if np.any(approaching):
        ap = np.flatnonzero(approaching)
        h_ap = he[ap] if np.ndim(he) else he
        mu = h_ap * dot[ap] / (r[ap] * r[ap] + EPS_VISCO * h_ap * h_ap)
        alpha_ij = np.where(boundary[j[ap]], alpha * visco_bound_factor, alpha)
        prs[ap] -= alpha_ij * cs0 * mu / (0.5 * (rho_i[ap] + rho_j[ap]))
    coef = kernel.grad_factor(r, he)
    coef *= mass[j]
    coef *= prs
    out = np.zeros((n_rows, 3))
    for a, ra in zip(cols, rc, strict=True):
        out[:, a] = np.bincount(local, weights=coef * ra, minlength=n_rows)
    return out


def _momentum_compiled(
    rows, stops, neigh, vel, press, mass, rho, boundary, kernel, h_rows, scalar, cs0, alpha,
    visco_bound_factor,
):  # fmt: skip
    """:func:`_momentum_sum` of the rows ``rows``, entries up to ``stops``, compiled.

    ``h_rows`` is the h of each row, ``scalar`` h itself when it is one float (else None).
    """
    from . import _numba_sums
    from ._compiled import call as compiled_call

    kind, a, h_rows, scale = _compiled_kernel(kernel, h_rows, scalar)
    return compiled_call(
        _numba_sums.momentum_sum,
        rows, np.ascontiguousarray(stops, dtype=np.int64), neigh.offsets, neigh.indices,
        neigh.centres, neigh.distances, neigh.displacements, h_rows, scale, kind, a,
        np.ascontiguousarray(vel), np.ascontiguousarray(press), np.ascontiguousarray(mass),
        np.ascontiguousarray(rho), boundary, float(cs0), float(alpha),
        float(visco_bound_factor), EPS_VISCO, kernel.dim,
    )  # fmt: skip


def _check_momentum(vel, press, mass, rho, boundary, gravity, cs0, alpha, visco_bound_factor):
    vel = _per_particle("vel", vel, None, vector=True)
    n = vel.shape[0]
    press = _per_particle("press", press, n)
    mass = _per_particle("mass", mass, n)
    rho = _per_particle("rho", rho, n)
    boundary = np.asarray(boundary)
    if boundary.shape != (n,):
        raise SettingsError(f"boundary must be one flag a particle, got shape {boundary.shape}")
    gravity = np.asarray(gravity, dtype=np.float64)
    if gravity.shape != (3,):
        raise SettingsError(f"gravity must be a 3-vector, got {gravity!r}")
    for name, value in (("cs0", cs0), ("alpha", alpha), ("visco_bound_factor", visco_bound_factor)):
        if not (np.isfinite(value) and value >= 0):
            raise SettingsError(f"{name} must be a non-negative number, got {value!r}")
    return vel, press, mass, rho, boundary.astype(bool), gravity


def _check_tensile(kernel: Kernel, tensile: bool) -> None:
    if tensile and kernel.name != "cubic":
        raise SettingsError(
            f"the tensile correction is for the cubic spline only, not {kernel.name}"
        )


def acceleration(
    neigh: Neighbours,
    vel: np.ndarray,
    press: np.ndarray,
    mass: np.ndarray,
    rho: np.ndarray,
    boundary: np.ndarray,
    kernel: Kernel,
    h,
    cs0: float,
    alpha: float,
    visco_bound_factor: float = 1.0,
    gravity=(0.0, 0.0, -9.81),
    rows=None,
    tensile: bool = False,
    backend: str = "fast",
) -> np.ndarray:
    """Full SPH acceleration, paper eqn 1 as DualSPHysics computes it (METHOD.md section 6).

    ``a_i = g - sum_j m_j [ (p_i + p_j) / (rho_i rho_j) + Pi_ij ] grad_i W(r_ij, h)``,

    ``Pi_ij = -alpha_ij cs0 mu_ij / rho_bar_ij`` when ``v_ij . r_ij < 0``, else 0 (artificial
    viscosity, Monaghan 1992, with beta = 0); ``mu_ij = h v_ij . r_ij / (r_ij^2 + 0.01
    h^2)``; ``rho_bar_ij = (rho_i + rho_j) / 2``; ``alpha_ij = alpha`` for a fluid neighbour
    and ``alpha * visco_bound_factor`` for a boundary one (DualSPHysics's
    ``ViscoBoundFactor``). With ``tensile`` (cubic spline only) DualSPHysics's tensile
    correction :func:`~dsph_post.sph.kernels.tensile_correction` is added to the pressure
    term. DualSPHysics's PartVTK writes as ``Ace`` this with ``alpha`` doubled
    (``docs/sph.md``).

    Parameters
    ----------
    neigh : Neighbours
        Lists with displacements.
    vel : ndarray, shape (N, 3)
        Velocities.
    press, mass, rho : ndarray, shape (N,)
        Pressure [Pa], mass [kg], density [kg/m^3].
    boundary : ndarray of bool, shape (N,)
        True for boundary particles (fixed, moving, floating).
    kernel : Kernel
        The kernel.
    h : float or ndarray, shape (n_centres,)
        Smoothing length (also in ``mu_ij``).
    cs0 : float
        Speed of sound at rest, ``sqrt(gamma B / rho0)``.
    alpha : float
        Artificial viscosity coefficient (DualSPHysics ``Visco``).
    visco_bound_factor : float
        Factor of alpha for boundary neighbours.
    gravity : 3-vector
        Added to every row.
    rows : ndarray of int or bool, optional
        Only these centre rows (indices into 0..n_centres-1 or a mask); all by default.
    tensile : bool
        Cubic spline tensile correction.
    backend : {"fast", "numpy"}
        ``fast`` sums with the compiled loop of :mod:`dsph_post.sph._numba_sums` (when
        numba is installed; without ``tensile``); ``numpy`` is the vectorised reference.

    Returns
    -------
    ndarray, shape (n_rows, 3)
        The acceleration [m/s^2] of each row asked for, in that order.
    """
    _check_lists(neigh)
    _choose_backend(backend)
    _check_tensile(kernel, tensile)
    vel, press, mass, rho, boundary, gravity = _check_momentum(
        vel, press, mass, rho, boundary, gravity, cs0, alpha, visco_bound_factor
    )
    if not tensile and _use_compiled(backend):
        rows = _rows(neigh, rows)
        h_rows, scalar = _row_h(h, neigh, rows)
        total = _momentum_compiled(
            rows, neigh.offsets[rows + 1], neigh, vel, press, mass, rho, boundary, kernel,
            h_rows, scalar, cs0, alpha, visco_bound_factor,
        )  # fmt: skip
        return np.subtract(gravity, total, out=total)  # in place, no new array
    rows, idx, local = _select(neigh, rows)
    _, he = _entry_h(h, neigh, local, rows)
    centre = neigh.centres[rows][local]
    if rows.size == neigh.n_centres and np.array_equal(rows, np.arange(rows.size)):
        idx = None  # every entry, in order: no copy of the CSR arrays
    total = _momentum_sum(
        idx, centre, local, rows.size, neigh, vel, press, mass, rho, boundary, kernel, he,
        cs0, alpha, visco_bound_factor, tensile,
    )  # fmt: skip
    return gravity - total


def acceleration_reference(
    neigh: Neighbours,
    vel,
    press,
    mass,
    rho,
    boundary,
    kernel: Kernel,
    h,
    cs0: float,
    alpha: float,
    visco_bound_factor: float = 1.0,
    gravity=(0.0, 0.0, -9.81),
    rows=None,
    tensile: bool = False,
) -> np.ndarray:
    """Reference of :func:`acceleration`: a loop over the centres and their neighbours."""
    rows = np.arange(neigh.n_centres) if rows is None else np.asarray(rows)
    if rows.dtype == bool:
        rows = np.flatnonzero(rows)
    hs = np.broadcast_to(np.asarray(h, float), (neigh.n_centres,))
    out = np.zeros((rows.size, 3))
    for k, c in enumerate(rows):  # reference implementation: loop over particles
        out[k] = _reference_row(
            neigh, c, neigh.counts[c], hs[c], vel, press, mass, rho, boundary, kernel, cs0,
            alpha, visco_bound_factor, gravity, tensile,
        )  # fmt: skip
    return out


def _reference_row(
    neigh, c, count, h, vel, press, mass, rho, boundary, kernel, cs0, alpha, vbf, gravity,
    tensile,
):  # fmt: skip
    i = neigh.centres[c]
    j_all, r_all = neigh.of(c)
    rij_all = neigh.displacements_of(c)
    a = np.array(gravity, dtype=np.float64)
    for k in range(count):
        j, r, rij = j_all[k], r_all[k], rij_all[k]
        grad = kernel.grad_factor(r, h) * rij
        term = (press[i] + press[j]) / (rho[i] * rho[j])
        if tensile:
            term += tensile_correction(kernel, r, h, press[i], rho[i], press[j], rho[j])
        vdotr = float(np.dot(vel[i] - vel[j], rij))
        if vdotr < 0:
            mu = h * vdotr / (r * r + EPS_VISCO * h * h)
            alpha_ij = alpha * vbf if boundary[j] else alpha
            term += -alpha_ij * cs0 * mu / ((rho[i] + rho[j]) / 2)
        a -= mass[j] * term * grad
    return a


# --------------------------------------------------------------------------------------
# segmentwise acceleration (paper 2.3, METHOD.md section 6)
# --------------------------------------------------------------------------------------


def segment_h(
    neigh: Neighbours, disc_first: np.ndarray, rows=None
) -> tuple[np.ndarray, np.ndarray]:
    """Smoothing length ``h1`` of segment 1 of each row asked for.

    ``2 h1_i = (r_(i,k) + r_(i,k+1)) / 2`` with ``k = disc_first[i]`` the number of
    neighbours in segment 1 (1-based: neighbour k is the last before the break, k + 1 the
    first after it), so the rescaled kernel's support ends midway across the break.

    Parameters
    ----------
    neigh : Neighbours
        Lists sorted by distance.
    disc_first : ndarray of int, shape (n_centres,)
        Neighbours in segment 1 (0: no break).
    rows : ndarray of int or bool, optional
        The centre rows; by default every row with ``disc_first >= 1``.

    Returns
    -------
    rows : ndarray of int64
        The rows.
    h1 : ndarray of float64
        ``h1`` of each; NaN for a row without a break (``disc_first == 0``), and where
        ``h1`` would be 0 (segment 1 and the neighbour after it coincide with the particle:
        the rescaled kernel has no support, so the segment's smoothing is undefined).

    Raises
    ------
    SettingsError
        ``disc_first`` of the wrong length, negative, or not below the row's neighbour
        count (a break needs a neighbour after it).
    """
    disc_first = np.asarray(disc_first)
    if disc_first.shape != (neigh.n_centres,) or disc_first.dtype.kind not in "iu":
        raise SettingsError(
            f"disc_first must be one integer a centre row ({neigh.n_centres}), "
            f"got {disc_first.dtype} {disc_first.shape}"
        )
    if rows is None:
        rows = np.flatnonzero(disc_first >= 1)
    rows = _rows(neigh, rows)
    k = disc_first[rows].astype(np.int64)
    counts = neigh.counts[rows]
    if np.any(k < 0) or np.any((k >= counts) & (k > 0)):
        bad = rows[(k < 0) | ((k >= counts) & (k > 0))][0]
        raise SettingsError(
            f"disc_first of centre row {int(bad)} is {int(disc_first[bad])} with "
            f"{int(neigh.counts[bad])} neighbours: segment 1 must end before the last one"
        )
    h1 = np.full(rows.size, np.nan)
    has = k >= 1
    start = neigh.offsets[rows[has]]
    last = neigh.distances[start + k[has] - 1]
    after = neigh.distances[start + k[has]]
    h1[has] = 0.25 * (last + after)
    # segment 1 and the first neighbour after the break all on the centre (coincident
    # particles): the rescaled kernel has no support, the segment's smoothing is undefined
    h1[h1 <= 0] = np.nan
    return rows, h1


def segment_acceleration(
    neigh: Neighbours,
    disc_first: np.ndarray,
    vel: np.ndarray,
    press: np.ndarray,
    mass: np.ndarray,
    rho: np.ndarray,
    boundary: np.ndarray,
    kernel: Kernel,
    cs0: float,
    alpha: float,
    visco_bound_factor: float = 1.0,
    gravity=(0.0, 0.0, -9.81),
    rows=None,
    segment_norm: str = "analytic",
    tensile: bool = False,
    h1=None,
    backend: str = "fast",
) -> tuple[np.ndarray, np.ndarray]:
    """Segmentwise acceleration ``a1_i`` (paper 2.3, METHOD.md section 6).

    The sum of :func:`acceleration` (paper eqn 1, gravity included) over segment 1 only, the
    first ``disc_first[i]`` neighbours of row i (the lists are sorted by distance), with the
    kernel rescaled to ``h1_i`` (:func:`segment_h`); the kernel keeps its analytic
    normalisation for ``h1`` (it integrates to 1), and ``mu_ij`` uses ``h1`` too
    (**Decision** of METHOD.md).

    ``segment_norm = "shepard"`` also divides the SPH sum (not g) by the Shepard sum
    ``S_i = V_i W(0, h1) + sum_(j in segment 1) V_j W(r_ij, h1)``, ``V = m / rho``. The
    particle itself is included as the Shepard filter does: a complete neighbourhood then
    gives ``S_i = 1`` to the discretisation error (without it, about 0.72 in 2D at the
    DualSPHysics ratio h/dp = 1.41).

    Parameters
    ----------
    neigh : Neighbours
        Lists with displacements, sorted by distance.
    disc_first : ndarray of int, shape (n_centres,)
        Neighbours in segment 1 (0: no break).
    vel, press, mass, rho, boundary, kernel, cs0, alpha, visco_bound_factor, gravity, tensile
        As for :func:`acceleration`.
    rows : ndarray of int or bool, optional
        The centre rows to compute; by default every row with ``disc_first >= 1``. Only
        these rows are computed.
    segment_norm : {"analytic", "shepard"}
        Normalisation of the rescaled kernel.
    h1 : ndarray, shape (n_rows,), optional
        Use these smoothing lengths instead of :func:`segment_h`'s (tests: a segment
        covering the whole neighbourhood with ``h1 = h`` is the full acceleration).
    backend : {"fast", "numpy"}
        As for :func:`acceleration`: ``fast`` sums segment 1 with the same compiled loop
        (without ``tensile``; the Shepard sum stays numpy), ``numpy`` is the vectorised
        reference.

    Returns
    -------
    a1 : ndarray, shape (n_rows, 3)
        Segmentwise acceleration [m/s^2]; NaN for a row without a break or with
        ``h1 = 0`` (:func:`segment_h`).
    h1 : ndarray, shape (n_rows,)
        The smoothing length used for each row [m]; NaN there too.
    """
    _check_lists(neigh)
    _choose_backend(backend)
    _check_tensile(kernel, tensile)
    if segment_norm not in SEGMENT_NORMS:
        raise SettingsError(
            f"segment_norm must be one of {', '.join(SEGMENT_NORMS)}, got {segment_norm!r}"
        )
    vel, press, mass, rho, boundary, gravity = _check_momentum(
        vel, press, mass, rho, boundary, gravity, cs0, alpha, visco_bound_factor
    )
    if h1 is None:
        rows, h1_rows = segment_h(neigh, disc_first, rows)
    else:
        disc_first = np.asarray(disc_first)
        if disc_first.shape != (neigh.n_centres,) or disc_first.dtype.kind not in "iu":
            raise SettingsError(f"disc_first must be one integer a centre row ({neigh.n_centres})")
        rows = _rows(neigh, np.flatnonzero(disc_first >= 1) if rows is None else rows)
        h1_rows = np.asarray(h1, dtype=np.float64)
        if h1_rows.shape != rows.shape or not np.all(h1_rows > 0):
            raise SettingsError(f"h1 must hold one positive value a row ({rows.size})")
        if np.any(disc_first[rows] > neigh.counts[rows]) or np.any(disc_first[rows] < 1):
            raise SettingsError("with h1 given, disc_first must lie in 1..neighbour count")
    has = np.isfinite(h1_rows)
    k = np.asarray(disc_first)[rows].astype(np.int64)
    nh = int(has.sum())
    compiled = not tensile and _use_compiled(backend)
    if compiled:
        total = _momentum_compiled(
            rows[has], neigh.offsets[rows[has]] + k[has], neigh, vel, press, mass, rho,
            boundary, kernel, h1_rows[has], None, cs0, alpha, visco_bound_factor,
        )  # fmt: skip
    if not compiled or segment_norm == "shepard":
        idx, local = _entries(neigh.offsets[rows[has]], k[has])
        he = h1_rows[has][local]
    if not compiled:
        total = _momentum_sum(
            idx, neigh.centres[rows[has]][local], local, nh, neigh, vel, press, mass, rho,
            boundary, kernel, he, cs0, alpha, visco_bound_factor, tensile,
        )  # fmt: skip
    if segment_norm == "shepard":
        j = neigh.indices[idx]
        i = neigh.centres[rows[has]]
        shep = np.bincount(local, weights=mass[j] / rho[j] * kernel.w(neigh.distances[idx], he),
                           minlength=nh)  # fmt: skip
        shep += mass[i] / rho[i] * kernel.w(0.0, h1_rows[has])
        total = total / shep[:, None]
    a1 = np.full((rows.size, 3), np.nan)
    a1[has] = gravity - total
    return a1, h1_rows


def segment_acceleration_reference(
    neigh: Neighbours,
    disc_first,
    vel,
    press,
    mass,
    rho,
    boundary,
    kernel: Kernel,
    cs0: float,
    alpha: float,
    visco_bound_factor: float = 1.0,
    gravity=(0.0, 0.0, -9.81),
    rows=None,
    segment_norm: str = "analytic",
    tensile: bool = False,
    h1=None,
) -> tuple[np.ndarray, np.ndarray]:
    """Reference of :func:`segment_acceleration`: a loop over the rows, each written out."""
    disc_first = np.asarray(disc_first)
    rows = np.flatnonzero(disc_first >= 1) if rows is None else np.asarray(rows)
    if rows.dtype == bool:
        rows = np.flatnonzero(rows)
    a1 = np.full((rows.size, 3), np.nan)
    h1_out = np.full(rows.size, np.nan)
    for n, c in enumerate(rows):  # reference implementation: loop over particles
        k = int(disc_first[c])
        if k < 1:
            continue
        _, r = neigh.of(c)
        hc = float(h1[n]) if h1 is not None else (r[k - 1] + r[k]) / 4.0
        if not hc > 0:
            continue  # coincident neighbours: no segment to smooth over (see segment_h)
        h1_out[n] = hc
        a = _reference_row(
            neigh, c, k, hc, vel, press, mass, rho, boundary, kernel, cs0, alpha,
            visco_bound_factor, gravity, tensile,
        )  # fmt: skip
        if segment_norm == "shepard":
            i = neigh.centres[c]
            j = neigh.of(c)[0][:k]
            s = mass[i] / rho[i] * kernel.w(0.0, hc)
            for jj, rr in zip(j, r[:k], strict=True):
                s += mass[jj] / rho[jj] * kernel.w(rr, hc)
            a = np.asarray(gravity, float) + (a - np.asarray(gravity, float)) / s
        a1[n] = a
    return a1, h1_out
