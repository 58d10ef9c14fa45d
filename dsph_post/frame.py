"""The frame model: one DualSPHysics part as arrays, and the case constants.

Every reader returns a :class:`RawPart` (the arrays as found in the file, under canonical
names); :func:`build_frame` turns it into a validated :class:`Frame` sorted by Idp, with
pressure from the equation of state and mass from the constants where the file has none
(``../shared/METHOD.md`` section 0). All validation of particle data lives here, so every
format gets the same checks and the same messages.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import InputError

log = logging.getLogger(__name__)

#: DualSPHysics type codes (PartVTK's ``Type`` array).
FIXED, MOVING, FLOATING, FLUID = 0, 1, 2, 3
TYPE_NAMES = {FIXED: "fixed", MOVING: "moving", FLOATING: "floating", FLUID: "fluid"}

#: Kernel codes of the case XML's ``Kernel`` parameter.
KERNEL_CUBIC, KERNEL_WENDLAND = 1, 2
KERNEL_NAMES = {KERNEL_CUBIC: "cubic", KERNEL_WENDLAND: "wendland"}

#: Canonical array names a reader may put in :attr:`RawPart.arrays`. Anything else is kept
#: under the file's own name (``Vor``, ``Ace``, ``Vol``, ...) and lands in :attr:`Frame.extra`.
CANONICAL = ("idp", "pos", "vel", "rho", "press", "mass", "type", "mk")

#: The largest Idp DualSPHysics can write (unsigned 32-bit).
IDP_MAX = 2**32 - 1

#: Relative disagreement between a file's pressure and the equation of state that is warned of.
EOS_TOLERANCE = 1e-3

#: The farthest coordinate a part may hold, in smoothing lengths: ``2**32 h``. Beyond it a
#: float64 coordinate is rounded by more than ``h / 2**20`` (a millionth of h), so
#: distances near the support ``2 h`` are decided by round-off, and the cell grid of the
#: neighbour search, whose cell indices are whole numbers of cells of side ``2 h``, stops
#: being exact long before its 64-bit indices overflow (at ``2**63`` cells, 1.6e17 m for
#: ``h = 0.0085`` m: a coordinate of 1e18 m crashed the compiled search). A bit flip in a
#: float32 exponent gives such values; no DualSPHysics case is that large.
FAR_IN_H = 2.0**32

#: Densities outside ``[rho0 / RHO_FACTOR, RHO_FACTOR rho0]`` are named in a note: no
#: single-phase run holds them (DualSPHysics drops fluid particles outside its RhopOut
#: limits, by default 700-1300 kg/m^3 for water), and 1e-30 kg/m^3 makes volumes of 1e27.
RHO_FACTOR = 10.0

#: The smallest pressure scale the equation-of-state check divides by, as a fraction of
#: ``B``: a part at rest (rho = rho0, p = 0 everywhere) is compared in Pa against
#: ``EOS_TOLERANCE * EOS_SCALE_FLOOR * B`` instead of relative to a pressure of ~0.
EOS_SCALE_FLOOR = 1e-3


def local_origin(pos: np.ndarray) -> np.ndarray:
    """The local origin of a set of positions: the per-axis minimum (the bounding-box corner).

    Every computation that uses positions other than through differences (cell grids, kd
    tree centroids, period images, the median split) works on ``pos - local_origin(pos)``
    in float64: a rigid translation that is exact in float64 (float32 values shifted in
    float64, a float64 ``Posd``) then leaves those relative positions, and every output,
    unchanged bit for bit (docs/performance.md, "Round-off at the support radius").
    Zeros for an empty array.
    """
    pos = np.asarray(pos, dtype=np.float64)
    if pos.shape[0] == 0:
        return np.zeros(pos.shape[1:])
    return pos.min(axis=0)


def relative_positions(pos: np.ndarray) -> np.ndarray:
    """``pos - local_origin(pos)`` in float64 (see :func:`local_origin`)."""
    pos = np.asarray(pos, dtype=np.float64)
    return pos - local_origin(pos)


@dataclass(frozen=True)
class MkBlock:
    """One block of particles sharing an ``mk`` value (``<particles>`` of the case XML)."""

    mk: int
    ptype: int
    begin: int
    count: int
    mkbound: int | None = None
    mkfluid: int | None = None
    masspart: float | None = None

    @property
    def end(self) -> int:
        """One past the last Idp of the block."""
        return self.begin + self.count


@dataclass
class CaseConstants:
    """Constants of a DualSPHysics case, from the case XML, ``Part_Head.ibi4`` or a bi4 part.

    Attributes
    ----------
    h, dp : float
        Smoothing length and initial particle spacing [m]. The kernel support is ``2 h``.
    b, gamma, rho0 : float
        Equation of state ``p = b ((rho / rho0) ** gamma - 1)``.
    massfluid, massbound : float
        Particle masses of fluid and boundary particles [kg].
    gravity : tuple of float
        Gravitational acceleration [m/s^2].
    visco, visco_bound_factor : float
        Artificial viscosity alpha and its factor for fluid-boundary pairs.
    kernel : int
        1 cubic spline, 2 Wendland.
    data2d, data2d_posy : bool, float
        2D runs live in the x-z plane at y = ``data2d_posy``.
    periodic : tuple of tuple of float
        The period vectors of a periodic domain (``PeriXinc`` ...); empty when not periodic.
    casenfixed, casenmoving, casenfloat, casenfluid : int
        Particle counts by type; Idp ranges follow in that order.
    assumed : tuple of str
        The constants the source does not hold and that keep DualSPHysics's defaults
        (``"kernel"``, ``"visco"``, ``"visco_bound_factor"``, ``"visco_treatment"``,
        ``"gravity"``, ``"masspart"`` of floating particles); empty for a case XML.
    """

    case_name: str
    h: float
    dp: float
    b: float
    gamma: float
    rho0: float
    massfluid: float
    massbound: float
    gravity: tuple[float, float, float] = (0.0, 0.0, -9.81)
    visco: float = 0.01
    visco_bound_factor: float = 1.0
    visco_treatment: int = 1
    kernel: int = KERNEL_WENDLAND
    data2d: bool = False
    data2d_posy: float = 0.0
    periodic: tuple[tuple[float, float, float], ...] = ()
    casenfixed: int = 0
    casenmoving: int = 0
    casenfloat: int = 0
    casenfluid: int = 0
    mk_blocks: tuple[MkBlock, ...] = ()
    time_out: float | None = None
    domain_min: tuple[float, float, float] | None = None
    domain_max: tuple[float, float, float] | None = None
    source: Path | None = None
    assumed: tuple[str, ...] = ()

    def validated(self) -> CaseConstants:
        """Check every constant a stage uses; returns self.

        Raises
        ------
        InputError
            Naming :attr:`source`: a non-finite value, h, dp, B, gamma, rho0 or a mass that
            is not positive, a negative viscosity or TimeOut, an unknown kernel, a negative
            particle count.
        """
        positive = {
            "h": self.h,
            "dp": self.dp,
            "b": self.b,
            "gamma": self.gamma,
            "rhop0": self.rho0,
            "massfluid": self.massfluid,
            "massbound": self.massbound,
        }
        non_negative = {"Visco": self.visco, "ViscoBoundFactor": self.visco_bound_factor}
        if self.time_out is not None:
            non_negative["TimeOut"] = self.time_out
        for name, value in {**positive, **non_negative, "gravity": sum(self.gravity)}.items():
            if not math.isfinite(value):
                raise InputError(self.source, f"case constant {name} is not a finite number")
        for name, value in positive.items():
            if value <= 0:
                raise InputError(self.source, f"case constant {name} = {value:g} must be positive")
        for name, value in non_negative.items():
            if value < 0:
                raise InputError(self.source, f"case constant {name} = {value:g} is negative")
        if self.kernel not in KERNEL_NAMES:
            raise InputError(
                self.source, f"unknown kernel {self.kernel} (1 cubic spline, 2 Wendland)"
            )
        counts = (self.casenfixed, self.casenmoving, self.casenfloat, self.casenfluid)
        if min(counts) < 0:
            raise InputError(self.source, f"negative particle counts {counts}")
        return self

    @property
    def cs0(self) -> float:
        """Speed of sound at rest, ``sqrt(gamma b / rho0)``."""
        return math.sqrt(self.gamma * self.b / self.rho0)

    @property
    def dim(self) -> int:
        """2 for ``data2d`` runs, else 3."""
        return 2 if self.data2d else 3

    @property
    def casenbound(self) -> int:
        """Number of boundary particles (fixed + moving + floating)."""
        return self.casenfixed + self.casenmoving + self.casenfloat

    @property
    def casenp(self) -> int:
        """Total number of particles in the case."""
        return self.casenbound + self.casenfluid

    @property
    def kernel_name(self) -> str:
        """``cubic`` or ``wendland``."""
        return KERNEL_NAMES.get(self.kernel, f"unknown({self.kernel})")

    def eos_pressure(self, rho: np.ndarray) -> np.ndarray:
        """Pressure from the Tait equation of state, ``b ((rho/rho0)^gamma - 1)``."""
        rho = np.asarray(rho, dtype=np.float64)
        return self.b * (np.power(rho / self.rho0, self.gamma) - 1.0)

    def type_from_idp(self, idp: np.ndarray) -> np.ndarray:
        """Type codes from the Idp ranges: fixed, moving, floating, then fluid."""
        edges = np.cumsum([self.casenfixed, self.casenmoving, self.casenfloat])
        return np.searchsorted(edges, np.asarray(idp), side="right").astype(np.uint8)

    def mk_from_idp(self, idp: np.ndarray) -> np.ndarray | None:
        """``mk`` of each particle from the mk blocks, or None when the case has none."""
        if not self.mk_blocks:
            return None
        blocks = sorted(self.mk_blocks, key=lambda b: b.begin)
        begins = np.array([b.begin for b in blocks], dtype=np.int64)
        mks = np.array([b.mk for b in blocks], dtype=np.int32)
        where = np.searchsorted(begins, np.asarray(idp, dtype=np.int64), side="right") - 1
        return mks[np.clip(where, 0, len(blocks) - 1)]

    def mass_from_type(self, ptype: np.ndarray, idp: np.ndarray) -> np.ndarray:
        """Particle masses: massfluid / massbound by type, floating from their ``masspart``."""
        mass = np.where(np.asarray(ptype) == FLUID, self.massfluid, self.massbound)
        for block in self.mk_blocks:
            if block.ptype == FLOATING and block.masspart is not None:
                inside = (idp >= block.begin) & (idp < block.end)
                mass = np.where(inside, block.masspart, mass)
        return mass.astype(np.float64)


@dataclass
class RawPart:
    """What a reader found in one file, before validation.

    ``arrays`` uses the canonical names of :data:`CANONICAL` (vectors as ``(N, 3)``); any
    other array keeps the file's name. ``time`` and ``part`` are None when the file does not
    say (the run directory may).
    """

    path: Path
    arrays: dict[str, np.ndarray]
    time: float | None = None
    part: int | None = None
    fmt: str = ""
    meta: dict = field(default_factory=dict)


@dataclass(eq=False)
class Frame:
    """One part of a run: validated arrays sorted by Idp.

    Positions, velocities, density, pressure and mass are float64 (the files hold float32
    or float64; the conversion is exact). ``extra`` holds every other array the file had,
    sorted the same way. ``press_source`` / ``mass_source`` say where those came from
    (``file``, ``eos``, ``constants``).
    """

    idp: np.ndarray
    pos: np.ndarray
    vel: np.ndarray
    rho: np.ndarray
    press: np.ndarray
    mass: np.ndarray
    ptype: np.ndarray
    mk: np.ndarray | None
    time: float
    part: int | None
    source: Path
    fmt: str = ""
    extra: dict[str, np.ndarray] = field(default_factory=dict)
    press_source: str = "file"
    mass_source: str = "file"
    notes: list[str] = field(default_factory=list)

    @property
    def n(self) -> int:
        """Number of particles."""
        return int(self.idp.shape[0])

    @property
    def fluid(self) -> np.ndarray:
        """Boolean mask of the fluid particles."""
        return self.ptype == FLUID

    @property
    def has_boundary(self) -> bool:
        """True when boundary particles are present (bi4, PartAll), so walls are neighbours."""
        return bool(np.any(self.ptype != FLUID))

    def counts_by_type(self) -> dict[str, int]:
        """Particle counts per type name."""
        return {
            name: int(np.count_nonzero(self.ptype == code)) for code, name in TYPE_NAMES.items()
        }

    def arrays(self) -> dict[str, np.ndarray]:
        """Every per-particle array under its output name (inputs first, then extras)."""
        out = {
            "Idp": self.idp,
            "Vel": self.vel,
            "Rhop": self.rho,
            "Press": self.press,
            "Mass": self.mass,
            "Type": self.ptype,
        }
        if self.mk is not None:
            out["Mk"] = self.mk
        for name, arr in self.extra.items():
            out.setdefault(name, arr)
        return out


def _as_vector(path: Path, name: str, arr: np.ndarray, n: int) -> np.ndarray:
    arr = np.asarray(arr)
    if arr.ndim != 2 or arr.shape != (n, 3):
        raise InputError(path, f"array '{name}' has shape {arr.shape}, expected ({n}, 3)")
    return _to_float64(arr)


def _to_float64(arr: np.ndarray) -> np.ndarray:
    """Cast to float64 without a RuntimeWarning for signalling NaNs (checked by the caller)."""
    with np.errstate(invalid="ignore"):
        return arr.astype(np.float64, copy=False)


def _as_scalar(path: Path, name: str, arr: np.ndarray, n: int) -> np.ndarray:
    arr = np.asarray(arr)
    if arr.shape != (n,):
        raise InputError(path, f"array '{name}' has {arr.size} values, expected {n}")
    return arr


def _check_finite(path: Path, name: str, arr: np.ndarray) -> None:
    if arr.dtype.kind == "f":
        bad = ~np.isfinite(arr)
        if bad.any():
            rows = np.unique(np.nonzero(bad)[0]) if arr.ndim > 1 else np.nonzero(bad)[0]
            raise InputError(
                path,
                f"array '{name}' has {rows.size} particle(s) with NaN or infinite values "
                f"(first at row {int(rows[0])})",
            )


def _check_extent(path: Path, idp: np.ndarray, pos: np.ndarray, h: float) -> None:
    """Refuse a part with a coordinate farther than ``FAR_IN_H * h`` from the origin."""
    if not (math.isfinite(h) and h > 0):
        return  # the constants' own check names h
    limit = FAR_IN_H * h
    far = np.abs(pos) > limit
    if not far.any():
        return
    rows = np.flatnonzero(far.any(axis=1))
    row = int(rows[np.argmax(np.abs(pos[rows]).max(axis=1))])
    axis = int(np.argmax(np.abs(pos[row])))
    raise InputError(
        path,
        f"{rows.size} particle(s) beyond {limit:.3g} m of the origin (2^32 h, h = {h:g} m), "
        f"the farthest Idp {int(idp[row])} at {'xyz'[axis]} = {pos[row, axis]:.6g} m: "
        "positions that far cannot resolve h, and the neighbour search cannot represent "
        "the part (a corrupted value, such as a flipped exponent bit?)",
    )


def _implausible(
    idp: np.ndarray, pos: np.ndarray, rho: np.ndarray, constants: CaseConstants
) -> list[str]:
    """Named warnings for values no run of ``constants`` can hold (METHOD.md section 0).

    A density far from rho0 (:data:`RHO_FACTOR`), Idp at or beyond the case's particle
    count (possible only with inlets, which create particles) and a 2D part whose y is not
    constant. (Positions are not checked against the
    case XML's limits: those are GenCase's initial particle box, which a flow may leave.)
    """
    notes = []
    rho0 = constants.rho0
    odd = (rho < rho0 / RHO_FACTOR) | (rho > RHO_FACTOR * rho0)
    if rho0 > 0 and odd.any():
        first = int(np.argmax(odd))
        notes.append(
            f"{int(np.count_nonzero(odd))} particle(s) with a density outside "
            f"[{rho0 / RHO_FACTOR:g}, {rho0 * RHO_FACTOR:g}] kg/m^3 (rho0 = {rho0:g}; first Idp "
            f"{int(idp[first])}, Rhop {rho[first]:.3g}): a corrupted value, or constants of "
            "another case?"
        )
    if constants.casenp and int(idp[-1]) >= constants.casenp:
        k = int(np.count_nonzero(idp >= constants.casenp))
        notes.append(
            f"{k} particle(s) with Idp >= the case's particle count {constants.casenp} "
            f"(first {int(idp[np.argmax(idp >= constants.casenp)])}): an inlet, or constants "
            f"of another case?"
        )
    if constants.data2d:
        y = pos[:, 1]
        if float(np.ptp(y)) > 1e-6 * max(float(np.max(np.abs(y))), 1.0):
            notes.append(
                f"the case is 2D (x-z plane) but y varies from {y.min():.6g} to {y.max():.6g} m: "
                f"y is ignored (neighbours, movement), are these constants this run's?"
            )
    return notes


def _eos_disagreement(press: np.ndarray, eos: np.ndarray, b: float) -> str | None:
    """The note when a file's pressure disagrees with the equation of state, else None.

    Relative to ``max |p_eos|`` when that is at least ``EOS_SCALE_FLOOR * B``; below (a part
    at rest, ``rho = rho0``: the reference is ~0 and a relative number is meaningless) the
    difference is compared and reported in Pa against ``EOS_TOLERANCE * EOS_SCALE_FLOOR * B``.
    """
    with np.errstate(over="ignore", invalid="ignore"):
        diff = float(np.max(np.abs(press - eos)))
        ref = float(np.max(np.abs(eos)))
    floor = EOS_SCALE_FLOOR * abs(float(b))
    if ref >= floor and ref > 0:
        if diff > EOS_TOLERANCE * ref:
            return (
                f"pressure in the file differs from the equation of state by up to "
                f"{diff / ref:.2e} (relative to max |p| = {ref:.3g} Pa); the file's pressure "
                f"is used"
            )
        return None
    if diff > EOS_TOLERANCE * floor:
        return (
            f"pressure in the file differs from the equation of state by up to {diff:.3g} Pa "
            f"where the equation of state gives at most {ref:.3g} Pa (B = {float(b):.3g} Pa); "
            f"the file's pressure is used"
        )
    return None


def build_frame(raw: RawPart, constants: CaseConstants | None = None) -> Frame:
    """Validate a reader's arrays and build a :class:`Frame` sorted by Idp.

    Parameters
    ----------
    raw : RawPart
        What the reader found.
    constants : CaseConstants, optional
        Needed when the file lacks pressure, mass or type (bi4, default PartVTK output).

    Raises
    ------
    InputError
        Naming the file: missing Idp, position or density, an empty part, mismatched array
        lengths, NaN or infinite values, zero or negative density, duplicate Idp, a
        coordinate beyond :data:`FAR_IN_H` smoothing lengths (with ``constants``), or a
        missing value that the constants would have to supply when none are given.
    """
    path = raw.path
    arrays = dict(raw.arrays)
    for need in ("idp", "pos", "rho"):
        if need not in arrays:
            label = {"idp": "Idp", "pos": "positions", "rho": "density (Rhop)"}[need]
            raise InputError(path, f"no {label} array in the file")
    idp = np.asarray(arrays.pop("idp"))
    if idp.ndim != 1:
        raise InputError(path, f"array 'Idp' has shape {idp.shape}, expected one value a particle")
    n = idp.shape[0]
    if n == 0:
        raise InputError(path, "the part holds no particles")
    if idp.dtype.kind not in "iu":
        raise InputError(path, f"array 'Idp' has non-integer type {idp.dtype}")
    if idp.dtype.kind == "i" and np.any(idp < 0):
        raise InputError(path, "array 'Idp' has negative values")
    if idp.size and int(idp.max()) > IDP_MAX:
        # DualSPHysics stores Idp as unsigned 32-bit: a larger one is not a particle id.
        raise InputError(
            path, f"array 'Idp' has a value {int(idp.max())} beyond 2^32 - 1 (DualSPHysics' range)"
        )
    idp = idp.astype(np.uint32)

    pos = _as_vector(path, "Pos", arrays.pop("pos"), n)
    rho = _to_float64(_as_scalar(path, "Rhop", arrays.pop("rho"), n))
    vel_raw = arrays.pop("vel", None)
    if vel_raw is None:
        raise InputError(path, "no velocity (Vel) array in the file")
    vel = _as_vector(path, "Vel", vel_raw, n)
    for name, arr in (("Pos", pos), ("Vel", vel), ("Rhop", rho)):
        _check_finite(path, name, arr)
    if np.any(rho <= 0):
        bad = np.nonzero(rho <= 0)[0]
        raise InputError(
            path,
            f"{bad.size} particle(s) with zero or negative density (first Idp {int(idp[bad[0]])})",
        )

    order = np.argsort(idp, kind="stable")
    idp = idp[order]
    if n > 1 and np.any(idp[1:] == idp[:-1]):
        dup = idp[1:][idp[1:] == idp[:-1]]
        raise InputError(path, f"{dup.size} duplicate Idp value(s) (first {int(dup[0])})")
    pos, vel, rho = pos[order], vel[order], rho[order]
    if constants is not None:
        _check_extent(path, idp, pos, constants.h)
    notes: list[str] = []

    ptype_raw = arrays.pop("type", None)
    if ptype_raw is not None:
        ptype_any = _as_scalar(path, "Type", ptype_raw, n)[order]
        # Check before the cast: a code 259 must not wrap to 3 (fluid).
        bad_type = ~np.isin(ptype_any, list(TYPE_NAMES))
        if np.any(bad_type):
            codes = np.unique(ptype_any[bad_type])[:5]
            raise InputError(path, f"array 'Type' has codes outside 0..3: {codes.tolist()}")
        ptype = ptype_any.astype(np.uint8)
        if constants is not None and constants.casenp:
            differ = int(np.count_nonzero(constants.type_from_idp(idp) != ptype))
            if differ:
                notes.append(
                    f"Type of {differ} particle(s) disagrees with the Idp ranges of the case "
                    f"{constants.case_name!r}: are these constants this run's?"
                )
    elif constants is not None:
        ptype = constants.type_from_idp(idp)
    else:
        raise InputError(path, "no Type array and no case constants to take types from Idp")

    mk_raw = arrays.pop("mk", None)
    if mk_raw is not None:
        mk_any = _as_scalar(path, "Mk", mk_raw, n)[order]
        if mk_any.dtype.kind not in "iu":
            raise InputError(path, f"array 'Mk' has non-integer type {mk_any.dtype}")
        info = np.iinfo(np.int32)
        if mk_any.size and (int(mk_any.min()) < info.min or int(mk_any.max()) > info.max):
            raise InputError(path, "array 'Mk' has values beyond the 32-bit integer range")
        mk = mk_any.astype(np.int32)
    elif constants is not None:
        mk = constants.mk_from_idp(idp)
    else:
        mk = None

    mass_raw = arrays.pop("mass", None)
    if mass_raw is not None:
        mass = _to_float64(_as_scalar(path, "Mass", mass_raw, n)[order])
        _check_finite(path, "Mass", mass)
        mass_source = "file"
    elif constants is not None:
        mass = constants.mass_from_type(ptype, idp)
        mass_source = "constants"
    else:
        raise InputError(path, "no Mass array and no case constants to take masses from")
    if np.any(mass <= 0):
        raise InputError(path, "array 'Mass' has zero or negative values")

    press_raw = arrays.pop("press", None)
    if press_raw is not None:
        press = _to_float64(_as_scalar(path, "Press", press_raw, n)[order])
        _check_finite(path, "Press", press)
        press_source = "file"
        if constants is not None:
            note = _eos_disagreement(press, constants.eos_pressure(rho), constants.b)
            if note:
                notes.append(note)
    elif constants is not None:
        with np.errstate(over="ignore", invalid="ignore"):
            press = constants.eos_pressure(rho)
        if not np.all(np.isfinite(press)):
            bad = np.flatnonzero(~np.isfinite(press))
            raise InputError(
                path,
                f"{bad.size} particle(s) with a density whose equation-of-state pressure is "
                f"not finite (first Idp {int(idp[bad[0]])}, Rhop {rho[bad[0]]:.3g})",
            )
        press_source = "eos"
    else:
        raise InputError(path, "no Press array and no case constants for the equation of state")
    if constants is not None:
        notes.extend(_implausible(idp, pos, rho, constants))

    extra: dict[str, np.ndarray] = {}
    for name, arr in arrays.items():
        arr = np.asarray(arr)
        if arr.shape[:1] != (n,):
            raise InputError(path, f"array '{name}' has {arr.shape[0]} rows, expected {n}")
        extra[name] = arr[order]
        if arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
            bad = int(np.count_nonzero(~np.isfinite(arr).reshape(n, -1).all(axis=1)))
            notes.append(f"array '{name}' has NaN or infinite values for {bad} particle(s)")

    time = raw.time if raw.time is not None else float("nan")
    for note in notes:
        log.warning("%s: %s", path, note)
    return Frame(
        idp=idp,
        pos=pos,
        vel=vel,
        rho=rho,
        press=press,
        mass=mass,
        ptype=ptype,
        mk=mk,
        time=float(time),
        part=raw.part,
        source=path,
        fmt=raw.fmt,
        extra=extra,
        press_source=press_source,
        mass_source=mass_source,
        notes=notes,
    )
