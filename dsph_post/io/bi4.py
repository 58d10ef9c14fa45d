"""DualSPHysics's binary parts and heads: what the items of a JBinaryData file mean.

``Part_XXXX.bi4`` (one part: Idp, Pos, Vel, Rhop of every particle type mixed, in cell
order; the type follows from the Idp ranges CaseNfixed, CaseNmoving, CaseNfloat; the case
constants in the root values), ``Part_Head.ibi4`` (the case constants and mk blocks),
``PartInfo.ibi4`` and ``PartOut_XXX.obi4``. The container itself (header, records, byte
order) is :mod:`dsph_post.io.jbinary`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..frame import FIXED, FLOATING, FLUID, MOVING, CaseConstants, Frame, MkBlock, RawPart
from .formats import PartFormat, PartPeek
from .jbinary import (
    MAGIC,
    T_BOOL,
    T_DOUBLE,
    T_DOUBLE3,
    T_FLOAT,
    T_FLOAT3,
    T_INT,
    T_TEXT,
    T_UINT,
    T_ULLONG,
    TITLE_SIZE,
    TYPE_NAMES,
    Item,
    peek_jbd,
    read_jbd,
    write_jbd,
)

__all__ = [
    "FORMAT",
    "SUFFIXES",
    "sniff",
    "read",
    "peek",
    "PartPeek",
    "read_head",
    "read_part_constants",
    "read_partinfo",
    "read_partout",
    "write_part_bi4",
    "write_head_bi4",
]

FORMAT = "bi4"
SUFFIXES = (".bi4",)


def peek(path: str | Path) -> PartPeek:
    """Time, part number and particle count of a ``Part_XXXX.bi4`` from its values only.

    Reads the root's and the ``PART_xxxx`` item's values (``TimeStep``, ``Cpart``,
    ``Npok``), which come before the particle arrays: a few kilobytes whatever the part's
    size. Discovery calls it for every part, so each part is parsed in full only once, when
    it is processed (tests/test_api.py counts the reads).

    Raises
    ------
    InputError
        As :func:`read` for the values it looks at: not a part file, a truncated or
        corrupt definition or values block, several pieces, no ``PART_xxxx`` item, a
        missing, mistyped or negative ``TimeStep``, an item name that disagrees with
        ``Cpart``. Damage in the arrays is found when the part is read.
    """
    path = Path(path)
    root = peek_jbd(path, "JPartDataBi4", child=True)
    npiece = root.values.get("Npiece", 1)
    if npiece != 1:
        raise InputError(
            path, f"the part is split in {npiece} pieces (Npiece); multi-piece parts are not read"
        )
    parts = [it for it in root.items if it.name.startswith("PART_")]
    if not parts:
        raise InputError(path, "expected one PART_xxxx item in the file, found none")
    part = parts[0]
    time, cpart = _time_and_number(path, part)
    npok = part.values.get("Npok")
    return PartPeek(time=time, part=cpart, n=None if npok is None else int(npok))


def sniff(head: bytes) -> bool:
    """Tell whether ``head`` starts a JBinaryData part file (``#FileJBD JPartDataBi4``)."""
    if not head.startswith(MAGIC + b"JPartDataBi4"):
        return False
    rest = head[len(MAGIC) + len("JPartDataBi4") : TITLE_SIZE]
    return rest.strip(b" ") == b""


# ---------------------------------------------------------------------------------------
# Part files
# ---------------------------------------------------------------------------------------

#: Arrays a part must have, with the type codes DualSPHysics writes them with.
PART_ARRAYS = {"Idp": (T_UINT,), "Vel": (T_FLOAT3,), "Rhop": (T_FLOAT,)}
POS_ARRAYS = {"Pos": T_FLOAT3, "Posd": T_DOUBLE3}

#: Root values of a part file copied into :attr:`RawPart.meta` (file name -> meta key).
_PART_META = {
    "CaseName": "case_name",
    "AppName": "app_name",
    "RunCode": "run_code",
    "Date": "date",
    "Piece": "piece",
    "Npiece": "npiece",
    "Data2d": "data2d",
    "Data2dPosY": "data2d_posy",
    "PeriMode": "peri_mode",
    "PeriXinc": "peri_xinc",
    "PeriYinc": "peri_yinc",
    "PeriZinc": "peri_zinc",
    "CaseNp": "casenp",
    "CaseNfixed": "casenfixed",
    "CaseNmoving": "casenmoving",
    "CaseNfloat": "casenfloat",
    "CaseNfluid": "casenfluid",
    "CasePosMin": "case_pos_min",
    "CasePosMax": "case_pos_max",
    "MapPosMin": "map_pos_min",
    "MapPosMax": "map_pos_max",
    "Dp": "dp",
    "H": "h",
    "B": "b",
    "Gamma": "gamma",
    "Rhop0": "rho0",
    "MassBound": "massbound",
    "MassFluid": "massfluid",
}
_STEP_META = {
    "Npok": "npok",
    "Nout": "nout",
    "Step": "step",
    "RunTime": "run_time",
    "NpTotal": "nptotal",
    "DomainMin": "domain_min",
    "DomainMax": "domain_max",
}


def _need_value(path: Path, item: Item, name: str, codes: tuple[int, ...]):
    if name not in item.values:
        raise InputError(path, f"item '{item.name}' has no value '{name}'")
    code = item.value_types[name]
    if code not in codes:
        want = " or ".join(TYPE_NAMES[c] for c in codes)
        raise InputError(
            path, f"value '{name}' has type {TYPE_NAMES.get(code, code)}, expected {want}"
        )
    return item.values[name]


def _time_and_number(path: Path, part: Item) -> tuple[float, int | None]:
    """The part item's ``TimeStep`` (checked: finite, >= 0) and ``Cpart`` (matching its name)."""
    time = float(_need_value(path, part, "TimeStep", (T_DOUBLE, T_FLOAT)))
    if not math.isfinite(time) or time < 0:
        raise InputError(path, f"TimeStep is {time}, not a time (finite, >= 0)")
    cpart = part.values.get("Cpart")
    if cpart is not None and part.name != f"PART_{cpart:04d}":
        raise InputError(path, f"item '{part.name}' disagrees with its Cpart={cpart}")
    return time, cpart


def _part_item(path: Path, root: Item) -> Item:
    npiece = root.values.get("Npiece", 1)
    if npiece != 1:
        raise InputError(
            path, f"the part is split in {npiece} pieces (Npiece); multi-piece parts are not read"
        )
    parts = [it for it in root.items if it.name.startswith("PART_")]
    if len(parts) != 1 or len(root.items) != 1:
        names = [it.name for it in root.items]
        raise InputError(path, f"expected one PART_xxxx item in the file, found {names}")
    return parts[0]


def read(path: str | Path) -> RawPart:
    """Read a ``Part_XXXX.bi4`` file.

    Parameters
    ----------
    path : str or Path
        The part file.

    Returns
    -------
    RawPart
        Arrays ``idp``, ``pos`` (from ``Pos`` float32 or ``Posd`` float64, always
        ``(N, 3)``; 2D runs keep their constant y), ``vel``, ``rho`` (``Rhop``) in file
        order (cell order, not Idp order), every other numeric array under its own name
        (``GradPres`` of the v5.2 KGC build: the frame's extras, written to the .vtp);
        ``time`` from ``TimeStep``, ``part`` from ``Cpart``; ``meta`` with the case name,
        counts, 2D and periodicity values, Step, Npok, Nout and the rest (text arrays under
        ``text_arrays``).

    Raises
    ------
    InputError
        On any structural problem (see :func:`read_jbd`), a missing or mistyped Idp / Pos /
        Vel / Rhop, arrays whose counts disagree with each other or with ``Npok``, or an item
        name that disagrees with ``Cpart``.
    """
    path = Path(path)
    root = read_jbd(path, code="JPartDataBi4")
    part = _part_item(path, root)
    arrays = dict(part.arrays)
    types = part.array_types
    for name, codes in PART_ARRAYS.items():
        if name not in arrays:
            raise InputError(path, f"no '{name}' array in the part")
        if types[name] not in codes:
            raise InputError(
                path,
                f"array '{name}' has type {TYPE_NAMES.get(types[name], types[name])}, "
                f"expected {TYPE_NAMES[codes[0]]}",
            )
    pos_names = [n for n in POS_ARRAYS if n in arrays]
    if not pos_names:
        raise InputError(path, "no 'Pos' or 'Posd' array in the part")
    pos_name = "Posd" if "Posd" in arrays else "Pos"
    if types[pos_name] != POS_ARRAYS[pos_name]:
        raise InputError(
            path,
            f"array '{pos_name}' has type {TYPE_NAMES.get(types[pos_name])}, "
            f"expected {TYPE_NAMES[POS_ARRAYS[pos_name]]}",
        )
    counts = {name: len(arr) for name, arr in arrays.items()}
    n = counts["Idp"]
    bad = {name: c for name, c in counts.items() if c != n}
    if bad:
        raise InputError(path, f"arrays disagree in length: Idp has {n}, {bad}")
    npok = part.values.get("Npok")
    if npok is not None and npok != n:
        raise InputError(path, f"the part declares Npok={npok} but its arrays hold {n} particles")
    time, cpart = _time_and_number(path, part)
    out = {
        "idp": arrays.pop("Idp"),
        "vel": arrays.pop("Vel"),
        "rho": arrays.pop("Rhop"),
        "pos": arrays.pop(pos_name),
    }
    # Every other array under its own name (Pos when Posd is there, GradPres of v5.2 builds),
    # so it reaches the frame's extras and the .vtp; text arrays are not particle data.
    texts = {name: arr for name, arr in arrays.items() if types[name] == T_TEXT}
    out.update({name: arr for name, arr in arrays.items() if name not in texts})
    meta = {key: root.values[name] for name, key in _PART_META.items() if name in root.values}
    if texts:
        meta["text_arrays"] = texts
    meta.update({key: part.values[name] for name, key in _STEP_META.items() if name in part.values})
    meta["pos_double"] = pos_name == "Posd"
    meta["n"] = n
    return RawPart(path, out, time=time, part=cpart, fmt=FORMAT, meta=meta)


class Bi4Format(PartFormat):
    """``Part_XXXX.bi4``: every particle type, the time and the case constants in each part."""

    name = FORMAT
    suffixes = SUFFIXES
    rank = 0
    example = "Part_XXXX.bi4"
    no_particles = "JBinaryData files that are not particle parts"
    stores_constants = True

    def sniff(self, head: bytes) -> bool:
        return sniff(head)

    def holds_particles(self, path: Path) -> bool:
        try:
            with path.open("rb") as fh:
                return sniff(fh.read(64))
        except OSError:
            return False

    def peek(self, path: Path) -> PartPeek:
        return peek(path)

    def count(self, path: Path) -> int:
        """0: bi4 series are not ranked by size (each holds every particle type)."""
        return 0

    def read(self, path: Path) -> RawPart:
        return read(path)

    def constants(self, path: Path) -> CaseConstants:
        return read_part_constants(path)


PART_FORMAT = Bi4Format()


# ---------------------------------------------------------------------------------------
# Head, PartInfo, PartOut
# ---------------------------------------------------------------------------------------

_PTYPE_OF = {"Fixed": FIXED, "Moving": MOVING, "Floating": FLOATING, "Fluid": FLUID}
_PTYPE_NAME = {v: k for k, v in _PTYPE_OF.items()}
PERI_X, PERI_Y, PERI_Z = 1, 2, 4


def _shortest_f32(v: float) -> float:
    """Return a float32 as the shortest decimal that gives it back (-9.81, not -9.8100004)."""
    return float(np.format_float_positional(np.float32(v), unique=True, trim="-"))


def _periodic_from_values(path: Path, values: dict) -> tuple[tuple[float, float, float], ...]:
    mode = int(values.get("PeriMode", 0) or 0)
    if mode < 0 or mode > 7:
        raise InputError(path, f"PeriMode is {mode}, expected 0..7")
    out = []
    for bit, key in ((PERI_X, "PeriXinc"), (PERI_Y, "PeriYinc"), (PERI_Z, "PeriZinc")):
        if mode & bit:
            vec = tuple(float(c) for c in values.get(key, (0.0, 0.0, 0.0)))
            if not all(math.isfinite(c) for c in vec) or not any(vec):
                raise InputError(path, f"periodic in PeriMode={mode} but {key} is {vec}")
            out.append(vec)
    return tuple(out)


def _constant_values(path: Path, root: Item, rho0_name: str) -> dict:
    """The constants a head and a part both hold, as :class:`CaseConstants` arguments.

    h, dp, B, gamma, rho0 (``rho0_name``: ``RhopZero`` in the head, ``Rhop0`` in a part), the
    masses, the counts by type, 2D flag and y, periodicity and the particle limits.
    """
    v = root.values

    def num(name):
        val = _need_value(path, root, name, (T_DOUBLE,))
        if not math.isfinite(val):
            raise InputError(path, f"value '{name}' is not finite: {val}")
        return float(val)

    counts = {
        k: int(_need_value(path, root, k, (T_ULLONG, T_UINT)))
        for k in ("CaseNfixed", "CaseNmoving", "CaseNfloat", "CaseNfluid")
    }
    if "CaseNp" in v and v["CaseNp"] != sum(counts.values()):
        raise InputError(path, f"CaseNp={v['CaseNp']} is not the sum of the counts {counts}")

    def finite(name, default=None):
        val = v.get(name, default)
        vals = val if isinstance(val, tuple) else (val,)
        if val is not None and not all(math.isfinite(float(c)) for c in vals):
            raise InputError(path, f"value '{name}' is not finite: {val}")
        return val

    pmin = finite("CasePosMin")
    pmax = finite("CasePosMax")
    return dict(
        case_name=str(v.get("CaseName", path.parent.name)),
        h=num("H"),
        dp=num("Dp"),
        b=num("B"),
        gamma=num("Gamma"),
        rho0=num(rho0_name),
        massfluid=num("MassFluid"),
        massbound=num("MassBound"),
        data2d=bool(v.get("Data2d", False)),
        data2d_posy=float(finite("Data2dPosY", 0.0)),
        periodic=_periodic_from_values(path, v),
        casenfixed=counts["CaseNfixed"],
        casenmoving=counts["CaseNmoving"],
        casenfloat=counts["CaseNfloat"],
        casenfluid=counts["CaseNfluid"],
        domain_min=tuple(float(c) for c in pmin) if pmin is not None else None,
        domain_max=tuple(float(c) for c in pmax) if pmax is not None else None,
        source=path,
    )


def _mk_blocks(path: Path, root: Item, counts: dict[int, int]) -> tuple[MkBlock, ...]:
    """The head's ``MkBlocks`` item (none when absent), checked against the type counts."""
    mkitem = root.item("MkBlocks")
    if mkitem is None:
        return ()
    blocks = []
    begin = 0
    children = [it for it in mkitem.items if it.name.startswith("MkBlock_")]
    if "Count" in mkitem.values and mkitem.values["Count"] != len(children):
        raise InputError(
            path, f"MkBlocks declares {mkitem.values['Count']} blocks, holds {len(children)}"
        )
    for blk in children:
        tname = _need_value(path, blk, "Type", (T_TEXT,))
        if tname not in _PTYPE_OF:
            raise InputError(path, f"{blk.name} has unknown Type '{tname}'")
        ptype = _PTYPE_OF[tname]
        count = int(_need_value(path, blk, "Count", (T_UINT,)))
        mktype = int(_need_value(path, blk, "MkType", (T_UINT, T_INT)))
        blocks.append(
            MkBlock(
                mk=int(_need_value(path, blk, "Mk", (T_UINT, T_INT))),
                ptype=ptype,
                begin=begin,
                count=count,
                mkbound=mktype if ptype != FLUID else None,
                mkfluid=mktype if ptype == FLUID else None,
            )
        )
        begin += count
    by_type = {t: sum(b.count for b in blocks if b.ptype == t) for t in _PTYPE_NAME}
    if by_type != counts:
        raise InputError(path, f"mk block counts {by_type} disagree with the case counts {counts}")
    return tuple(blocks)


def read_head(path: str | Path) -> CaseConstants:
    """Case constants from ``Part_Head.ibi4``.

    Double values (Dp, H, B, Gamma, RhopZero, MassBound, MassFluid, positions) are taken
    as stored. Values the head keeps in single precision (Gravity, ViscoValue,
    ViscoBoundFactor) are returned as the shortest decimal of that float32 (``-9.81``),
    which is exact for any value with up to 7 significant digits. The head holds no
    kernel, TimeOut or floating ``masspart``: ``kernel`` keeps the default (Wendland),
    ``time_out`` and ``masspart`` are None, and ``assumed`` names ``kernel`` (and
    ``masspart`` when the case has floating particles: they take MassBound).
    ``domain_min`` / ``domain_max`` are the particle limits ``CasePosMin`` /
    ``CasePosMax``; ``periodic`` holds ``PeriXinc`` ... for the axes set in ``PeriMode``
    (bit 1 x, 2 y, 4 z), as stored (x negative).

    Raises
    ------
    InputError
        On structural problems, missing constants, or mk blocks whose counts disagree with
        CaseNfixed / CaseNmoving / CaseNfloat / CaseNfluid.
    """
    path = Path(path)
    root = read_jbd(path, code="JPartDataHead")
    v = root.values
    common = _constant_values(path, root, "RhopZero")
    counts = {
        FIXED: common["casenfixed"],
        MOVING: common["casenmoving"],
        FLOATING: common["casenfloat"],
        FLUID: common["casenfluid"],
    }
    blocks = _mk_blocks(path, root, counts)

    def single(name, codes):
        val = _need_value(path, root, name, codes)
        vals = val if isinstance(val, tuple) else (val,)
        if not all(math.isfinite(c) for c in vals):
            raise InputError(path, f"value '{name}' is not finite: {val}")
        if root.value_types[name] in (T_FLOAT, T_FLOAT3):
            vals = tuple(_shortest_f32(c) for c in vals)
        return vals if isinstance(val, tuple) else vals[0]

    gravity = single("Gravity", (T_FLOAT3, T_DOUBLE3))
    return CaseConstants(
        **common,
        gravity=tuple(float(g) for g in gravity),
        visco=float(single("ViscoValue", (T_FLOAT, T_DOUBLE))),
        visco_bound_factor=float(single("ViscoBoundFactor", (T_FLOAT, T_DOUBLE))),
        visco_treatment=int(v.get("ViscoType", 1)),
        mk_blocks=blocks,
        assumed=("kernel", "masspart") if common["casenfloat"] else ("kernel",),
    ).validated()


#: What a part file does not hold; :func:`read_part_constants` leaves these at the defaults.
PART_ASSUMED = ("kernel", "visco_treatment", "visco", "visco_bound_factor", "gravity")


def read_part_constants(path: str | Path) -> CaseConstants:
    """Case constants from a ``Part_XXXX.bi4`` itself, for a part without its case.

    Every part carries h, dp, B, gamma, rho0 (``Rhop0``), MassFluid, MassBound, the counts
    by type (so the Idp ranges of the types), the 2D flag and y, the periodicity and the
    particle limits, as the solver used them (h and the masses float32-rounded: h
    0.02828427031636238 where the case XML says 0.028284271247). Only the root values are
    read (:func:`peek_jbd`), not the particles.

    A part holds no kernel, viscosity (treatment, Visco, ViscoBoundFactor), gravity, mk
    blocks, floating ``masspart`` or TimeOut (checked on the v5.0, v5.2 and v5.4 parts).
    Those keep DualSPHysics's defaults, as the solver applies them when the case XML
    omits them: kernel Wendland (``Kernel`` default 2), artificial viscosity
    (``ViscoTreatment`` default 1), ViscoBoundFactor 1, gravity (0, 0, -9.81) (GenCase's
    default); Visco, which the solver requires, takes 0.01, the value the case XML's own
    comment calls typical for artificial viscosity. ``assumed`` names them
    (:data:`PART_ASSUMED`, plus ``masspart`` when the case has floating particles: they
    take MassBound); ``mk_blocks`` is empty (no ``Mk``) and ``time_out`` None.

    Raises
    ------
    InputError
        Not a part file, a structural problem in its definition or values, a missing,
        mistyped or invalid constant, counts that disagree with CaseNp.
    """
    path = Path(path)
    root = peek_jbd(path, code="JPartDataBi4")
    common = _constant_values(path, root, "Rhop0")
    assumed = PART_ASSUMED + (("masspart",) if common["casenfloat"] else ())
    return CaseConstants(**common, assumed=assumed).validated()


@dataclass
class PartInfo:
    """Per-part execution records of ``PartInfo.ibi4``: one row per saved part."""

    table: object  # pandas.DataFrame
    meta: dict


def read_partinfo(path: str | Path) -> PartInfo:
    """Read ``PartInfo.ibi4``: a table of part, time, step, counts and timings.

    Returns
    -------
    PartInfo
        ``table`` a pandas DataFrame with one row per ``PART_xxxx`` record and a column
        per value (``Cpart`` -> ``part``, ``TimeStep`` -> ``time``, ``Step`` -> ``step``,
        ``Npok``, ``Nout``, ``RunTime`` and the rest under their own names); ``meta`` the
        values of the leading ``JPartDataBi4`` record (case name, counts, ...).
    """
    import pandas as pd

    path = Path(path)
    root = read_jbd(path, code="JPartDataBi4_Info")
    meta: dict = {}
    rows = []
    for it in root.items:
        if it.name.startswith("PART_"):
            row = {}
            for name, val in it.values.items():
                if isinstance(val, tuple):
                    for axis, c in zip("xyz", val, strict=True):
                        row[f"{name}.{axis}"] = c
                else:
                    row[name] = val
            rows.append(row)
        else:
            meta.update(it.values)
    if not rows:
        raise InputError(path, "no PART_xxxx records in the file")
    table = pd.DataFrame(rows).rename(columns={"Cpart": "part", "TimeStep": "time", "Step": "step"})
    if "part" in table and table["part"].duplicated().any():
        raise InputError(path, "a part number appears twice")
    return PartInfo(table=table, meta=meta)


@dataclass
class PartOut:
    """Particles excluded from the run (``PartOut_XXX.obi4``), concatenated in file order."""

    part: np.ndarray
    time: np.ndarray
    arrays: dict
    meta: dict


def read_partout(path: str | Path) -> PartOut:
    """Read ``PartOut_XXX.obi4``: the particles that left the domain, per part.

    Returns
    -------
    PartOut
        ``arrays`` maps each array name (``Idp``, ``Pos``, ``Vel``, ``Rhop``, ``Motive``...)
        to the concatenation over all records, with ``part`` and ``time`` giving each row's
        record; empty arrays when no particle left (as in the real 2D run).
    """
    path = Path(path)
    root = read_jbd(path, code="JPartOutBi4")
    parts, times, chunks = [], [], {}
    for it in root.items:
        n = None
        for name, arr in it.arrays.items():
            if n is not None and len(arr) != n:
                raise InputError(
                    path, f"item '{it.name}': array '{name}' has {len(arr)} rows, not {n}"
                )
            n = len(arr)
            chunks.setdefault(name, []).append(np.asarray(arr))
        n = n or 0
        parts.append(np.full(n, int(it.values.get("Cpart", -1)), dtype=np.int64))
        times.append(np.full(n, float(it.values.get("TimeStep", np.nan))))
    arrays = {name: np.concatenate(c) for name, c in chunks.items()}
    return PartOut(
        part=np.concatenate(parts) if parts else np.zeros(0, np.int64),
        time=np.concatenate(times) if times else np.zeros(0),
        arrays=arrays,
        meta=dict(root.values),
    )


def _vec(v) -> tuple[float, float, float]:
    return tuple(float(c) for c in v)  # type: ignore[return-value]


def _peri_values(constants: CaseConstants) -> tuple[int, list]:
    mode = 0
    incs = {PERI_X: (0.0, 0.0, 0.0), PERI_Y: (0.0, 0.0, 0.0), PERI_Z: (0.0, 0.0, 0.0)}
    for vec in constants.periodic:
        axis = int(np.argmax(np.abs(vec)))
        bit = (PERI_X, PERI_Y, PERI_Z)[axis]
        if mode & bit:
            raise ValueError(f"two period vectors along axis {'xyz'[axis]}: {constants.periodic}")
        mode |= bit
        incs[bit] = _vec(vec)
    return mode, [incs[PERI_X], incs[PERI_Y], incs[PERI_Z]]


def _case_values(item: Item, constants: CaseConstants, pos: np.ndarray | None) -> None:
    """Set the case limits shared by the head and the part files."""
    lo = constants.domain_min
    hi = constants.domain_max
    if lo is None or hi is None:
        if pos is None or len(pos) == 0:
            lo = hi = (0.0, 0.0, 0.0)
        else:
            lo = tuple(float(c) for c in np.min(pos, axis=0))
            hi = tuple(float(c) for c in np.max(pos, axis=0))
    item.set_value("CasePosMin", T_DOUBLE3, _vec(lo))
    item.set_value("CasePosMax", T_DOUBLE3, _vec(hi))


def _map_limits(constants: CaseConstants) -> tuple[tuple, tuple]:
    """Map limits as DualSPHysics derives them from the particle limits.

    Measured on the real runs: the case limits widen by ``dp / 2`` along a periodic axis
    and by ``0.05 h`` along the others (the simulation-domain extension of the case XML,
    e.g. ``z="default + 100%"``, is not in the constants and is left out).
    """
    lo = np.array(constants.domain_min or (0.0, 0.0, 0.0), dtype=float)
    hi = np.array(constants.domain_max or (0.0, 0.0, 0.0), dtype=float)
    mode, _ = _peri_values(constants)
    border = np.array(
        [constants.dp / 2 if mode & bit else 0.05 * constants.h for bit in (PERI_X, PERI_Y, PERI_Z)]
    )
    return _vec(lo - border), _vec(hi + border)


def write_part_bi4(
    path: str | Path,
    frame: Frame,
    constants: CaseConstants,
    part: int,
    time: float,
    *,
    step: int = 0,
    app_name: str = "dsph-post",
) -> None:
    """Write one part as DualSPHysics writes ``Part_XXXX.bi4``.

    The layout follows the real v5.0 files: a root ``JPartDataBi4`` item with the case
    values (same names, types and order as DualSPHysics, minus run identifiers it cannot
    know), one ``PART_XXXX`` child with Cpart, TimeStep, Npok, Nout, Step, RunTime,
    DomainMin/Max and NpTotal, and the arrays Idp (uint), Pos (float3), Vel (float3),
    Rhop (float), all particle types mixed in the order given. Positions are written as
    ``Posd`` (double3) instead when float32 would change them.

    Parameters
    ----------
    path : str or Path
        Destination, written atomically.
    frame : Frame
        The particles (``idp``, ``pos``, ``vel``, ``rho``), any order.
    constants : CaseConstants
        The case the part belongs to (counts, dp, h, 2D, periodicity).
    part, time : int, float
        Part number and physical time.
    step : int, optional
        Solver step number stored in ``Step``.
    app_name : str, optional
        Stored as ``AppName``.
    """
    pos = np.asarray(frame.pos, dtype=np.float64)
    pos32 = pos.astype(np.float32)
    posd = not np.array_equal(pos32.astype(np.float64), pos)
    n = int(frame.idp.shape[0])
    mode, incs = _peri_values(constants)
    root = Item("JPartDataBi4")
    sv = root.set_value
    sv("Piece", T_UINT, 0)
    sv("Npiece", T_UINT, 1)
    sv("RunCode", T_TEXT, "")
    sv("Date", T_TEXT, "")
    sv("AppName", T_TEXT, app_name)
    sv("CaseName", T_TEXT, constants.case_name)
    sv("Data2d", T_BOOL, bool(constants.data2d))
    sv("Data2dPosY", T_DOUBLE, float(constants.data2d_posy))
    mapmin, mapmax = _map_limits(constants)
    sv("MapPosMin", T_DOUBLE3, mapmin)
    sv("MapPosMax", T_DOUBLE3, mapmax)
    sv("PeriMode", T_INT, mode)
    sv("PeriXinc", T_DOUBLE3, incs[0])
    sv("PeriYinc", T_DOUBLE3, incs[1])
    sv("PeriZinc", T_DOUBLE3, incs[2])
    sv("AxisDiv", T_INT, 0)
    sv("CaseNp", T_ULLONG, constants.casenp)
    sv("CaseNfixed", T_ULLONG, constants.casenfixed)
    sv("CaseNmoving", T_ULLONG, constants.casenmoving)
    sv("CaseNfloat", T_ULLONG, constants.casenfloat)
    sv("CaseNfluid", T_ULLONG, constants.casenfluid)
    _case_values(root, constants, pos)
    sv("NpDynamic", T_BOOL, False)
    sv("ReuseIds", T_BOOL, False)
    sv("Dp", T_DOUBLE, float(constants.dp))
    sv("H", T_DOUBLE, float(constants.h))
    sv("B", T_DOUBLE, float(constants.b))
    sv("Rhop0", T_DOUBLE, float(constants.rho0))
    sv("Gamma", T_DOUBLE, float(constants.gamma))
    sv("MassBound", T_DOUBLE, float(constants.massbound))
    sv("MassFluid", T_DOUBLE, float(constants.massfluid))
    sv("Symmetry", T_BOOL, False)
    sv("Splitting", T_BOOL, False)
    item = Item(f"PART_{int(part):04d}")
    iv = item.set_value
    iv("Cpart", T_UINT, int(part))
    iv("TimeStep", T_DOUBLE, float(time))
    iv("Npok", T_UINT, n)
    iv("Nout", T_UINT, max(constants.casenp - n, 0))
    iv("Step", T_UINT, int(step))
    iv("RunTime", T_DOUBLE, 0.0)
    lo = _vec(pos.min(axis=0)) if n else (0.0, 0.0, 0.0)
    hi = _vec(pos.max(axis=0)) if n else (0.0, 0.0, 0.0)
    iv("DomainMin", T_DOUBLE3, lo)
    iv("DomainMax", T_DOUBLE3, hi)
    iv("NpTotal", T_ULLONG, n)
    item.set_array("Idp", T_UINT, np.asarray(frame.idp, dtype=np.uint32))
    if posd:
        item.set_array("Posd", T_DOUBLE3, pos)
    else:
        item.set_array("Pos", T_FLOAT3, pos32)
    item.set_array("Vel", T_FLOAT3, np.asarray(frame.vel, dtype=np.float32))
    item.set_array("Rhop", T_FLOAT, np.asarray(frame.rho, dtype=np.float32))
    root.items.append(item)
    write_jbd(path, root)


def write_head_bi4(path: str | Path, constants: CaseConstants, *, app_name: str = "dsph-post"):
    """Write ``Part_Head.ibi4`` for ``constants``, in DualSPHysics v5.0's layout.

    :func:`read_head` gives the constants back exactly for double fields; Gravity,
    Visco and ViscoBoundFactor are single precision in this format and come back as the
    shortest decimal of their float32 (exact for up to 7 significant digits). ``kernel``,
    ``time_out`` and floating ``masspart`` have no place in the head.
    """
    mode, incs = _peri_values(constants)
    root = Item("JPartDataHead")
    sv = root.set_value
    sv("FmtVersion", T_UINT, 180324)
    sv("AppName", T_TEXT, app_name)
    sv("Date", T_TEXT, "")
    sv("RunCode", T_TEXT, "")
    sv("CaseName", T_TEXT, constants.case_name)
    sv("Data2d", T_BOOL, bool(constants.data2d))
    sv("Data2dPosY", T_DOUBLE, float(constants.data2d_posy))
    sv("Npiece", T_UINT, 1)
    sv("FirstPart", T_UINT, 0)
    _case_values(root, constants, None)
    sv("NpDynamic", T_BOOL, False)
    sv("ReuseIds", T_BOOL, False)
    mapmin, mapmax = _map_limits(constants)
    sv("MapPosMin", T_DOUBLE3, mapmin)
    sv("MapPosMax", T_DOUBLE3, mapmax)
    sv("PeriMode", T_INT, mode)
    sv("PeriXinc", T_DOUBLE3, incs[0])
    sv("PeriYinc", T_DOUBLE3, incs[1])
    sv("PeriZinc", T_DOUBLE3, incs[2])
    sv("ViscoType", T_UINT, int(constants.visco_treatment))
    sv("ViscoValue", T_FLOAT, float(np.float32(constants.visco)))
    sv("ViscoBoundFactor", T_FLOAT, float(np.float32(constants.visco_bound_factor)))
    sv("Symmetry", T_BOOL, False)
    sv("Splitting", T_BOOL, False)
    sv("Dp", T_DOUBLE, float(constants.dp))
    sv("H", T_DOUBLE, float(constants.h))
    sv("B", T_DOUBLE, float(constants.b))
    sv("Gamma", T_DOUBLE, float(constants.gamma))
    sv("RhopZero", T_DOUBLE, float(constants.rho0))
    sv("MassBound", T_DOUBLE, float(constants.massbound))
    sv("MassFluid", T_DOUBLE, float(constants.massfluid))
    sv("Gravity", T_FLOAT3, _vec(np.float32(constants.gravity)))
    sv("CaseNp", T_ULLONG, constants.casenp)
    sv("CaseNfixed", T_ULLONG, constants.casenfixed)
    sv("CaseNmoving", T_ULLONG, constants.casenmoving)
    sv("CaseNfloat", T_ULLONG, constants.casenfloat)
    sv("CaseNfluid", T_ULLONG, constants.casenfluid)
    if constants.mk_blocks:
        mk = Item("MkBlocks")
        mk.set_value("Count", T_UINT, len(constants.mk_blocks))
        for i, blk in enumerate(sorted(constants.mk_blocks, key=lambda b: b.begin)):
            it = Item(f"MkBlock_{i:03d}")
            it.set_value("Type", T_TEXT, _PTYPE_NAME[blk.ptype])
            it.set_value("Mk", T_UINT, int(blk.mk))
            mktype = blk.mkfluid if blk.ptype == FLUID else blk.mkbound
            it.set_value("MkType", T_UINT, int(mktype if mktype is not None else 0))
            it.set_value("Count", T_UINT, int(blk.count))
            mk.items.append(it)
        root.items.append(mk)
    write_jbd(path, root)
