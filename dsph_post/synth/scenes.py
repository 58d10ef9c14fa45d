"""Synthetic 2D scenes whose answers are known exactly.

Every scene is a function ``scene_<name>(*, dp, parts, seed, ...) -> Scene`` that builds a
DualSPHysics-like case: realistic GenCase constants, a jittered particle lattice of spacing
``dp`` in the x-z plane (``y = data2d_posy = 0``) with wall particles and a free surface on
top, one :class:`~dsph_post.frame.Frame` per part with physical times, and per part a dict of
ground-truth arrays (exact vorticity, exact pressure, exact break index, ...).

Conventions shared by every scene (see ``docs/scenes.md``):

* Constants as GenCase computes them: ``h = coefh sqrt(2) dp`` (2D), ``cs0 = coefsound
  sqrt(|g| hswl)`` with ``hswl`` the height span of the fluid, ``b = cs0^2 rho0 / gamma``,
  ``massfluid = massbound = rho0 dp^2``; Wendland kernel; Idp ranges fixed < moving <
  floating < fluid; mk blocks numbered as GenCase does (``mk = mkbound + 10``, ``mk =
  mkfluid + 1``).
* Positions, velocities, density and ``Vor`` are rounded to float32 (what PartVTK and bi4
  store) before the frame is built, so a round trip through the writers and readers is
  exact. The pressure of a frame is the equation of state of that rounded density, as a
  reader computes it; the truth holds the exact (float64) answer.
* Truth arrays are in Idp order, the same order as the frame; ``truth["idp"]`` repeats the
  Idp for alignment. Quantities not defined for wall particles are NaN (floats) or -1 (ints).
  2D vorticity is the scalar y component ``d vx/dz - d vz/dx`` (METHOD.md section 4).
* Randomness comes only from ``numpy.random.default_rng`` streams spawned from
  ``numpy.random.SeedSequence(seed)``: the same seed gives the same bytes.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..frame import (
    FIXED,
    FLUID,
    KERNEL_WENDLAND,
    MOVING,
    CaseConstants,
    Frame,
    MkBlock,
    RawPart,
    build_frame,
)

__all__ = [
    "SCENES",
    "Scene",
    "gaussian_vortex_velocity",
    "gaussian_vortex_vorticity",
    "gencase_constants",
    "lamb_oseen_velocity",
    "lamb_oseen_vorticity",
    "part_times",
    "scene_coherent_noise",
    "scene_hydrostatic",
    "scene_lamb_oseen",
    "scene_pressure_step",
    "scene_rotation",
    "scene_sloshing",
    "scene_taylor_green",
    "sequence_breaks",
    "tank_lattice",
    "taylor_green_velocity",
    "taylor_green_vorticity",
]

#: GenCase numbering of mk values: ``mk = mkbound + MK_BOUND_FIRST``, ``mkfluid + MK_FLUID_FIRST``.
MK_BOUND_FIRST, MK_FLUID_FIRST = 10, 1

#: CFL number of the synthetic runs (used for the step counts written to Run.out).
CFL_NUMBER = 0.2


@dataclass
class Scene:
    """A synthetic case: constants, one frame per part, and the ground truth per part.

    Attributes
    ----------
    name : str
        The scene's key in :data:`SCENES` (``sloshing``, ``rotation`` ...).
    constants : CaseConstants
        Case constants as GenCase would write them (``case_name`` names the run files).
    frames : list of Frame
        One frame per part (``part`` 0, 1, ...), all particle types, sorted by Idp.
    truth : list of dict of numpy.ndarray
        Per part, the exact answers (Idp order; scalars as 0-d arrays).
    params : dict
        Every parameter the scene was built with (JSON-serialisable), seed included.
    partvtk_arrays : tuple of str
        The arrays a ``PartFluid_XXXX.vtk`` of this scene holds (PartVTK's default set,
        plus ``Vor`` where the scene prescribes the vorticity).
    description : str
        One line saying what the scene is.
    """

    name: str
    constants: CaseConstants
    frames: list[Frame]
    truth: list[dict[str, np.ndarray]]
    params: dict = field(default_factory=dict)
    partvtk_arrays: tuple[str, ...] = ("Idp", "Vel", "Rhop", "Type")
    description: str = ""

    @property
    def case_name(self) -> str:
        """Name of the case (``<case_name>.xml``)."""
        return self.constants.case_name

    @property
    def times(self) -> np.ndarray:
        """Physical time of each part [s]."""
        return np.array([f.time for f in self.frames], dtype=np.float64)


# --------------------------------------------------------------------------------------
# building blocks
# --------------------------------------------------------------------------------------


def gencase_constants(
    case_name: str,
    dp: float,
    *,
    hswl: float,
    coefh: float = 1.0,
    coefsound: float = 20.0,
    rho0: float = 1000.0,
    gamma: float = 7.0,
    gravity: tuple[float, float, float] = (0.0, 0.0, -9.81),
    visco: float = 0.01,
    visco_bound_factor: float = 1.0,
    casenfixed: int = 0,
    casenmoving: int = 0,
    casenfloat: int = 0,
    casenfluid: int = 0,
    mk_blocks: tuple[MkBlock, ...] = (),
    time_out: float = 0.01,
    domain_min: tuple[float, float, float] | None = None,
    domain_max: tuple[float, float, float] | None = None,
) -> CaseConstants:
    """Constants of a 2D (x-z) case computed the way GenCase v5.0 computes them.

    ``h = coefh * sqrt(2) * dp`` (2D; ``sqrt(3)`` in 3D), ``cs0 = coefsound * sqrt(|g| *
    hswl)``, ``b = cs0^2 * rho0 / gamma``, ``massfluid = massbound = rho0 * dp^2``. The real
    run CaseOpenFtMove (dp 0.02, coefh 1, coefsound 20, hswl 0.98) gives h = 0.0282843 and
    b = 549360, as its case XML says.

    Parameters
    ----------
    case_name : str
        Name of the case.
    dp : float
        Particle spacing [m].
    hswl : float
        Still water level used for the speed of sound [m] (GenCase's automatic value is the
        height span of the fluid particles).
    coefh, coefsound, rho0, gamma, gravity, visco, visco_bound_factor : float
        GenCase and DualSPHysics parameters of the same names.
    casenfixed, casenmoving, casenfloat, casenfluid : int
        Particle counts by type.
    mk_blocks : tuple of MkBlock
        The case's mk blocks.
    time_out : float
        ``TimeOut`` of the case: time between parts [s].
    domain_min, domain_max : tuple of float, optional
        Simulation domain.

    Returns
    -------
    CaseConstants
        The constants, ``data2d`` true, Wendland kernel, artificial viscosity.
    """
    h = coefh * math.sqrt(2.0) * dp
    cs0 = coefsound * math.sqrt(abs(gravity[2]) * hswl)
    b = cs0 * cs0 * rho0 / gamma
    mass = rho0 * dp * dp
    return CaseConstants(
        case_name=case_name,
        h=h,
        dp=dp,
        b=b,
        gamma=gamma,
        rho0=rho0,
        massfluid=mass,
        massbound=mass,
        gravity=tuple(float(g) for g in gravity),
        visco=visco,
        visco_bound_factor=visco_bound_factor,
        visco_treatment=1,
        kernel=KERNEL_WENDLAND,
        data2d=True,
        data2d_posy=0.0,
        periodic=(),
        casenfixed=casenfixed,
        casenmoving=casenmoving,
        casenfloat=casenfloat,
        casenfluid=casenfluid,
        mk_blocks=mk_blocks,
        time_out=time_out,
        domain_min=domain_min,
        domain_max=domain_max,
    )


def tank_lattice(
    width: float,
    fill: float,
    dp: float,
    *,
    wall_layers: int = 3,
    height: float | None = None,
    lid: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Nominal (unjittered) lattice of a 2D tank: fluid and wall particles in x-z.

    The tank's inner walls are at ``x = -width/2``, ``x = +width/2`` and ``z = 0``. Fluid
    particles sit at ``x = -width/2 + i dp`` (``i = 1 .. round(width/dp) - 1``) and ``z = k dp``
    for every ``k >= 1`` with ``k dp`` strictly below ``fill`` (this reproduces GenCase's
    20,654 fluid particles of the sloshing case at dp 0.002 and the paper's 82,708 at
    dp 0.001). Walls are ``wall_layers`` layers outwards from the inner walls, up to
    ``height``, with a lid on top when ``lid`` is true (GenCase's ``boxfill all``).

    Parameters
    ----------
    width, fill, dp : float
        Inner width, fill height and spacing [m].
    wall_layers : int
        Number of wall layers (GenCase's ``dp | bound`` box gives 1).
    height : float, optional
        Height of the side walls; default ``fill + 4 dp`` rounded up to the lattice.
    lid : bool
        Close the tank with a lid at ``height``.

    Returns
    -------
    fluid, walls : numpy.ndarray
        ``(n, 2)`` arrays of (x, z), fluid ordered z-major then x; walls likewise.
    """
    nxc = int(round(width / dp))
    nx = nxc - 1
    nz = int(math.ceil(fill / dp - 1e-9)) - 1
    if nx < 1 or nz < 1:
        raise ValueError(f"tank {width} x {fill} m holds no fluid particle at dp {dp}")
    if height is None:
        nzt = nz + 5
    else:
        nzt = int(round(height / dp))
    x0 = -width / 2.0
    ii, kk = np.meshgrid(np.arange(1, nx + 1), np.arange(1, nz + 1))
    fluid = np.column_stack([x0 + ii.ravel() * dp, kk.ravel() * dp])

    layers = np.arange(wall_layers)
    top = nzt if lid else nzt
    # wall lattice indices (i along x from the left inner wall, k along z from the floor)
    i_all = np.arange(-(wall_layers - 1), nxc + wall_layers)
    cols_k = np.arange(1, top + (1 if not lid else 0))

    def grid(i, k):  # every (i, k) pair, as rows
        ii_, kk_ = np.meshgrid(np.asarray(i), np.asarray(k))
        return np.column_stack([ii_.ravel(), kk_.ravel()]).astype(np.int64)

    parts = [grid(i_all, -layers), grid(-layers, cols_k), grid(nxc + layers, cols_k)]
    if lid:
        parts.append(grid(i_all, top + layers))
    cells = np.vstack(parts)
    order = np.lexsort((cells[:, 0], cells[:, 1]))
    cells = cells[order]
    walls = np.column_stack([x0 + cells[:, 0] * dp, cells[:, 1] * dp])
    return fluid, walls


def part_times(parts: int, time_out: float, rng: np.random.Generator) -> np.ndarray:
    """Physical times of the parts, like DualSPHysics's: ``k TimeOut`` plus a small overshoot.

    Part 0 is at t = 0; part k at ``k time_out`` plus a uniform overshoot below 1% of
    ``time_out`` (the real run writes 0.010019, 0.020045, ...), rounded to 1e-6 s, the
    precision of Run.out.
    """
    k = np.arange(parts, dtype=np.float64)
    over = rng.uniform(0.0, 0.01 * time_out, size=parts)
    over[0] = 0.0
    return np.round(k * time_out + over, 6)


def _f32(a: np.ndarray) -> np.ndarray:
    """Round to float32 and back: the values the files hold."""
    return np.asarray(a, dtype=np.float64).astype(np.float32).astype(np.float64)


def _xz_to_3d(xz: np.ndarray, posy: float = 0.0) -> np.ndarray:
    out = np.zeros((xz.shape[0], 3), dtype=np.float64)
    out[:, 0] = xz[:, 0]
    out[:, 1] = posy
    out[:, 2] = xz[:, 1]
    return out


def _inverse_eos(constants: CaseConstants, press: np.ndarray) -> np.ndarray:
    """Density whose Tait pressure is ``press``: ``rho0 (1 + p/b)^(1/gamma)``."""
    return constants.rho0 * np.power(1.0 + np.asarray(press) / constants.b, 1.0 / constants.gamma)


def _make_frame(
    constants: CaseConstants,
    idp: np.ndarray,
    pos: np.ndarray,
    vel: np.ndarray,
    rho: np.ndarray,
    time: float,
    part: int,
    extra: dict[str, np.ndarray] | None = None,
) -> Frame:
    """Build a validated frame from float64 arrays rounded to float32 (file precision)."""
    rho32 = _f32(rho)
    arrays = {
        "idp": np.asarray(idp, dtype=np.uint32),
        "pos": _f32(pos),
        "vel": _f32(vel),
        "rho": rho32,
        "press": constants.eos_pressure(rho32),
    }
    for name, arr in (extra or {}).items():
        arrays[name] = _f32(arr)
    raw = RawPart(
        path=Path(f"synth:{constants.case_name}/Part_{part:04d}"),
        arrays=arrays,
        time=float(time),
        part=part,
        fmt="synth",
    )
    return build_frame(raw, constants)


def _streams(seed: int, n: int) -> list[np.random.Generator]:
    """``n`` independent generators from one seed (jitter, times, noise ... never coupled)."""
    return [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(n)]


def _jitter(rng: np.random.Generator, n: int, dp: float, jitter: float) -> np.ndarray:
    """Uniform in-plane jitter in ``[-jitter dp, jitter dp]`` per coordinate, ``(n, 2)``."""
    return rng.uniform(-jitter * dp, jitter * dp, size=(n, 2))


def _domain(
    frames_pos: list[np.ndarray], margin: float
) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    allpos = np.vstack(frames_pos)
    lo = allpos.min(axis=0) - margin
    hi = allpos.max(axis=0) + margin
    lo[1] = hi[1] = 0.0
    return tuple(float(v) for v in lo), tuple(float(v) for v in hi)


@dataclass
class _Tank:
    """Nominal tank layout shared by the generic scenes."""

    fluid0: np.ndarray  # (nf, 2) jittered fluid positions at t = 0 (x, z)
    walls0: np.ndarray  # (nw, 2) wall positions (x, z)
    z_top: float  # nominal z of the top fluid layer
    surface: float  # free-surface height H = z_top + dp/2


def _tank(
    rng: np.random.Generator,
    width: float,
    fill: float,
    dp: float,
    jitter: float,
    wall_layers: int,
    height: float | None = None,
    lid: bool = False,
) -> _Tank:
    fluid, walls = tank_lattice(width, fill, dp, wall_layers=wall_layers, height=height, lid=lid)
    z_top = float(fluid[:, 1].max())
    # float32 from the start: every truth is evaluated at the positions the files hold
    fluid = _f32(fluid + _jitter(rng, fluid.shape[0], dp, jitter))
    return _Tank(fluid0=fluid, walls0=_f32(walls), z_top=z_top, surface=z_top + 0.5 * dp)


def _case_constants(
    case_name: str,
    dp: float,
    tank: _Tank,
    wall_type: int,
    positions: list[np.ndarray],
    **kw,
) -> CaseConstants:
    nw, nf = tank.walls0.shape[0], tank.fluid0.shape[0]
    blocks = (
        MkBlock(mk=MK_BOUND_FIRST, ptype=wall_type, begin=0, count=nw, mkbound=0),
        MkBlock(mk=MK_FLUID_FIRST, ptype=FLUID, begin=nw, count=nf, mkfluid=0),
    )
    hswl = tank.z_top - dp  # height span of the (unjittered) fluid lattice, as GenCase
    h = kw.get("coefh", 1.0) * math.sqrt(2.0) * dp
    dmin, dmax = kw.pop("domain", None) or _domain(positions, 2.0 * h)
    return gencase_constants(
        case_name,
        dp,
        hswl=hswl,
        casenfixed=nw if wall_type == FIXED else 0,
        casenmoving=nw if wall_type == MOVING else 0,
        casenfluid=nf,
        mk_blocks=blocks,
        domain_min=dmin,
        domain_max=dmax,
        **kw,
    )


def _rotate_xz(d: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rotate (x, z) offsets by ``angle`` in the sense of a positive y-vorticity flow.

    The flow ``v = Omega (dz, -dx)`` has y-vorticity ``+2 Omega``; this is its time-``t`` map
    for ``angle = Omega t``.
    """
    c, s = np.cos(angle), np.sin(angle)
    return np.column_stack([d[:, 0] * c + d[:, 1] * s, -d[:, 0] * s + d[:, 1] * c])


def _swirl(d: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """Velocity (vx, vz) of a circular flow with angular velocity ``omega`` at offsets ``d``."""
    return np.column_stack([omega * d[:, 1], -omega * d[:, 0]])


def _vel3(vxz: np.ndarray) -> np.ndarray:
    return _xz_to_3d(vxz, 0.0)


def _vor3(omega_y: np.ndarray) -> np.ndarray:
    out = np.zeros((omega_y.shape[0], 3), dtype=np.float64)
    out[:, 1] = omega_y
    return out


# --------------------------------------------------------------------------------------
# analytic fields (public, so tests can differentiate them independently)
# --------------------------------------------------------------------------------------


def lamb_oseen_velocity(
    xz: np.ndarray, centre: tuple[float, float], circulation: float, core: float
) -> np.ndarray:
    """Lamb-Oseen vortex velocity ``(vx, vz)`` at points ``xz`` ``(n, 2)``.

    ``v_theta(r) = circulation / (2 pi r) (1 - exp(-r^2 / core^2))``, turning so that the
    y-vorticity is positive for positive circulation.
    """
    d = np.asarray(xz, dtype=np.float64) - np.asarray(centre, dtype=np.float64)
    r2 = np.sum(d * d, axis=1)
    a2 = core * core
    # angular velocity v_theta / r, with its finite limit circulation / (2 pi a^2) at r = 0
    small = r2 < 1e-12 * a2
    safe = np.where(small, a2, r2)
    omega = np.where(
        small,
        circulation / (2.0 * math.pi * a2),
        -np.expm1(-safe / a2) * circulation / (2.0 * math.pi * safe),
    )
    return _swirl(d, omega)


def lamb_oseen_vorticity(
    xz: np.ndarray, centre: tuple[float, float], circulation: float, core: float
) -> np.ndarray:
    """Exact y-vorticity of :func:`lamb_oseen_velocity`: ``circulation/(pi a^2) exp(-r^2/a^2)``."""
    d = np.asarray(xz, dtype=np.float64) - np.asarray(centre, dtype=np.float64)
    r2 = np.sum(d * d, axis=1)
    return circulation / (math.pi * core * core) * np.exp(-r2 / (core * core))


def gaussian_vortex_velocity(
    xz: np.ndarray, centre: tuple[float, float], omega0: float, core: float
) -> np.ndarray:
    """Shielded Gaussian vortex: angular velocity ``omega0 exp(-r^2/core^2)``, ``(vx, vz)``.

    Its circulation vanishes at infinity, so it disturbs nothing far from its core.
    """
    d = np.asarray(xz, dtype=np.float64) - np.asarray(centre, dtype=np.float64)
    r2 = np.sum(d * d, axis=1)
    return _swirl(d, omega0 * np.exp(-r2 / (core * core)))


def gaussian_vortex_vorticity(
    xz: np.ndarray, centre: tuple[float, float], omega0: float, core: float
) -> np.ndarray:
    """Exact y-vorticity of :func:`gaussian_vortex_velocity`: ``omega0 e (2 - 2 r^2/a^2)``."""
    d = np.asarray(xz, dtype=np.float64) - np.asarray(centre, dtype=np.float64)
    q = np.sum(d * d, axis=1) / (core * core)
    return omega0 * np.exp(-q) * (2.0 - 2.0 * q)


def taylor_green_velocity(
    xz: np.ndarray,
    origin: tuple[float, float],
    kx: float,
    kz: float,
    u0: float,
    decay: float = 1.0,
) -> np.ndarray:
    """Taylor-Green cells ``vx = u0 sin(kx X) cos(kz Z)``, ``vz = -u0 kx/kz cos(kx X) sin(kz Z)``.

    ``(X, Z) = xz - origin``; divergence free; ``decay`` multiplies both components (the
    viscous decay ``exp(-nu (kx^2 + kz^2) t)``).
    """
    d = np.asarray(xz, dtype=np.float64) - np.asarray(origin, dtype=np.float64)
    sx, cx = np.sin(kx * d[:, 0]), np.cos(kx * d[:, 0])
    sz, cz = np.sin(kz * d[:, 1]), np.cos(kz * d[:, 1])
    return decay * u0 * np.column_stack([sx * cz, -(kx / kz) * cx * sz])


def taylor_green_vorticity(
    xz: np.ndarray,
    origin: tuple[float, float],
    kx: float,
    kz: float,
    u0: float,
    decay: float = 1.0,
) -> np.ndarray:
    """Exact y-vorticity of :func:`taylor_green_velocity`: ``-u0 (kz + kx^2/kz) sin sin``."""
    d = np.asarray(xz, dtype=np.float64) - np.asarray(origin, dtype=np.float64)
    return -decay * u0 * (kz + kx * kx / kz) * np.sin(kx * d[:, 0]) * np.sin(kz * d[:, 1])


def sequence_breaks(
    pos: np.ndarray, idp: np.ndarray, side: np.ndarray, radius: float, targets: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where a two-valued sequence jumps, for each target particle.

    Neighbours of particle ``i`` are all ``j != i`` with ``r_ij <= radius``, sorted by
    ``(r_ij, Idp_j)`` (METHOD.md section 1). With a value that depends only on ``side[j]``
    (the pressure step), the sequence jumps between neighbours ``b`` and ``b + 1`` (1-based)
    exactly where ``side`` changes.

    Parameters
    ----------
    pos : numpy.ndarray
        ``(n, 3)`` positions.
    idp : numpy.ndarray
        ``(n,)`` Idp.
    side : numpy.ndarray
        ``(n,)`` integer label of each particle's value.
    radius : float
        Kernel support ``2 h``.
    targets : numpy.ndarray
        Indices of the particles to evaluate (the fluid).

    Returns
    -------
    seq_len, first, count : numpy.ndarray
        Per target: number of neighbours, the 1-based index ``b`` of the first jump (0 when
        the sequence never jumps) and the number of jumps.
    """
    from scipy.spatial import cKDTree  # here: a batch imports this module for write_npz

    tree = cKDTree(pos)
    pairs = tree.query_pairs(radius * (1.0 + 1e-9), output_type="ndarray")
    i = np.concatenate([pairs[:, 0], pairs[:, 1]])
    j = np.concatenate([pairs[:, 1], pairs[:, 0]])
    d = pos[i] - pos[j]
    r = np.sqrt(np.sum(d * d, axis=1))
    keep = r <= radius
    i, j, r = i[keep], j[keep], r[keep]
    n = pos.shape[0]
    order = np.lexsort((idp[j], r, i))
    i, j = i[order], j[order]
    seq_len_all = np.bincount(i, minlength=n)
    starts = np.concatenate([[0], np.cumsum(seq_len_all)[:-1]])
    sj = side[j]
    jump = np.zeros(i.shape[0], dtype=bool)
    jump[1:] = (sj[1:] != sj[:-1]) & (i[1:] == i[:-1])
    count_all = np.bincount(i[jump], minlength=n)
    # position within the particle's sequence of the neighbour after the jump (0-based) = b
    rank = np.arange(i.shape[0]) - starts[i]
    first_all = np.zeros(n, dtype=np.int64)
    jumps_i, jumps_rank = i[jump], rank[jump]
    # the first jump of each particle: jumps are sorted by (i, rank), take the first per i
    is_first = np.ones(jumps_i.shape[0], dtype=bool)
    is_first[1:] = jumps_i[1:] != jumps_i[:-1]
    first_all[jumps_i[is_first]] = jumps_rank[is_first]
    targets = np.asarray(targets)
    return seq_len_all[targets], first_all[targets], count_all[targets]


# --------------------------------------------------------------------------------------
# scenes
# --------------------------------------------------------------------------------------


def _common_params(dp: float, parts: int, seed: int) -> None:
    if not dp > 0:
        raise ValueError(f"dp must be positive, got {dp}")
    if parts < 1:
        raise ValueError(f"parts must be at least 1, got {parts}")
    if seed < 0:
        raise ValueError(f"seed must be non-negative, got {seed}")


def _assemble(
    name: str,
    constants: CaseConstants,
    idp: np.ndarray,
    positions: list[np.ndarray],
    velocities: list[np.ndarray],
    pressures: list[np.ndarray],
    times: np.ndarray,
    truths: list[dict[str, np.ndarray]],
    params: dict,
    description: str,
    extras: list[dict[str, np.ndarray]] | None = None,
    partvtk_arrays: tuple[str, ...] = ("Idp", "Vel", "Rhop", "Type"),
) -> Scene:
    frames = []
    for k, (pos, vel, press) in enumerate(zip(positions, velocities, pressures, strict=True)):
        rho = _inverse_eos(constants, press)
        extra = extras[k] if extras else None
        frames.append(_make_frame(constants, idp, pos, vel, rho, times[k], k, extra))
        truths[k] = {"idp": frames[-1].idp.copy(), **truths[k]}
    return Scene(
        name=name,
        constants=constants,
        frames=frames,
        truth=truths,
        params=params,
        partvtk_arrays=partvtk_arrays,
        description=description,
    )


def _hydrostatic(constants: CaseConstants, surface: float, z: np.ndarray) -> np.ndarray:
    return constants.rho0 * abs(constants.gravity[2]) * np.maximum(surface - z, 0.0)


def scene_rotation(
    *,
    dp: float = 0.01,
    parts: int = 3,
    seed: int = 0,
    omega: float = 1.0,
    width: float = 0.3,
    fill: float = 0.2,
    jitter: float = 0.05,
    wall_layers: int = 3,
    time_out: float = 0.01,
    coefh: float = 1.0,
    coefsound: float = 20.0,
) -> Scene:
    """Build a solid-body rotation of a whole tank (fluid and moving walls).

    Velocity ``v = omega y_hat x (r - c)``, i.e. ``(vx, vz) = omega (z - zc, -(x - xc))``,
    for fluid and walls; positions follow the exact rotation by ``omega t``. The walls are
    *moving* particles (type 1) that turn with the fluid. Pressure hydrostatic at t = 0.

    Truth: ``vorticity`` = 2 omega for every fluid particle (the field is linear, so any
    consistent gradient estimate gives it, walls included, except at the free surface
    without kernel correction); ``pressure`` exact hydrostatic (of the initial height).
    """
    _common_params(dp, parts, seed)
    g_jit, g_time = _streams(seed, 2)
    tank = _tank(g_jit, width, fill, dp, jitter, wall_layers)
    nw = tank.walls0.shape[0]
    xz0 = np.vstack([tank.walls0, tank.fluid0])
    centre = tank.fluid0.mean(axis=0)
    times = part_times(parts, time_out, g_time)
    positions, velocities = [], []
    for t in times:
        d = _f32(_rotate_xz(xz0 - centre, np.full(xz0.shape[0], omega * t)) + centre) - centre
        positions.append(_xz_to_3d(d + centre))
        velocities.append(_vel3(_swirl(d, np.full(xz0.shape[0], omega))))
    constants = _case_constants(
        "CaseRotation",
        dp,
        tank,
        MOVING,
        positions,
        coefh=coefh,
        coefsound=coefsound,
        time_out=time_out,
    )
    p0 = _hydrostatic(constants, tank.surface, xz0[:, 1])
    fluid = np.arange(xz0.shape[0]) >= nw
    truths = [
        {
            "vorticity": np.where(fluid, 2.0 * omega, np.nan),
            "pressure": p0.copy(),
            "omega": np.array(omega),
            "centre": np.array([centre[0], 0.0, centre[1]]),
        }
        for _ in times
    ]
    params = dict(
        dp=dp, parts=parts, seed=seed, omega=omega, width=width, fill=fill, jitter=jitter,
        wall_layers=wall_layers, time_out=time_out, coefh=coefh, coefsound=coefsound,
    )  # fmt: skip
    return _assemble(
        "rotation",
        constants,
        np.arange(xz0.shape[0]),
        positions,
        velocities,
        [p0] * parts,
        times,
        truths,
        params,
        "solid-body rotation of a tank (moving walls) with a free surface: vorticity 2 omega",
    )


def scene_lamb_oseen(
    *,
    dp: float = 0.01,
    parts: int = 3,
    seed: int = 0,
    circulation: float = 0.02,
    core: float = 0.04,
    width: float = 0.4,
    fill: float = 0.3,
    jitter: float = 0.05,
    wall_layers: int = 3,
    time_out: float = 0.01,
    coefh: float = 1.0,
    coefsound: float = 20.0,
) -> Scene:
    """Build a Lamb-Oseen vortex at the centre of the fluid of a tank with fixed walls.

    Fluid particles move on exact circles about the centre with angular velocity
    ``v_theta(r) / r`` (steady circular flow), so every written velocity is the exact
    Eulerian field at the written position. Walls at rest. Pressure hydrostatic.

    Truth: ``vorticity`` = ``circulation / (pi core^2) exp(-r^2 / core^2)`` per fluid
    particle (:func:`lamb_oseen_vorticity`), ``pressure`` hydrostatic.
    """
    _common_params(dp, parts, seed)
    g_jit, g_time = _streams(seed, 2)
    tank = _tank(g_jit, width, fill, dp, jitter, wall_layers)
    nw = tank.walls0.shape[0]
    centre = (0.0, 0.5 * (tank.surface + 0.5 * dp))
    times = part_times(parts, time_out, g_time)
    d0 = tank.fluid0 - np.asarray(centre)
    v0 = lamb_oseen_velocity(tank.fluid0, centre, circulation, core)
    r2 = np.sum(d0 * d0, axis=1)
    # angular velocity of each particle from its (conserved) radius
    ang = np.where(r2 > 0, (v0[:, 0] * d0[:, 1] - v0[:, 1] * d0[:, 0]) / np.maximum(r2, 1e-300), 0)
    positions, velocities, truths = [], [], []
    zero_w = np.zeros((nw, 2))
    for t in times:
        fl = _f32(_rotate_xz(d0, ang * t) + np.asarray(centre))
        positions.append(_xz_to_3d(np.vstack([tank.walls0, fl])))
        velocities.append(
            _vel3(np.vstack([zero_w, lamb_oseen_velocity(fl, centre, circulation, core)]))
        )
        truths.append(
            {
                "vorticity": np.concatenate(
                    [np.full(nw, np.nan), lamb_oseen_vorticity(fl, centre, circulation, core)]
                )
            }
        )
    constants = _case_constants(
        "CaseLambOseen", dp, tank, FIXED, positions,
        coefh=coefh, coefsound=coefsound, time_out=time_out,
    )  # fmt: skip
    pressures = [_hydrostatic(constants, tank.surface, p[:, 2]) for p in positions]
    for tr, p in zip(truths, pressures, strict=True):
        tr["pressure"] = p
        tr["centre"] = np.array([centre[0], 0.0, centre[1]])
    params = dict(
        dp=dp, parts=parts, seed=seed, circulation=circulation, core=core, width=width,
        fill=fill, jitter=jitter, wall_layers=wall_layers, time_out=time_out, coefh=coefh,
        coefsound=coefsound, centre=[centre[0], centre[1]],
    )  # fmt: skip
    return _assemble(
        "lamb-oseen", constants, np.arange(nw + tank.fluid0.shape[0]), positions, velocities,
        pressures, times, truths, params,
        "Lamb-Oseen vortex in a tank with a free surface: exact vorticity per particle",
    )  # fmt: skip


def scene_taylor_green(
    *,
    dp: float = 0.01,
    parts: int = 3,
    seed: int = 0,
    u0: float = 0.05,
    cells_x: int = 2,
    cells_z: int = 1,
    nu: float = 1e-6,
    width: float = 0.4,
    fill: float = 0.2,
    jitter: float = 0.05,
    wall_layers: int = 3,
    time_out: float = 0.01,
    coefh: float = 1.0,
    coefsound: float = 20.0,
) -> Scene:
    """Build Taylor-Green cells filling the fluid of a tank with fixed walls.

    ``X, Z`` are measured from the fluid's lower-left corner (half a spacing inside the
    walls), ``kx = cells_x pi / Lx``, ``kz = cells_z pi / Lz`` with ``Lx, Lz`` the fluid's
    extent, so the normal velocity vanishes on the walls and on the free surface. The cells
    decay as ``exp(-nu (kx^2 + kz^2) t)`` (the exact Navier-Stokes solution); positions are
    the same jittered lattice in every part. Walls at rest, pressure hydrostatic.

    Truth: ``vorticity`` = ``-u0 (kz + kx^2/kz) sin(kx X) sin(kz Z) exp(...)`` per fluid
    particle (:func:`taylor_green_vorticity`), ``pressure`` hydrostatic.
    """
    _common_params(dp, parts, seed)
    g_jit, g_time = _streams(seed, 2)
    tank = _tank(g_jit, width, fill, dp, jitter, wall_layers)
    nw = tank.walls0.shape[0]
    origin = (-0.5 * width + 0.5 * dp, 0.5 * dp)
    lx, lz = width - dp, tank.surface - 0.5 * dp
    kx, kz = cells_x * math.pi / lx, cells_z * math.pi / lz
    times = part_times(parts, time_out, g_time)
    xz = np.vstack([tank.walls0, tank.fluid0])
    pos = _xz_to_3d(xz)
    positions, velocities, truths = [], [], []
    zero_w = np.zeros((nw, 2))
    for t in times:
        decay = math.exp(-nu * (kx * kx + kz * kz) * t)
        vf = taylor_green_velocity(tank.fluid0, origin, kx, kz, u0, decay)
        wf = taylor_green_vorticity(tank.fluid0, origin, kx, kz, u0, decay)
        positions.append(pos)
        velocities.append(_vel3(np.vstack([zero_w, vf])))
        truths.append(
            {
                "vorticity": np.concatenate([np.full(nw, np.nan), wf]),
                "decay": np.array(decay),
            }
        )
    constants = _case_constants(
        "CaseTaylorGreen", dp, tank, FIXED, positions,
        coefh=coefh, coefsound=coefsound, time_out=time_out,
    )  # fmt: skip
    p = _hydrostatic(constants, tank.surface, xz[:, 1])
    for tr in truths:
        tr["pressure"] = p
    params = dict(
        dp=dp, parts=parts, seed=seed, u0=u0, cells_x=cells_x, cells_z=cells_z, nu=nu,
        width=width, fill=fill, jitter=jitter, wall_layers=wall_layers, time_out=time_out,
        coefh=coefh, coefsound=coefsound, origin=list(origin), kx=kx, kz=kz,
    )  # fmt: skip
    return _assemble(
        "taylor-green", constants, np.arange(xz.shape[0]), positions, velocities,
        [p] * parts, times, truths, params,
        "Taylor-Green cells in a tank with a free surface: exact vorticity per particle",
    )  # fmt: skip


def scene_hydrostatic(
    *,
    dp: float = 0.01,
    parts: int = 2,
    seed: int = 0,
    width: float = 0.4,
    fill: float = 0.2,
    jitter: float = 0.0,
    wall_layers: int = 3,
    time_out: float = 0.01,
    coefh: float = 1.0,
    coefsound: float = 20.0,
) -> Scene:
    """Build a tank at rest with DualSPHysics's constants: hydrostatic pressure.

    The free surface is half a spacing above the top fluid layer, ``H = z_top + dp/2``;
    every particle (walls included, which DBC treats like fluid) has ``p = rho0 |g| max(H
    - z, 0)`` and the density of the inverse equation of state. The parts are identical but
    for their time.

    Truth: ``pressure`` exact; ``acceleration`` zero (eqn 1 of the paper: ``g`` balances the
    pressure gradient) wherever the SPH sum is complete, flagged by ``interior``: fluid
    particles with no wall particle within ``2 h`` and at least ``2 h`` (plus the jitter)
    below the top layer. The SPH estimate there is zero up to the discretisation error of
    the lattice: measured 1.7% of g (coefh 1, dp 0.01) on GenCase's perfect lattice, the
    default (``jitter = 0``); with 2% jitter the ``(p_i + p_j)`` form leaves up to 0.8 g,
    because ``p_i sum_j grad W_ij`` no longer cancels.
    """
    _common_params(dp, parts, seed)
    g_jit, g_time = _streams(seed, 2)
    tank = _tank(g_jit, width, fill, dp, jitter, wall_layers)
    nw, nf = tank.walls0.shape[0], tank.fluid0.shape[0]
    xz = np.vstack([tank.walls0, tank.fluid0])
    pos = _xz_to_3d(xz)
    times = part_times(parts, time_out, g_time)
    constants = _case_constants(
        "CaseHydrostatic", dp, tank, FIXED, [pos],
        coefh=coefh, coefsound=coefsound, time_out=time_out,
    )  # fmt: skip
    p = _hydrostatic(constants, tank.surface, xz[:, 1])
    two_h = 2.0 * constants.h
    from scipy.spatial import cKDTree

    wall_dist, _ = cKDTree(_f32(tank.walls0)).query(_f32(tank.fluid0))
    inner = (wall_dist > two_h) & (tank.fluid0[:, 1] + two_h + jitter * dp <= tank.z_top)
    interior = np.concatenate([np.zeros(nw, dtype=bool), inner])
    truth = {
        "pressure": p,
        "acceleration": np.where(interior[:, None], 0.0, np.nan) * np.ones((1, 3)),
        "interior": interior,
        "surface": np.array(tank.surface),
    }
    params = dict(
        dp=dp, parts=parts, seed=seed, width=width, fill=fill, jitter=jitter,
        wall_layers=wall_layers, time_out=time_out, coefh=coefh, coefsound=coefsound,
        surface=tank.surface,
    )  # fmt: skip
    del nf
    return _assemble(
        "hydrostatic", constants, np.arange(xz.shape[0]), [pos] * parts,
        [np.zeros_like(pos)] * parts, [p] * parts, times, [dict(truth) for _ in times],
        params, "tank at rest: exact hydrostatic pressure, zero eqn-1 acceleration inside",
    )  # fmt: skip


def scene_pressure_step(
    *,
    dp: float = 0.01,
    parts: int = 1,
    seed: int = 0,
    p_low: float = 1000.0,
    p_high: float = 3000.0,
    angle: float = 30.0,
    point: tuple[float, float] | None = None,
    width: float = 0.4,
    fill: float = 0.2,
    jitter: float = 0.05,
    wall_layers: int = 3,
    time_out: float = 0.01,
    coefh: float = 1.0,
    coefsound: float = 20.0,
) -> Scene:
    """Build a pressure step across a straight line through a tank at rest.

    The line passes through ``point`` (default the fluid's centre) with its normal at
    ``angle`` degrees from the x axis (so it is not aligned with the lattice). Particles on
    the positive side (``n . (x - point) > 0``), walls included, have ``p_high``, the others
    ``p_low``; density from the inverse equation of state, velocity zero. Equal masses make
    the sequence ``s_ij = m (p_i + p_j) / (rho_i rho_j)`` of every fluid particle two-valued:
    it jumps exactly where the side of the sorted neighbours changes.

    Truth (per fluid particle; -1 for walls): ``side`` (0 low, 1 high), ``seq_len`` (number
    of neighbours within 2h), ``break_first`` (the 1-based index b of the first jump, between
    neighbours b and b + 1; 0 when all neighbours are on one side), ``break_count`` (number
    of jumps), for neighbours sorted by (distance, Idp) of the written positions.
    """
    _common_params(dp, parts, seed)
    g_jit, g_time = _streams(seed, 2)
    tank = _tank(g_jit, width, fill, dp, jitter, wall_layers)
    nw = tank.walls0.shape[0]
    xz = np.vstack([tank.walls0, tank.fluid0])
    pos = _xz_to_3d(xz)
    times = part_times(parts, time_out, g_time)
    constants = _case_constants(
        "CasePressureStep", dp, tank, FIXED, [pos],
        coefh=coefh, coefsound=coefsound, time_out=time_out,
    )  # fmt: skip
    if point is None:
        point = (0.0, 0.5 * (tank.surface + 0.5 * dp))
    a = math.radians(angle)
    normal = np.array([math.cos(a), math.sin(a)])
    pos32 = _f32(pos)
    side = ((pos32[:, [0, 2]] - np.asarray(point)) @ normal > 0).astype(np.int8)
    p = np.where(side == 1, p_high, p_low).astype(np.float64)
    idp = np.arange(xz.shape[0])
    fluid_idx = np.arange(nw, xz.shape[0])
    seq_len, first, count = sequence_breaks(pos32, idp, side, 2.0 * constants.h, fluid_idx)
    pad = np.full(nw, -1, dtype=np.int64)
    truth = {
        "side": side,
        "pressure": p,
        "seq_len": np.concatenate([pad, seq_len]),
        "break_first": np.concatenate([pad, first]),
        "break_count": np.concatenate([pad, count]),
        "line_point": np.array([point[0], 0.0, point[1]]),
        "line_normal": np.array([normal[0], 0.0, normal[1]]),
    }
    params = dict(
        dp=dp, parts=parts, seed=seed, p_low=p_low, p_high=p_high, angle=angle,
        point=[point[0], point[1]], width=width, fill=fill, jitter=jitter,
        wall_layers=wall_layers, time_out=time_out, coefh=coefh, coefsound=coefsound,
    )  # fmt: skip
    return _assemble(
        "pressure-step", constants, idp, [pos] * parts, [np.zeros_like(pos)] * parts,
        [p] * parts, times, [dict(truth) for _ in times], params,
        "pressure step across a line: exact neighbour index of each sequence's jump",
    )  # fmt: skip


def _random_vortices(
    rng: np.random.Generator,
    n: int,
    xlim: tuple[float, float],
    zlim: tuple[float, float],
    core: tuple[float, float],
    strength: tuple[float, float],
) -> list[tuple[tuple[float, float], float, float]]:
    """``n`` vortices (centre, signed strength, core) drawn uniformly in the given ranges."""
    cx = rng.uniform(*xlim, size=n)
    cz = rng.uniform(*zlim, size=n)
    a = rng.uniform(*core, size=n)
    s = rng.uniform(*strength, size=n) * rng.choice([-1.0, 1.0], size=n)
    return [((float(cx[k]), float(cz[k])), float(s[k]), float(a[k])) for k in range(n)]


def scene_coherent_noise(
    *,
    dp: float = 0.01,
    parts: int = 2,
    seed: int = 0,
    vortices: int = 3,
    noise_sigma: float = 0.5,
    width: float = 0.6,
    fill: float = 0.3,
    jitter: float = 0.05,
    wall_layers: int = 3,
    time_out: float = 0.01,
    coefh: float = 1.0,
    coefsound: float = 20.0,
) -> Scene:
    """Build coherent Lamb-Oseen vortices plus Gaussian white noise in the vorticity.

    ``vortices`` Lamb-Oseen vortices (circulation 0.005 to 0.02 m^2/s of random sign, core
    0.03 to 0.05 m, centres at least 1.5 cores inside the fluid) give the velocity (exact,
    Eulerian, on the same jittered lattice in every part) and the coherent vorticity. The
    file's ``Vor`` array (PartVTK's name; y component) is the coherent vorticity plus white
    noise of standard deviation ``noise_sigma`` [1/s], drawn afresh for every part. A stage
    that computes vorticity from the velocity sees only the coherent part; one that takes
    ``Vor`` from the file sees both.

    Truth: ``vorticity_coherent`` (exact), ``noise`` (the sample added), ``noise_sigma``,
    ``vortices`` (rows: x, z, circulation, core), ``pressure`` hydrostatic.
    """
    _common_params(dp, parts, seed)
    g_jit, g_time, g_vort, g_noise = _streams(seed, 4)
    tank = _tank(g_jit, width, fill, dp, jitter, wall_layers)
    nw, nf = tank.walls0.shape[0], tank.fluid0.shape[0]
    xz = np.vstack([tank.walls0, tank.fluid0])
    pos = _xz_to_3d(xz)
    margin = 1.5 * 0.05
    vort = _random_vortices(
        g_vort, vortices, (-0.5 * width + margin, 0.5 * width - margin),
        (margin, tank.surface - margin), (0.03, 0.05), (0.005, 0.02),
    )  # fmt: skip
    vf = np.zeros((nf, 2))
    wf = np.zeros(nf)
    for centre, circ, core in vort:
        vf += lamb_oseen_velocity(tank.fluid0, centre, circ, core)
        wf += lamb_oseen_vorticity(tank.fluid0, centre, circ, core)
    vel = _vel3(np.vstack([np.zeros((nw, 2)), vf]))
    times = part_times(parts, time_out, g_time)
    constants = _case_constants(
        "CaseCoherentNoise", dp, tank, FIXED, [pos],
        coefh=coefh, coefsound=coefsound, time_out=time_out,
    )  # fmt: skip
    p = _hydrostatic(constants, tank.surface, xz[:, 1])
    coherent = np.concatenate([np.full(nw, np.nan), wf])
    truths, extras = [], []
    for _ in times:
        noise = np.concatenate([np.full(nw, np.nan), g_noise.normal(0.0, noise_sigma, size=nf)])
        vor = np.nan_to_num(coherent + noise, nan=0.0)
        extras.append({"Vor": _vor3(vor)})
        truths.append(
            {
                "vorticity_coherent": coherent,
                "noise": noise,
                "noise_sigma": np.array(noise_sigma),
                "vortices": np.array([[c[0], c[1], s, a] for c, s, a in vort]),
                "pressure": p,
            }
        )
    params = dict(
        dp=dp, parts=parts, seed=seed, vortices=vortices, noise_sigma=noise_sigma,
        width=width, fill=fill, jitter=jitter, wall_layers=wall_layers, time_out=time_out,
        coefh=coefh, coefsound=coefsound,
    )  # fmt: skip
    return _assemble(
        "coherent-noise", constants, np.arange(xz.shape[0]), [pos] * parts, [vel] * parts,
        [p] * parts, times, truths, params,
        "coherent vortices plus white noise in Vor: coherent part and noise level known",
        extras=extras, partvtk_arrays=("Idp", "Vel", "Rhop", "Type", "Vor"),
    )  # fmt: skip


def scene_sloshing(
    *,
    dp: float = 0.001,
    parts: int = 10,
    seed: int = 0,
    amplitude: float = 0.005,
    vortices: int = 3,
    press_noise: float = 0.01,
    jitter: float = 0.05,
    time_out: float = 0.01,
) -> Scene:
    """Build the paper's sloshing tank, shaped but not simulated: a full-scale benchmark.

    Geometry and constants of DualSPHysics's ``CaseSloshingMotion_Def.xml``: tank 0.9 x 0.508
    m of one layer of wall particles (GenCase ``boxfill all``, *moving* type, at rest here),
    fill 0.093 m, coefh 0.91924 (h = 1.3 dp), coefsound 30, Visco 0.05, ViscoBoundFactor 0,
    TimeOut 0.01 s, domain (-0.5, -0.05) to (0.5, 0.56). At dp 0.001 that is 82,708 fluid and
    2,816 wall particles (the paper's 82,708); at dp 0.004, 5,152 and 704.

    Fluid velocity (Eulerian at the written positions): the first standing-wave mode of
    linear theory (``k = pi / 0.9``, ``omega^2 = g k tanh(k d)``, surface amplitude
    ``amplitude``), which is irrotational, plus ``vortices`` shielded Gaussian vortices
    (angular velocity 5 to 15 rad/s of random sign, core 0.006 to 0.01 m). Positions: the
    jittered lattice displaced by the wave's linear Lagrangian displacement, then turned
    about each vortex centre by its angular velocity times t, so parts move consistently with
    the velocity. Pressure: hydrostatic under the displaced surface plus white noise of
    ``press_noise`` times ``rho0 |g| fill`` (SPH-like noise), drawn afresh every part;
    density from the inverse equation of state.

    Truth (float32, to keep the committed sample small; it is a benchmark, not a physics
    test): ``vorticity`` (the vortices' exact vorticity; the wave adds none),
    ``pressure_smooth`` (without noise), ``pressure_noise_sigma`` [Pa], ``vortices`` (rows:
    x, z, angular velocity, core).
    """
    _common_params(dp, parts, seed)
    g_jit, g_time, g_vort, g_noise = _streams(seed, 4)
    width, fill, height = 0.9, 0.093, 0.508
    tank = _tank(g_jit, width, fill, dp, jitter, 1, height=height, lid=True)
    nw, nf = tank.walls0.shape[0], tank.fluid0.shape[0]
    g = 9.81
    depth = tank.surface - 0.5 * dp
    k = math.pi / width
    w = math.sqrt(g * k * math.tanh(k * depth))
    x0 = tank.fluid0[:, 0] + 0.5 * width  # X from the left wall
    z0 = tank.fluid0[:, 1] - 0.5 * dp  # Z from the floor
    sh = math.sinh(k * depth)
    xi = np.column_stack(
        [-amplitude * np.sin(k * x0) * np.cosh(k * z0) / sh,
         amplitude * np.cos(k * x0) * np.sinh(k * z0) / sh]
    )  # fmt: skip
    margin = 0.025
    vort = _random_vortices(
        g_vort, vortices, (-0.5 * width + 0.05, 0.5 * width - 0.05),
        (margin + 0.01, depth - margin), (0.006, 0.01), (5.0, 15.0),
    )  # fmt: skip
    times = part_times(parts, time_out, g_time)
    scale = 1000.0 * g * fill
    positions, velocities, pressures, truths = [], [], [], []
    for t in times:
        fl = tank.fluid0 + xi * math.sin(w * t)
        for centre, om, core in vort:
            d = fl - np.asarray(centre)
            ang = om * np.exp(-np.sum(d * d, axis=1) / (core * core)) * t
            fl = _rotate_xz(d, ang) + np.asarray(centre)
        fl = _f32(fl)
        X = fl[:, 0] + 0.5 * width
        Z = fl[:, 1] - 0.5 * dp
        c = math.cos(w * t)
        vf = np.column_stack(
            [-amplitude * w * np.sin(k * X) * np.cosh(k * Z) / sh * c,
             amplitude * w * np.cos(k * X) * np.sinh(k * Z) / sh * c]
        )  # fmt: skip
        wf = np.zeros(nf)
        for centre, om, core in vort:
            vf += gaussian_vortex_velocity(fl, centre, om, core)
            wf += gaussian_vortex_vorticity(fl, centre, om, core)
        eta = amplitude * np.cos(k * X) * math.sin(w * t)
        xz = np.vstack([tank.walls0, fl])
        surf = np.concatenate([np.full(nw, tank.surface), tank.surface + eta])
        smooth = 1000.0 * g * np.maximum(surf - xz[:, 1], 0.0)
        noise = g_noise.normal(0.0, press_noise * scale, size=nw + nf)
        positions.append(_xz_to_3d(xz))
        velocities.append(_vel3(np.vstack([np.zeros((nw, 2)), vf])))
        pressures.append(smooth + noise)
        truths.append(
            {
                "vorticity": np.concatenate([np.full(nw, np.nan), wf]).astype(np.float32),
                "pressure_smooth": smooth.astype(np.float32),
                "pressure_noise_sigma": np.array(press_noise * scale),
                "vortices": np.array([[c_[0], c_[1], s, a] for c_, s, a in vort]),
            }
        )
    constants = _case_constants(
        "CaseSloshing", dp, tank, MOVING, positions,
        coefh=0.91924, coefsound=30.0, visco=0.05, visco_bound_factor=0.0,
        time_out=time_out, domain=((-0.5, 0.0, -0.05), (0.5, 0.0, 0.56)),
    )  # fmt: skip
    params = dict(
        dp=dp, parts=parts, seed=seed, amplitude=amplitude, vortices=vortices,
        press_noise=press_noise, jitter=jitter, time_out=time_out, wave_omega=w, wave_k=k,
    )  # fmt: skip
    return _assemble(
        "sloshing", constants, np.arange(nw + nf), positions, velocities, pressures, times,
        truths, params,
        "sloshing-tank-shaped benchmark: standing wave, vortices, SPH-like pressure noise",
    )  # fmt: skip


#: Every scene by its command-line name. Each takes keyword arguments ``dp``, ``parts`` and
#: ``seed`` (and its own, documented in its docstring and ``docs/scenes.md``).
SCENES: dict[str, Callable[..., Scene]] = {
    "rotation": scene_rotation,
    "lamb-oseen": scene_lamb_oseen,
    "taylor-green": scene_taylor_green,
    "hydrostatic": scene_hydrostatic,
    "pressure-step": scene_pressure_step,
    "coherent-noise": scene_coherent_noise,
    "sloshing": scene_sloshing,
}
