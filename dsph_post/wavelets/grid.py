"""The paper's grid transform of the ``coherent`` stage (METHOD.md section 5, ``grid``).

The paper bins the particles onto a regular grid and applies a 2D wavelet transform there.
This module reproduces that:

1. **Binning.** Cells of size ``cell x dp`` (``cell = 1``: the particle spacing; any
   multiple, or ``"auto"``, :func:`grid_cell_size`) with the grid's origin at ``min(pos) -
   cell_size/2`` on every axis, so a particle of the initial lattice sits near a cell
   centre; the grid has a power of two cells along every axis (the smallest that holds
   every particle, at least 2). Each cell keeps **one** particle, the one nearest the cell
   centre (the lower index on ties); the others in that cell are ``uncaptured``. Empty
   cells hold 0.
2. **Transform.** ``pywt.wavedecn`` (``pywt.wavedec2`` in 2D: the same coefficients) with
   ``'sym3'`` (option ``'bior1.3'``) and ``mode='periodization'``, to ``level`` levels
   (default ``pywt.dwt_max_level`` of the shortest axis). Periodization keeps the number of
   coefficients equal to the number of cells and ``'sym3'`` orthonormal, so Parseval holds
   and every coefficient has the same noise variance; pywt's default ``'symmetric'`` mode
   would add boundary coefficients and break both. ``'bior1.3'`` is biorthogonal: the
   transform is exact but not orthonormal (noise variance differs between levels).
3. **One coefficient per cell.** Level ``j`` (1 the finest) band ``key`` (one ``'a'`` or
   ``'d'`` per axis) coefficient ``p`` belongs to cell ``2^j p + offset`` with ``offset =
   2^(j-1)`` on the ``'d'`` axes and 0 on the ``'a'`` axes; approximation ``p`` belongs to
   cell ``2^J p``. That is a bijection between coefficients and cells, each coefficient
   placed inside the dyadic block of ``2^j`` cells it describes (the grid analogue of the
   scattered transform's representative particles). A captured particle gets its cell's
   coefficient.

:func:`bin_particles` and :func:`coefficient_cells` are vectorised;
:func:`bin_particles_reference` and :func:`coefficient_cells_reference` loop, for the tests.
:func:`dsph_post.wavelets.threshold.coherent_vorticity` calls these for
``transform="grid"`` (this module imports nothing of the threshold's: no import cycle).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np
import pywt

from ..errors import InputError, SettingsError

__all__ = [
    "WAVELET",
    "WAVELETS",
    "GridBinning",
    "bin_particles",
    "bin_particles_reference",
    "coefficient_cells",
    "coefficient_cells_reference",
    "grid_forward",
    "grid_inverse",
    "block_occupied",
    "grid_cell_size",
]

#: The paper's grid wavelet.
WAVELET = "sym3"
#: The wavelets METHOD.md names (any pywt wavelet name is accepted).
WAVELETS = ("sym3", "bior1.3")
#: pywt signal extension: orthonormal, as many coefficients as cells.
MODE = "periodization"


@dataclass
class GridBinning:
    """Particles on the power-of-two grid.

    Attributes
    ----------
    shape : tuple of int
        Cells along each axis (powers of two).
    origin : ndarray
        Lower corner of cell ``(0, ..., 0)`` [m].
    cell_size : float
        Edge of a cell [m].
    cell : ndarray of int64, shape (n,)
        Flat (C order) index of the cell each particle falls in.
    captured : ndarray of bool, shape (n,)
        The particle is its cell's one particle (nearest the cell centre).
    """

    shape: tuple
    origin: np.ndarray
    cell_size: float
    cell: np.ndarray
    captured: np.ndarray

    @property
    def captured_fraction(self) -> float:
        """Fraction of the particles captured."""
        return float(np.mean(self.captured)) if self.captured.size else 0.0


def _pow2(m: int) -> int:
    return 1 << max(int(m) - 1, 0).bit_length()


def _grid_geometry(pos: np.ndarray, dp: float):
    if dp is None or not (np.isfinite(dp) and dp > 0):
        raise SettingsError(f"the grid transform needs the particle spacing dp > 0, got {dp}")
    origin = pos.min(axis=0) - 0.5 * dp
    idx = np.floor((pos - origin) / dp).astype(np.int64)
    shape = tuple(_pow2(max(int(m) + 1, 2)) for m in idx.max(axis=0))  # >= 2: one level
    return origin, idx, shape


def bin_particles(pos: np.ndarray, dp: float) -> GridBinning:
    """Bin particles onto the power-of-two grid, one per cell (vectorised).

    Parameters
    ----------
    pos : ndarray, shape (n, dim)
        Particle positions (2D: x, z).
    dp : float
        Cell size [m] (the particle spacing).

    Returns
    -------
    GridBinning
    """
    pos = np.asarray(pos, dtype=np.float64)
    n = pos.shape[0]
    if n == 0:
        raise InputError(None, "the grid transform needs at least one particle")
    origin, idx, shape = _grid_geometry(pos, dp)
    cell = np.ravel_multi_index(tuple(idx.T), shape)
    centre = origin + (idx + 0.5) * dp
    dist2 = np.sum((pos - centre) ** 2, axis=1)
    order = np.lexsort((np.arange(n), dist2, cell))
    first = np.ones(n, dtype=bool)
    first[1:] = cell[order[1:]] != cell[order[:-1]]
    captured = np.zeros(n, dtype=bool)
    captured[order[first]] = True
    return GridBinning(
        shape=shape, origin=origin, cell_size=float(dp), cell=cell, captured=captured
    )


def bin_particles_reference(pos: np.ndarray, dp: float) -> GridBinning:
    """Bin as :func:`bin_particles` does, with a loop over the particles (reference)."""
    pos = np.asarray(pos, dtype=np.float64)
    n, dim = pos.shape
    origin, _, shape = _grid_geometry(pos, dp)
    best: dict[tuple, tuple] = {}
    cells = np.empty(n, dtype=np.int64)
    for i in range(n):  # reference implementation: loop over particles on purpose
        ijk = tuple(int(math.floor((pos[i, a] - origin[a]) / dp)) for a in range(dim))
        flat = 0
        for a in range(dim):
            flat = flat * shape[a] + ijk[a]
        cells[i] = flat
        d2 = sum((pos[i, a] - (origin[a] + (ijk[a] + 0.5) * dp)) ** 2 for a in range(dim))
        if ijk not in best or (d2, i) < best[ijk]:
            best[ijk] = (d2, i)
    captured = np.zeros(n, dtype=bool)
    for _, i in best.values():
        captured[i] = True
    return GridBinning(
        shape=shape, origin=origin, cell_size=float(dp), cell=cells, captured=captured
    )


def _check_level(shape: tuple, wavelet: pywt.Wavelet, level: int | None) -> int:
    full = int(math.log2(min(shape)))  # >= 1: every axis has at least 2 cells
    if level is None:
        return max(min(pywt.dwt_max_level(min(shape), wavelet.dec_len), full), 1)
    level = int(level)
    if not 1 <= level <= full:
        raise SettingsError(f"grid level must lie in 1..{full} for a {shape} grid, got {level}")
    return level


def _wavelet(wavelet: str | None) -> pywt.Wavelet:
    name = WAVELET if wavelet is None else wavelet
    try:
        return pywt.Wavelet(name)
    except (ValueError, TypeError) as exc:
        raise SettingsError(f"unknown wavelet {name!r} (METHOD.md names {WAVELETS})") from exc


def coefficient_cells(shape: tuple, level: int) -> list:
    """Flat cell of every coefficient of a ``level``-level transform of a ``shape`` grid.

    Returns a list shaped like pywt's ``wavedecn`` output: the approximation's cells, then
    one dict per level (coarsest first) mapping each band key to its cells (arrays shaped
    like the coefficient arrays). See the module docstring for the rule.
    """
    dim = len(shape)
    j_top = level
    grids = np.meshgrid(*[np.arange(s >> j_top) for s in shape], indexing="ij")
    out = [np.ravel_multi_index(tuple(g << j_top for g in grids), shape)]
    for j in range(level, 0, -1):
        band = [np.arange(s >> j) for s in shape]
        grids = np.meshgrid(*band, indexing="ij")
        per = {}
        for key in _band_keys(dim):
            ijk = tuple(
                (g << j) + ((1 << (j - 1)) if ch == "d" else 0)
                for g, ch in zip(grids, key, strict=True)
            )
            per[key] = np.ravel_multi_index(ijk, shape)
        out.append(per)
    return out


def coefficient_cells_reference(shape: tuple, level: int) -> dict:
    """Cell -> (level, band key, index) of :func:`coefficient_cells`, cell by cell (reference).

    The level of cell ``c`` is ``1 +`` the fewest trailing zero bits of its indices (``>=
    level``: the approximation, level key ``0`` and band ``"a" * dim``).
    """
    out = {}
    for flat in range(int(np.prod(shape))):
        ijk = np.unravel_index(flat, shape)
        tz = [_trailing_zeros(int(v)) for v in ijk]
        t = min(tz)
        if t >= level:
            out[flat] = (0, "a" * len(shape), tuple(int(v) >> level for v in ijk))
            continue
        j = t + 1
        key = "".join("d" if z == t else "a" for z in tz)
        out[flat] = (j, key, tuple(int(v) >> j for v in ijk))
    return out


def _trailing_zeros(v: int) -> int:
    if v == 0:
        return 1 << 30
    return (v & -v).bit_length() - 1


def _band_keys(dim: int) -> list[str]:
    keys = []
    for b in range(1, 1 << dim):
        keys.append("".join("d" if (b >> (dim - 1 - a)) & 1 else "a" for a in range(dim)))
    return keys


def grid_forward(field: np.ndarray, dim: int, wavelet: pywt.Wavelet, level: int) -> list:
    """``pywt.wavedecn`` over the first ``dim`` axes of ``field`` (periodization)."""
    with warnings.catch_warnings():  # a level beyond dwt_max_level wraps, on purpose
        warnings.simplefilter("ignore", UserWarning)
        return pywt.wavedecn(field, wavelet, mode=MODE, level=level, axes=tuple(range(dim)))


def grid_inverse(coeffs: list, dim: int, wavelet: pywt.Wavelet) -> np.ndarray:
    """Inverse of :func:`grid_forward`."""
    return pywt.waverecn(coeffs, wavelet, mode=MODE, axes=tuple(range(dim)))


def block_occupied(occupied: np.ndarray, j: int) -> np.ndarray:
    """Which dyadic blocks of ``2^j`` cells per axis hold at least one occupied cell.

    ``occupied`` is the grid's boolean occupancy; the result has the shape of the level-``j``
    coefficient arrays (``shape >> j``).
    """
    shape = occupied.shape
    split = []
    for s in shape:
        split += [s >> j, 1 << j]
    return occupied.reshape(split).any(axis=tuple(range(1, 2 * len(shape), 2)))


def grid_cell_size(pos: np.ndarray, dp: float, cell: float | str = 1.0) -> float:
    """The grid's cell edge [m]: ``cell`` times ``dp``, or ``"auto"``.

    ``"auto"``: a power-of-two grid fitted to the domain. Along the longest axis of the
    particles' bounding box (extent ``E``) the grid has ``N`` cells, the largest power of
    two with cells no smaller than ``dp``, and the first and last cell centres on the
    extreme particles: ``cell_size = E / (N - 1)``, ``N = 2^floor(log2(E / dp + 1))``
    (so ``dp <= cell_size < 2 dp`` once ``E >= dp``). The paper's grid transform states no
    cell size; this is what "a grid of 2^n cells over the tank" gives.

    Parameters
    ----------
    pos : ndarray, shape (n, dim)
        Particle positions.
    dp : float
        Particle spacing [m].
    cell : float or "auto"
        Cell edge in units of ``dp`` (positive), or ``"auto"``.
    """
    if dp is None or not (np.isfinite(dp) and dp > 0):
        raise SettingsError(f"the grid transform needs the particle spacing dp > 0, got {dp}")
    if isinstance(cell, str):
        if cell != "auto":
            raise SettingsError(
                f"grid cell must be a positive multiple of dp or 'auto', got {cell!r}"
            )
        pos = np.asarray(pos, dtype=np.float64)
        extent = float(np.max(np.ptp(pos, axis=0))) if pos.size else 0.0
        if not extent >= dp:
            return float(dp)
        n = 1 << int(math.floor(math.log2(extent / dp + 1.0)))
        return extent / (n - 1)
    if isinstance(cell, bool) or not (np.isfinite(cell) and cell > 0):
        raise SettingsError(f"grid cell must be a positive multiple of dp or 'auto', got {cell!r}")
    return float(cell) * float(dp)
