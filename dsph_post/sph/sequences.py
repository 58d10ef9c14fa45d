"""Stage ``sequences`` (METHOD.md section 2, paper eqn 3).

The sequence of fluid particle i is, over its neighbours sorted by ``(r_ij, Idp_j)``
(neighbour 1 is the closest),

    s_ij = m_j (p_j + p_i) / (rho_j rho_i)                                   (eqn 3)

the pressure term of the SPH momentum equation without the kernel gradient. The values
are kept in the CSR layout of :class:`~dsph_post.sph.neighbours.Neighbours`.
"""

from __future__ import annotations

import numpy as np

from ..errors import SettingsError
from . import _compiled
from .neighbours import Neighbours

__all__ = ["sequences", "padded"]


def sequences(
    neigh: Neighbours,
    mass: np.ndarray,
    press: np.ndarray,
    rho: np.ndarray,
    backend: str = "fast",
) -> np.ndarray:
    """Sequence values ``s_ij = m_j (p_j + p_i) / (rho_j rho_i)`` (paper eqn 3).

    Parameters
    ----------
    neigh : Neighbours
        Sorted neighbour lists of the centre particles.
    mass, press, rho : ndarray, shape (N,)
        Mass [kg], pressure [Pa] and density [kg/m^3] of every particle of the frame.
    backend : {"fast", "numpy"}
        ``fast``: one compiled pass over the lists (``_numba_sums.sequence_values``);
        ``numpy``: gathers of the entries, the reference. The same
        expression in the same order: the same bits (``tests/test_sph_sequences.py``).

    Returns
    -------
    ndarray of float64
        One value per CSR entry, the same layout as ``neigh.distances``.
    """
    mass = np.asarray(mass, dtype=np.float64)
    press = np.asarray(press, dtype=np.float64)
    rho = np.asarray(rho, dtype=np.float64)
    if not (mass.shape == press.shape == rho.shape) or mass.ndim != 1:
        raise SettingsError("mass, press and rho need one value a particle each")
    if backend not in ("fast", "numpy"):
        raise SettingsError(f"sequences backend must be 'fast' or 'numpy', got {backend!r}")
    if backend == "fast":
        from . import _numba_sums

        return _compiled.call(
            _numba_sums.sequence_values,
            np.ascontiguousarray(neigh.offsets, dtype=np.int64),
            np.ascontiguousarray(neigh.indices, dtype=np.int64),
            np.ascontiguousarray(neigh.centres, dtype=np.int64),
            mass,
            press,
            rho,
        )
    i = np.repeat(neigh.centres, neigh.counts)
    j = neigh.indices
    return mass[j] * (press[j] + press[i]) / (rho[j] * rho[i])


def padded(
    values: np.ndarray, offsets: np.ndarray, fill: float = np.nan, width: int | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """CSR values as a padded ``(n, Lmax)`` block, with the length of each row.

    Parameters
    ----------
    values : ndarray
        CSR values (e.g. :func:`sequences`).
    offsets : ndarray of int, shape (n + 1,)
        CSR offsets.
    fill : float
        Value of the unused cells.
    width : int, optional
        Number of columns (at least the longest row); ``Lmax`` by default.

    Returns
    -------
    block : ndarray, shape (n, width)
        Row ``c`` holds sequence ``c`` in columns ``0..L_c-1``.
    lengths : ndarray of int64, shape (n,)
        ``L_c``.
    """
    offsets = np.asarray(offsets, dtype=np.int64)
    lengths = np.diff(offsets)
    lmax = int(lengths.max()) if lengths.size else 0
    if width is None:
        width = lmax
    elif width < lmax:
        raise SettingsError(f"width {width} is shorter than the longest sequence ({lmax})")
    values = np.asarray(values)
    dtype = np.result_type(values.dtype, np.asarray(fill).dtype)
    block = np.full((lengths.size, width), fill, dtype=dtype)
    rows = np.repeat(np.arange(lengths.size), lengths)
    cols = np.arange(values.size) - np.repeat(offsets[:-1], lengths)
    block[rows, cols] = values
    return block, lengths
