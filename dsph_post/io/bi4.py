r"""DualSPHysics binary output (JBinaryData containers: ``.bi4``, ``.ibi4``, ``.obi4``).

Layout (read from DualSPHysics v5.0 files and its ``JBinaryData.cpp``):

* A 64-byte header: ``#FileJBD <code>`` padded with spaces to 58 bytes, ``\\n``, a zero
  byte, then byte 60 the byte order (0 little-endian, 1 big-endian; +10 when sizes are
  64-bit), byte 61 the 64-bit-size flag, two unused bytes.
* One root *item*, written recursively. Every string is a ``uint32`` length and its bytes.
  An item is ``uint32 defsize`` then its definition of exactly ``defsize`` bytes:
  ``"\\nITEM\\n"``, name, ``hide`` and ``hidevalues`` (int32 booleans), the float and double
  print formats (strings), ``uint32`` number of arrays, number of child items, and the
  size of its values block. Then the values block (``"\\nVALUES"``, ``uint32`` count,
  count times: name, ``int32`` type code, the value), then the arrays, then the child
  items.
* An array is ``uint32 defsize`` then ``"\\nARRAY"``, name, ``hide``, ``int32`` type,
  count and data size (``uint32``, or ``uint64`` in 64-bit files), then the data.

Type codes: 1 text, 2 bool (int32), 3 char, 4 uchar, 5 short, 6 ushort, 7 int, 8 uint,
9 llong, 10 ullong, 11 float, 12 double, 20 int3, 21 uint3, 22 float3, 23 double3.

The parser checks every length against the bytes that are really there and against the
sizes the file declares, so a truncated or corrupted file raises
:class:`~dsph_post.errors.InputError` rather than giving shifted arrays.
"""

from __future__ import annotations

import math
import os
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..frame import FIXED, FLOATING, FLUID, MOVING, CaseConstants, Frame, MkBlock, RawPart
from .atomic import write_atomic

__all__ = [
    "FORMAT",
    "SUFFIXES",
    "Item",
    "sniff",
    "read",
    "read_jbd",
    "peek_jbd",
    "peek",
    "PartPeek",
    "read_head",
    "read_part_constants",
    "read_partinfo",
    "read_partout",
    "write_jbd",
    "write_part_bi4",
    "write_head_bi4",
]

FORMAT = "bi4"
SUFFIXES = (".bi4",)

MAGIC = b"#FileJBD "
HEAD_SIZE = 64
TITLE_SIZE = 58

#: File codes of files that hold exactly one root item (bytes after it are an error).
SINGLE_ROOT = frozenset({"JPartDataBi4", "JPartDataHead"})

CODE_ITEM = b"\nITEM\n"
CODE_VALUES = b"\nVALUES"
CODE_ARRAY = b"\nARRAY"

T_TEXT, T_BOOL, T_CHAR, T_UCHAR, T_SHORT, T_USHORT, T_INT, T_UINT = 1, 2, 3, 4, 5, 6, 7, 8
T_LLONG, T_ULLONG, T_FLOAT, T_DOUBLE = 9, 10, 11, 12
T_INT3, T_UINT3, T_FLOAT3, T_DOUBLE3 = 20, 21, 22, 23

#: numpy base type and number of components of each non-text type code.
TYPES: dict[int, tuple[str, int]] = {
    T_BOOL: ("i4", 1),
    T_CHAR: ("i1", 1),
    T_UCHAR: ("u1", 1),
    T_SHORT: ("i2", 1),
    T_USHORT: ("u2", 1),
    T_INT: ("i4", 1),
    T_UINT: ("u4", 1),
    T_LLONG: ("i8", 1),
    T_ULLONG: ("u8", 1),
    T_FLOAT: ("f4", 1),
    T_DOUBLE: ("f8", 1),
    T_INT3: ("i4", 3),
    T_UINT3: ("u4", 3),
    T_FLOAT3: ("f4", 3),
    T_DOUBLE3: ("f8", 3),
}

#: struct format character of each numpy base type (reading and writing values).
_STRUCT = {
    "i1": "b",
    "u1": "B",
    "i2": "h",
    "u2": "H",
    "i4": "i",
    "u4": "I",
    "i8": "q",
    "u8": "Q",
    "f4": "f",
    "f8": "d",
}

TYPE_NAMES = {
    T_TEXT: "text",
    T_BOOL: "bool",
    T_CHAR: "char",
    T_UCHAR: "uchar",
    T_SHORT: "short",
    T_USHORT: "ushort",
    T_INT: "int",
    T_UINT: "uint",
    T_LLONG: "llong",
    T_ULLONG: "ullong",
    T_FLOAT: "float",
    T_DOUBLE: "double",
    T_INT3: "int3",
    T_UINT3: "uint3",
    T_FLOAT3: "float3",
    T_DOUBLE3: "double3",
}


def _itemsize(code: int) -> int:
    base, ncomp = TYPES[code]
    return int(base[1:]) * ncomp


@dataclass
class Item:
    """One JBinaryData item: named values, named arrays and child items, in file order.

    Attributes
    ----------
    name : str
        The item's name (the root item's name is the file code, e.g. ``JPartDataBi4``).
    values : dict
        Scalars (``int``, ``float``, ``bool``, ``str``) and triples (``tuple``).
    arrays : dict of numpy.ndarray
        Arrays, ``(N,)`` or ``(N, 3)`` for the triple types; text arrays are lists of str.
    items : list of Item
        Child items in file order.
    value_types, array_types : dict of int
        The type code of each value and array, so a writer can reproduce the file.
    hide, hide_values, array_hide, fmt_float, fmt_double
        The remaining stored fields, kept for exact re-writing.
    appended : bool
        True for the synthetic root :func:`read_jbd` returns for a file of appended
        records; :func:`write_jbd` writes its items back as those records.
    """

    name: str
    values: dict = field(default_factory=dict)
    arrays: dict = field(default_factory=dict)
    items: list = field(default_factory=list)
    value_types: dict = field(default_factory=dict)
    array_types: dict = field(default_factory=dict)
    array_hide: dict = field(default_factory=dict)
    hide: bool = False
    hide_values: bool = False
    fmt_float: str = "%.7E"
    fmt_double: str = "%.15E"
    appended: bool = False

    def item(self, name: str) -> Item | None:
        """Return the first child item called ``name``, or None."""
        for child in self.items:
            if child.name == name:
                return child
        return None

    def set_value(self, name: str, code: int, value) -> None:
        """Set a value with its type code (appended at the end when new)."""
        self.values[name] = value
        self.value_types[name] = code

    def set_array(self, name: str, code: int, data, hide: bool = False) -> None:
        """Set an array with its type code (appended at the end when new)."""
        self.arrays[name] = data
        self.array_types[name] = code
        self.array_hide[name] = hide


# ---------------------------------------------------------------------------------------
# Parsing
# ---------------------------------------------------------------------------------------


class _Reader:
    """A bounds-checked cursor over the bytes of one file."""

    def __init__(self, path: Path, data: bytes, order: str, si64: bool):
        self.path = path
        self.data = data
        self.pos = 0
        self.order = order
        self.si64 = si64

    def fail(self, problem: str) -> InputError:
        return InputError(self.path, f"{problem} (at byte {self.pos})")

    def take(self, n: int, what: str) -> bytes:
        end = self.pos + n
        if n < 0 or end > len(self.data):
            raise self.fail(
                f"the file is truncated or corrupt: {what} needs {n} bytes, "
                f"{len(self.data) - self.pos} left"
            )
        chunk = self.data[self.pos : end]
        self.pos = end
        return chunk

    def unpack(self, fmt: str, what: str):
        size = struct.calcsize("<" + fmt)
        return struct.unpack(self.order + fmt, self.take(size, what))

    def uint(self, what: str) -> int:
        return self.unpack("I", what)[0]

    def int(self, what: str) -> int:
        return self.unpack("i", what)[0]

    def size(self, what: str) -> int:
        return self.unpack("Q" if self.si64 else "I", what)[0]

    def boolean(self, what: str) -> bool:
        v = self.int(what)
        if v not in (0, 1):
            raise self.fail(f"{what} is {v}, not a boolean 0 or 1")
        return bool(v)

    def string(self, what: str) -> str:
        n = self.uint(f"the length of {what}")
        raw = self.take(n, what)
        try:
            return raw.decode("utf-8")
        except UnicodeDecodeError:
            raise self.fail(f"{what} is not valid text") from None

    def code(self, expected: bytes, what: str) -> None:
        n = self.uint(f"the length of the {what} marker")
        if n != len(expected):
            raise self.fail(f"bad {what} marker: length {n}, expected {len(expected)}")
        got = self.take(n, f"the {what} marker")
        if got != expected:
            raise self.fail(f"bad {what} marker {got!r}, expected {expected!r}")


def _parse_header(path: Path, head: bytes) -> tuple[str, str, bool]:
    """Return (file code, byte order for struct, si64) from the 64-byte header."""
    if len(head) < HEAD_SIZE:
        if not head.startswith(MAGIC[: len(head)]) or len(head) == 0:
            raise InputError(path, "not a JBinaryData file (no '#FileJBD' header)")
        raise InputError(path, f"the file is truncated: {len(head)} bytes, less than the header")
    if not head.startswith(MAGIC):
        raise InputError(path, "not a JBinaryData file (no '#FileJBD' header)")
    title = head[:TITLE_SIZE]
    code = title[len(MAGIC) :].rstrip(b" ")
    if not code or not code.isascii() or not code.replace(b"_", b"").isalnum():
        raise InputError(path, f"bad JBinaryData header: file code {code!r}")
    if head[TITLE_SIZE] != 0x0A or head[TITLE_SIZE + 1] != 0:
        raise InputError(path, "bad JBinaryData header: the title is not terminated")
    byteorder, si64 = head[60], head[61]
    if si64 not in (0, 1) or byteorder - 10 * si64 not in (0, 1):
        raise InputError(path, f"bad JBinaryData header: byte order {byteorder}, si64 {si64}")
    order = ">" if byteorder - 10 * si64 == 1 else "<"
    return code.decode("ascii"), order, bool(si64)


def _read_value(rd: _Reader, code: int, name: str):
    what = f"value '{name}'"
    if code == T_TEXT:
        return rd.string(what)
    if code == T_BOOL:
        return rd.boolean(what)
    if code not in TYPES:
        raise rd.fail(f"value '{name}' has unknown type code {code}")
    base, ncomp = TYPES[code]
    fmt = _STRUCT[base]
    vals = rd.unpack(fmt * ncomp, what)
    return vals[0] if ncomp == 1 else tuple(vals)


def _read_values(rd: _Reader, item: Item, size: int) -> None:
    start = rd.pos
    rd.code(CODE_VALUES, "VALUES")
    num = rd.uint("the number of values")
    for _ in range(num):
        name = rd.string("a value name")
        code = rd.int(f"the type of value '{name}'")
        if name in item.values:
            raise rd.fail(f"value '{name}' appears twice in item '{item.name}'")
        item.set_value(name, code, _read_value(rd, code, name))
    if rd.pos - start != size:
        raise rd.fail(
            f"the values of item '{item.name}' take {rd.pos - start} bytes, "
            f"the item declares {size}"
        )


def _read_array(rd: _Reader, item: Item) -> None:
    defsize = rd.uint("an array definition size")
    start = rd.pos
    rd.code(CODE_ARRAY, "ARRAY")
    name = rd.string("an array name")
    hide = rd.boolean(f"the hide flag of array '{name}'")
    code = rd.int(f"the type of array '{name}'")
    count = rd.size(f"the count of array '{name}'")
    nbytes = rd.size(f"the data size of array '{name}'")
    if rd.pos - start != defsize:
        raise rd.fail(
            f"the definition of array '{name}' takes {rd.pos - start} bytes, "
            f"the file declares {defsize}"
        )
    if name in item.arrays:
        raise rd.fail(f"array '{name}' appears twice in item '{item.name}'")
    if code == T_TEXT:
        sub = _Reader(rd.path, rd.take(nbytes, f"the data of array '{name}'"), rd.order, rd.si64)
        texts = [sub.string(f"an entry of array '{name}'") for _ in range(count)]
        if sub.pos != nbytes:
            raise rd.fail(f"text array '{name}' has {nbytes - sub.pos} stray bytes")
        item.set_array(name, code, texts, hide)
        return
    if code not in TYPES:
        raise rd.fail(f"array '{name}' has unknown type code {code}")
    if nbytes != count * _itemsize(code):
        raise rd.fail(
            f"array '{name}' declares {count} {TYPE_NAMES[code]} values but {nbytes} bytes "
            f"of data ({count * _itemsize(code)} expected)"
        )
    raw = rd.take(nbytes, f"the data of array '{name}' ({count} values)")
    base, ncomp = TYPES[code]
    arr = np.frombuffer(raw, dtype=np.dtype(base).newbyteorder(rd.order))
    arr = arr.astype(np.dtype(base), copy=True)  # native order, writable, owns its data
    if ncomp == 3:
        arr = arr.reshape(count, 3)
    if code == T_BOOL:
        arr = arr != 0
    item.set_array(name, code, arr, hide)


def _read_item_definition(rd: _Reader) -> tuple[Item, int, int, int]:
    """Read an item's definition: the empty item, its array and item counts, its values size."""
    defsize = rd.uint("an item definition size")
    start = rd.pos
    rd.code(CODE_ITEM, "ITEM")
    name = rd.string("an item name")
    item = Item(name)
    item.hide = rd.boolean(f"the hide flag of item '{name}'")
    item.hide_values = rd.boolean(f"the hidevalues flag of item '{name}'")
    item.fmt_float = rd.string(f"the float format of item '{name}'")
    item.fmt_double = rd.string(f"the double format of item '{name}'")
    narrays = rd.uint(f"the number of arrays of item '{name}'")
    nitems = rd.uint(f"the number of items of item '{name}'")
    svalues = rd.uint(f"the size of the values of item '{name}'")
    if rd.pos - start != defsize:
        raise rd.fail(
            f"the definition of item '{name}' takes {rd.pos - start} bytes, "
            f"the file declares {defsize}"
        )
    return item, narrays, nitems, svalues


def _read_item(rd: _Reader, depth: int = 0) -> Item:
    if depth > 64:
        raise rd.fail("items nested too deep")
    item, narrays, nitems, svalues = _read_item_definition(rd)
    name = item.name
    left = len(rd.data) - rd.pos
    if svalues > left or narrays > left or nitems > left:
        raise rd.fail(f"item '{name}' declares more content than the file holds")
    if svalues:
        _read_values(rd, item, svalues)
    for _ in range(narrays):
        _read_array(rd, item)
    for _ in range(nitems):
        item.items.append(_read_item(rd, depth + 1))
    return item


def _read_bytes(path: Path) -> bytes:
    try:
        return Path(path).read_bytes()
    except OSError as exc:
        raise InputError(path, f"cannot read: {exc.strerror or exc}") from exc


def read_jbd(path: str | Path, code: str | None = None) -> Item:
    """Read any JBinaryData file into its tree of items.

    Parameters
    ----------
    path : str or Path
        A ``.bi4`` / ``.ibi4`` / ``.obi4`` file.
    code : str, optional
        The file code the header must carry (e.g. ``JPartDataBi4``).

    Returns
    -------
    Item
        The root item; ``root.name`` is the file code. Files made of several appended
        root items (``PartInfo.ibi4``, whose first record is ``JPartDataBi4``;
        ``PartMotionRef.ibi4``, whose first record is named after the file code) return a
        synthetic root named after the file code, with ``appended`` set, whose ``items``
        are those roots. Parts and heads (:data:`SINGLE_ROOT`) are one record.

    Raises
    ------
    InputError
        Wrong magic or file code, truncated data, sizes that disagree with the content,
        unknown type codes, trailing bytes.
    """
    path = Path(path)
    data = _read_bytes(path)
    fcode, order, si64 = _parse_header(path, data[:HEAD_SIZE])
    if code is not None and fcode != code:
        raise InputError(path, f"JBinaryData file code is '{fcode}', expected '{code}'")
    rd = _Reader(path, data, order, si64)
    rd.pos = HEAD_SIZE
    if rd.pos == len(data):
        raise InputError(path, "the file holds a header and no data")
    roots = [_read_item(rd)]
    if len(data) == rd.pos and roots[0].name == fcode:
        return roots[0]
    stray = f"{len(data) - rd.pos} stray bytes after the data"
    if roots[0].name == fcode and fcode in SINGLE_ROOT:
        raise InputError(path, stray)
    try:  # a list file (PartInfo.ibi4, PartMotionRef.ibi4): records appended one by one
        while rd.pos < len(data):
            roots.append(_read_item(rd))
    except InputError as exc:
        if roots[0].name != fcode:
            raise
        # One record named after the file code, then bytes that are not records.
        raise InputError(path, f"{stray}: {exc.problem}") from None
    return Item(fcode, items=roots, appended=True)


#: Bytes read at first by :func:`peek_jbd`: a root's definition and values are far smaller.
PEEK_SIZE = 1 << 16


def peek_jbd(path: str | Path, code: str | None = None) -> Item:
    """Read only the root item's values of a JBinaryData file, not its arrays.

    A part's case values (h, dp, B, the counts...) come before its particle arrays, so this
    reads a few kilobytes whatever the part's size.

    Parameters
    ----------
    path : str or Path
        A ``.bi4`` / ``.ibi4`` file.
    code : str, optional
        The file code the header must carry (e.g. ``JPartDataBi4``).

    Returns
    -------
    Item
        The root item with its ``values`` (no arrays, no child items).

    Raises
    ------
    InputError
        Wrong magic or file code, a definition or values block that is truncated or does
        not fit in the file (the checks of :func:`read_jbd` on that part of the file).
    """
    return _peek_items(Path(path), code, child=False)


def _peek_items(path: Path, code: str | None, child: bool) -> Item:
    """The root's values, and with ``child`` its first item's values when it has no arrays.

    Reads the file's first :data:`PEEK_SIZE` bytes, and more only as far as a definition or
    values block declares (checked against the file's size first).
    """
    try:
        with path.open("rb") as fh:
            size = os.fstat(fh.fileno()).st_size
            data = fh.read(PEEK_SIZE)
            fcode, order, si64 = _parse_header(path, data[:HEAD_SIZE])
            if code is not None and fcode != code:
                raise InputError(path, f"JBinaryData file code is '{fcode}', expected '{code}'")
            if len(data) == HEAD_SIZE:
                raise InputError(path, "the file holds a header and no data")
            rd = _Reader(path, data, order, si64)
            rd.pos = HEAD_SIZE

            def have(nbytes: int, what: str) -> None:
                # more bytes than PEEK_SIZE gave, when the file holds them
                if rd.pos + nbytes > size:
                    raise rd.fail(f"{what} declares more content than the file holds")
                if rd.pos + nbytes > len(rd.data):
                    rd.data = rd.data + fh.read(rd.pos + nbytes - len(rd.data))

            root, narrays, nitems, svalues = _read_item_definition(rd)
            have(svalues, f"item '{root.name}'")
            if svalues:
                _read_values(rd, root, svalues)
            if child and narrays == 0 and nitems:
                have(4, f"item '{root.name}'")
                have(4 + struct.unpack(order + "I", rd.data[rd.pos : rd.pos + 4])[0], "an item")
                sub, _, _, svalues = _read_item_definition(rd)
                have(svalues, f"item '{sub.name}'")
                if svalues:
                    _read_values(rd, sub, svalues)
                root.items.append(sub)
    except OSError as exc:
        raise InputError(path, f"cannot read: {exc.strerror or exc}") from exc
    return root


@dataclass(frozen=True)
class PartPeek:
    """What a part file says about itself without reading its particles.

    Attributes
    ----------
    time : float or None
        Physical time [s] (None when the file does not say).
    part : int or None
        The part number the file holds (None when it does not say).
    n : int or None
        Number of particles (None when the header does not say).
    """

    time: float | None
    part: int | None
    n: int | None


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
    root = _peek_items(path, "JPartDataBi4", child=True)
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


# ---------------------------------------------------------------------------------------
# Writing
# ---------------------------------------------------------------------------------------


def _s(text: str | bytes) -> bytes:
    raw = text.encode("utf-8") if isinstance(text, str) else text
    return struct.pack("<I", len(raw)) + raw


def _value_bytes(name: str, code: int, value) -> bytes:
    out = _s(name) + struct.pack("<i", code)
    if code == T_TEXT:
        return out + _s(str(value))
    if code == T_BOOL:
        return out + struct.pack("<i", 1 if value else 0)
    if code not in TYPES:
        raise ValueError(f"value '{name}': unknown type code {code}")
    base, ncomp = TYPES[code]
    vals = tuple(value) if ncomp == 3 else (value,)
    return out + struct.pack("<" + _STRUCT[base] * ncomp, *vals)


def _values_bytes(item: Item) -> bytes:
    body = b"".join(
        _value_bytes(name, item.value_types[name], val) for name, val in item.values.items()
    )
    return _s(CODE_VALUES) + struct.pack("<I", len(item.values)) + body


def _array_chunks(name: str, code: int, data, hide: bool) -> list[bytes]:
    if code == T_TEXT:
        payload = b"".join(_s(t) for t in data)
        count = len(data)
    else:
        base, ncomp = TYPES[code]
        arr = np.asarray(data)
        if code == T_BOOL:
            arr = arr.astype(bool)
        arr = np.ascontiguousarray(arr, dtype=np.dtype(base).newbyteorder("<"))
        if ncomp == 3 and (arr.ndim != 2 or arr.shape[1] != 3):
            raise ValueError(f"array '{name}' of type {TYPE_NAMES[code]} must be (N, 3)")
        count = arr.shape[0] if arr.ndim else 1
        payload = arr.tobytes()
    definition = (
        _s(CODE_ARRAY)
        + _s(name)
        + struct.pack("<iiII", 1 if hide else 0, code, count, len(payload))
    )
    return [struct.pack("<I", len(definition)), definition, payload]


def _item_chunks(item: Item) -> list[bytes]:
    values = b"" if item.hide_values else _values_bytes(item)
    definition = (
        _s(CODE_ITEM)
        + _s(item.name)
        + struct.pack("<ii", int(item.hide), int(item.hide_values))
        + _s(item.fmt_float)
        + _s(item.fmt_double)
        + struct.pack("<III", len(item.arrays), len(item.items), len(values))
    )
    chunks = [struct.pack("<I", len(definition)), definition, values]
    for name, data in item.arrays.items():
        chunks += _array_chunks(
            name, item.array_types[name], data, item.array_hide.get(name, False)
        )
    for child in item.items:
        chunks += _item_chunks(child)
    return chunks


def _header(code: str) -> bytes:
    title = (MAGIC + code.encode("ascii"))[:TITLE_SIZE].ljust(TITLE_SIZE, b" ")
    return title + b"\n\x00" + bytes([0, 0, 0, 0])  # little-endian, 32-bit sizes


def write_jbd(path: str | Path, root: Item, code: str | None = None) -> None:
    """Write an item tree as a JBinaryData file (little-endian, 32-bit sizes), atomically.

    ``write_jbd(p, read_jbd(real))`` reproduces a real little-endian DualSPHysics file byte
    for byte (tested on the real part, head and PartOut files). A root read from a file of
    appended records (``PartInfo.ibi4``, ``PartMotionRef.ibi4``) is written back as those
    records.

    Parameters
    ----------
    path : str or Path
        Destination; written through a temporary file in the same directory.
    root : Item
        The root item; its name is the file code unless ``code`` is given.
    code : str, optional
        File code for the header.
    """
    code = code or root.name
    if root.appended or (
        code == root.name
        and root.items
        and not (root.values or root.arrays)
        and code.endswith("_Info")
    ):
        body = [c for child in root.items for c in _item_chunks(child)]
    else:
        body = _item_chunks(root)
    write_atomic(Path(path), [_header(code), *body])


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
