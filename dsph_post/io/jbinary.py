r"""The JBinaryData container DualSPHysics writes (``.bi4``, ``.ibi4``, ``.obi4``).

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

This module knows the container only: the header, the ITEM / VALUES / ARRAY records
and the byte order. What DualSPHysics means by the items of a part (Idp ranges, particle
types, the case constants) is :mod:`dsph_post.io.bi4`.
"""

from __future__ import annotations

import os
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError
from .atomic import write_atomic

__all__ = ["Item", "read_jbd", "peek_jbd", "write_jbd"]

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


def peek_jbd(path: str | Path, code: str | None = None, child: bool = False) -> Item:
    """Read only the root item's values of a JBinaryData file, not its arrays.

    A part's case values (h, dp, B, the counts...) come before its particle arrays, so this
    reads a few kilobytes whatever the part's size.

    Parameters
    ----------
    path : str or Path
        A ``.bi4`` / ``.ibi4`` file.
    code : str, optional
        The file code the header must carry (e.g. ``JPartDataBi4``).
    child : bool
        Also the first child item's values, when the root has no arrays (a part's
        ``PART_xxxx`` item: its time and number).

    Returns
    -------
    Item
        The root item with its ``values`` (no arrays; no child items unless ``child``).

    Raises
    ------
    InputError
        Wrong magic or file code, a definition or values block that is truncated or does
        not fit in the file (the checks of :func:`read_jbd` on that part of the file).
    """
    return _peek_items(Path(path), code, child)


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
