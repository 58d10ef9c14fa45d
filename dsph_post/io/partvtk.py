"""PartVTK legacy VTK files: a reader straight from the bytes and a writer of PartVTK's dialect.

DualSPHysics' PartVTK tool (and the solver with ``-sv:vtk``) writes legacy VTK PolyData::

    # vtk DataFile Version 3.0
    vtk output
    BINARY
    DATASET POLYDATA
    POINTS 7368 float
    <N*3 big-endian float32>
    VERTICES 7368 14736
    <N pairs (1, i) of big-endian int32>
    POINT_DATA 7368
    SCALARS Idp unsigned_int
    LOOKUP_TABLE default
    <N big-endian uint32>
    FIELD FieldData 3
    Vel 3 7368 float
    <...>
    Rhop 1 7368 float
    <...>
    Type 1 7368 unsigned_char
    <...>

Each binary block is followed by a newline. The first point array is a ``SCALARS`` entry and
is not always ``Idp``; the rest form one ``FIELD`` block. The reader also takes ``ASCII``
files, ``VECTORS`` / ``NORMALS`` entries, several ``SCALARS`` / ``FIELD`` blocks and the
solver's dialect (density named ``Rho``, ``int`` / ``short`` types). It does not use the
``vtk`` module: it slices the payloads out of the file with :func:`numpy.frombuffer`.

Array names map to the canonical keys of :data:`dsph_post.frame.CANONICAL` (see
:data:`CANONICAL_NAMES`); every other array keeps the file's name (``Vor``, ``Ace``, ``Vol``).
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..frame import Frame, RawPart
from .atomic import write_atomic
from .formats import PartFormat, PartPeek

__all__ = [
    "CANONICAL_NAMES",
    "FORMAT",
    "SUFFIXES",
    "VTK_TYPES",
    "part_number",
    "read",
    "sniff",
    "write_partvtk",
]

FORMAT = "partvtk"
SUFFIXES = (".vtk",)

MAGIC = b"# vtk DataFile Version"

#: Legacy VTK type names and their numpy codes (without byte order). ``long`` is taken as
#: 8 bytes, as VTK reads it on 64-bit Linux and macOS.
VTK_TYPES: dict[str, str] = {
    "bit": "",  # listed so the message says "not supported" rather than "unknown"
    "unsigned_char": "u1",
    "char": "i1",
    "signed_char": "i1",
    "unsigned_short": "u2",
    "short": "i2",
    "unsigned_int": "u4",
    "int": "i4",
    "unsigned_long": "u8",
    "long": "i8",
    "vtktypeuint64": "u8",
    "vtktypeint64": "i8",
    "float": "f4",
    "double": "f8",
}

#: numpy dtype -> legacy VTK type name, for writing.
_TYPE_OF_DTYPE: dict[str, str] = {
    "u1": "unsigned_char",
    "i1": "char",
    "u2": "unsigned_short",
    "i2": "short",
    "u4": "unsigned_int",
    "i4": "int",
    "u8": "unsigned_long",
    "i8": "long",
    "f4": "float",
    "f8": "double",
}

#: File array name -> canonical key of :class:`~dsph_post.frame.RawPart`.
CANONICAL_NAMES: dict[str, str] = {
    "Idp": "idp",
    "Vel": "vel",
    "Rhop": "rho",
    "Rho": "rho",
    "Press": "press",
    "Mass": "mass",
    "Type": "type",
    "Mk": "mk",
}

#: PartVTK's order of the point arrays; arrays it does not know come after ``Vor``.
PARTVTK_ORDER = ("Idp", "Vel", "Rhop", "Mass", "Press", "Vol", "Ace", "Vor", "Type", "Mk")

#: The VTK type PartVTK writes for its integer arrays (floats are always ``float``).
PARTVTK_TYPES = {"Idp": "unsigned_int", "Type": "unsigned_char", "Mk": "unsigned_short"}

_WHITESPACE = re.compile(rb"[ \t\r\n\f\v]*")
_HEADER_BYTES = re.compile(rb"[^\t\r\x20-\x7e]")
_PART_RE = re.compile(r"_(\d+)$")


def sniff(head: bytes) -> bool:
    """Return True when ``head`` (the first bytes of a file) starts a legacy VTK file.

    Parameters
    ----------
    head : bytes
        The first bytes of the file (a few hundred are enough).

    Returns
    -------
    bool
        True for ``# vtk DataFile Version`` files with a POLYDATA data set (or when the data
        set line is beyond ``head``).
    """
    if not head.startswith(MAGIC):
        return False
    lines = head.split(b"\n", 4)
    if len(lines) < 5:
        return True
    return lines[3].split()[:2] == [b"DATASET", b"POLYDATA"] or not lines[3].strip()


def part_number(path: str | Path) -> int | None:
    """Return the part number from a trailing ``_NNNN`` in the file name, or None."""
    match = _PART_RE.search(Path(path).stem)
    return int(match.group(1)) if match else None


class _Parser:
    """Walks a legacy VTK file held in memory: header lines and payloads."""

    def __init__(self, path: Path, buf: bytes):
        self.path = path
        self.buf = buf
        self.pos = 0
        self.binary = True
        self.last_offset = 0

    # -- errors -----------------------------------------------------------------------------
    def error(self, problem: str, offset: int | None = None) -> InputError:
        if offset is not None:
            if self.binary:
                problem = f"{problem} (at byte {offset})"
            else:
                line = self.buf.count(b"\n", 0, offset) + 1
                problem = f"{problem} (line {line})"
        return InputError(self.path, problem)

    # -- header lines -----------------------------------------------------------------------
    def raw_line(self, what: str) -> tuple[bytes, int]:
        """Return the next line as it is (may be empty) and its offset."""
        start = self.pos
        if start >= len(self.buf):
            raise self.error(f"the file ends before the {what} (truncated)", start)
        end = self.buf.find(b"\n", start)
        if end < 0:
            end = len(self.buf)
        self.pos = end + 1
        line = self.buf[start:end]
        bad = _HEADER_BYTES.search(line)
        if bad is not None:
            raise self.error(f"binary bytes in the {what} line", start + bad.start())
        return line.rstrip(b"\r"), start

    def at_end(self) -> bool:
        """Skip whitespace; True when nothing else follows."""
        self.pos = _WHITESPACE.match(self.buf, self.pos).end()
        return self.pos >= len(self.buf)

    def line(self, what: str) -> tuple[list[str], int]:
        """Return the next non-blank line split into words, and its offset."""
        if self.at_end():
            raise self.error(f"the file ends before the {what} (truncated)", self.pos)
        line, start = self.raw_line(what)
        return line.decode("ascii").split(), start

    def integer(self, word: str, what: str, offset: int) -> int:
        try:
            value = int(word)
        except ValueError:
            raise self.error(f"{what} is '{word}', not an integer", offset) from None
        if value < 0:
            raise self.error(f"{what} is negative ({value})", offset)
        return value

    def dtype(self, word: str, what: str, offset: int) -> np.dtype:
        code = VTK_TYPES.get(word.lower())
        if code is None:
            raise self.error(f"unknown VTK data type '{word}' for {what}", offset)
        if not code:
            raise self.error(f"VTK data type '{word}' of {what} is not supported", offset)
        return np.dtype(code)

    # -- payloads ---------------------------------------------------------------------------
    def payload(self, count: int, dtype: np.dtype, what: str, copy: bool = True) -> np.ndarray:
        """``count`` values of ``dtype`` from the current position, in native byte order.

        With ``copy=False`` a binary payload comes back as a read-only big-endian view.
        """
        if self.binary:
            nbytes = count * dtype.itemsize
            start = self.last_offset = self.pos
            have = len(self.buf) - start
            if nbytes > have:
                raise self.error(
                    f"{what}: the binary payload of {count} {dtype.name} values needs {nbytes} "
                    f"bytes but the file ends after {max(have, 0)} (truncated)",
                    start,
                )
            big = np.frombuffer(self.buf, dtype=dtype.newbyteorder(">"), count=count, offset=start)
            self.pos = start + nbytes
            # The payload must be followed by whitespace (PartVTK writes a newline) or the end.
            if self.pos < len(self.buf) and self.buf[self.pos] not in b" \t\r\n\f\v":
                raise self.error(
                    f"{what}: no line break after the binary payload of {nbytes} bytes "
                    f"(the payload is longer or shorter than declared)",
                    self.pos,
                )
            return big.astype(dtype.newbyteorder("=")) if copy else big
        self.pos = _WHITESPACE.match(self.buf, self.pos).end()
        start = self.last_offset = self.pos
        if count > len(self.buf) - start:  # each value takes a byte at least
            raise self.error(
                f"{what}: {count} values declared but the file ends after "
                f"{len(self.buf) - start} bytes (truncated)",
                start,
            )
        words = self.buf[start:].split(None, count) if count else []
        if len(words) < count:
            raise self.error(
                f"{what}: {count} values declared but the file ends after {len(words)} (truncated)",
                start,
            )
        rest = words[count] if len(words) > count else b""
        self.pos = len(self.buf) - len(rest)
        text = np.array(words[:count], dtype=bytes)
        try:
            if dtype.kind == "f":
                wide = text.astype(np.float64)
                limit = np.finfo(dtype).max
                big = np.isfinite(wide) & (np.abs(wide) > limit)
                if big.any():
                    i = int(np.flatnonzero(big)[0])
                    raise self.error(
                        f"{what}: value {i} is {words[i].decode('ascii', 'replace')}, "
                        f"beyond the range of {dtype.name}",
                        start,
                    )
                return wide.astype(dtype)
            wide = text.astype(np.uint64 if dtype == np.uint64 else np.int64)
            info = np.iinfo(dtype)
            if wide.size and (wide.min() < info.min or wide.max() > info.max):
                raise OverflowError
            return wide.astype(dtype)
        except (ValueError, OverflowError):
            # Error path only: find the first bad value to name it.
            for i, word in enumerate(words[:count]):
                try:
                    float(word) if dtype.kind == "f" else int(word)
                except ValueError:
                    offset = start + self.buf[start:].find(word)
                    raise self.error(
                        f"{what}: value {i} is '{word.decode('ascii', 'replace')}', "
                        f"not a number of type {dtype.name}",
                        offset,
                    ) from None
            raise self.error(f"{what}: values out of range for {dtype.name}", start) from None


def _shape(values: np.ndarray, ncomp: int) -> np.ndarray:
    return values if ncomp == 1 else values.reshape(-1, ncomp)


def read(path: str | Path) -> RawPart:
    """Read a legacy VTK PolyData file as written by PartVTK or the solver.

    Parameters
    ----------
    path : str or Path
        The ``.vtk`` file.

    Returns
    -------
    RawPart
        ``arrays`` holds ``pos`` (N, 3) and every point array under its canonical key
        (:data:`CANONICAL_NAMES`) or its own name, in the file's particle order and the file's
        types (float32 stays float32). ``time`` is None (PartVTK files do not hold it);
        ``part`` comes from a trailing ``_NNNN`` in the file name. ``meta`` holds ``names``
        (the file's array names in file order), ``vtk_types`` (name -> VTK type),
        ``encoding`` (``binary`` / ``ascii``), ``title``, ``scalars`` (the names given as
        SCALARS / VECTORS / NORMALS entries) and ``offsets`` (name or ``pos`` -> byte offset
        of its payload).

    Notes
    -----
    Legacy VTK declares no total length: a file cut exactly at the end of an array's payload
    is a valid file with fewer arrays, and reads as such.

    Raises
    ------
    InputError
        Naming the file and, where useful, the byte offset (binary) or line (ASCII): a wrong
        magic or header, an unsupported data set or keyword, an unknown data type, counts
        that disagree (POINTS vs POINT_DATA vs an array's tuples, FIELD arrays), a truncated
        file or a payload shorter or longer than declared, duplicate array names.
    """
    path = Path(path)
    try:
        buf = path.read_bytes()
    except OSError as exc:
        raise InputError(path, f"cannot read: {exc.strerror or exc}") from exc
    return _parse(path, buf)


def _parse(path: Path, buf: bytes) -> RawPart:  # noqa: C901 - one linear walk over the file
    p = _Parser(path, buf)
    if not buf:
        raise p.error("the file is empty")
    first, _ = p.raw_line("magic") if buf.startswith(MAGIC) else (b"", 0)
    if not first.startswith(MAGIC):
        raise p.error(
            f"not a legacy VTK file: the first line is not '{MAGIC.decode()} ...' "
            f"(starts with {buf[:24]!r})"
        )
    title, _ = p.raw_line("title")
    words, off = p.line("ASCII/BINARY")
    if len(words) != 1 or words[0].upper() not in ("ASCII", "BINARY"):
        raise p.error(f"the third line must be ASCII or BINARY, not '{' '.join(words)}'", off)
    p.binary = words[0].upper() == "BINARY"
    words, off = p.line("DATASET")
    if len(words) != 2 or words[0].upper() != "DATASET":
        raise p.error(f"expected 'DATASET POLYDATA', found '{' '.join(words)}'", off)
    if words[1].upper() != "POLYDATA":
        raise p.error(f"data set {words[1]} is not supported (PartVTK writes POLYDATA)", off)

    arrays: dict[str, np.ndarray] = {}
    names: list[str] = []
    vtk_types: dict[str, str] = {}
    scalars: list[str] = []
    offsets: dict[str, int] = {}
    npoints: int | None = None
    npoint_data: int | None = None

    def add(name: str, values: np.ndarray, vtk_type: str, offset: int) -> None:
        key = CANONICAL_NAMES.get(name, name)
        if name in vtk_types or key in arrays:
            raise p.error(f"array '{name}' appears twice (or twice under another name)", offset)
        arrays[key] = values
        offsets[name] = p.last_offset
        names.append(name)
        vtk_types[name] = vtk_type

    def need_point_data(keyword: str, offset: int) -> int:
        if npoint_data is None:
            raise p.error(f"{keyword} before POINT_DATA", offset)
        return npoint_data

    while not p.at_end():
        words, off = p.line("next keyword")
        key = words[0].upper()
        if key == "POINTS":
            if len(words) != 3:
                raise p.error(f"expected 'POINTS n type', found '{' '.join(words)}'", off)
            if npoints is not None:
                raise p.error("a second POINTS section", off)
            npoints = p.integer(words[1], "the POINTS count", off)
            if npoint_data is not None and npoint_data != npoints:
                raise p.error(f"POINTS {npoints} disagrees with POINT_DATA {npoint_data}", off)
            dt = p.dtype(words[2], "POINTS", off)
            arrays["pos"] = p.payload(3 * npoints, dt, "POINTS").reshape(-1, 3)
            offsets["pos"] = p.last_offset
            vtk_types["pos"] = words[2].lower()
        elif key in ("VERTICES", "LINES", "POLYGONS", "TRIANGLE_STRIPS"):
            if len(words) != 3:
                raise p.error(f"expected '{key} ncells size', found '{' '.join(words)}'", off)
            ncells = p.integer(words[1], f"the {key} cell count", off)
            size = p.integer(words[2], f"the {key} size", off)
            cells = p.payload(size, np.dtype("i4"), key, copy=False)
            if size == 2 * ncells and ncells and np.any(cells[0::2] != 1):
                raise p.error(f"{key}: {ncells} cells of size {size} are not single points", off)
        elif key == "POINT_DATA":
            if len(words) != 2:
                raise p.error(f"expected 'POINT_DATA n', found '{' '.join(words)}'", off)
            if npoint_data is not None:
                raise p.error("a second POINT_DATA section", off)
            npoint_data = p.integer(words[1], "the POINT_DATA count", off)
            if npoints is None:
                raise p.error("POINT_DATA before POINTS", off)
            if npoint_data != npoints:
                raise p.error(f"POINT_DATA {npoint_data} disagrees with POINTS {npoints}", off)
        elif key == "SCALARS":
            n = need_point_data(key, off)
            if len(words) not in (3, 4):
                raise p.error(
                    f"expected 'SCALARS name type [ncomp]', found '{' '.join(words)}'", off
                )
            name = words[1]
            dt = p.dtype(words[2], f"array '{name}'", off)
            ncomp = (
                p.integer(words[3], f"the components of '{name}'", off) if len(words) == 4 else 1
            )
            if not 1 <= ncomp <= 4:
                raise p.error(f"SCALARS '{name}' has {ncomp} components (VTK allows 1 to 4)", off)
            mark = p.pos
            lut, lut_off = p.line(f"LOOKUP_TABLE of '{name}'")
            if lut and lut[0].upper() == "LOOKUP_TABLE":
                if len(lut) != 2:
                    raise p.error(f"expected 'LOOKUP_TABLE name', found '{' '.join(lut)}'", lut_off)
            elif p.binary:
                raise p.error(f"SCALARS '{name}' without its LOOKUP_TABLE line", lut_off)
            else:
                p.pos = mark  # ASCII files may omit it
            values = _shape(p.payload(n * ncomp, dt, f"array '{name}'"), ncomp)
            add(name, values, words[2].lower(), off)
            scalars.append(name)
        elif key in ("VECTORS", "NORMALS"):
            n = need_point_data(key, off)
            if len(words) != 3:
                raise p.error(f"expected '{key} name type', found '{' '.join(words)}'", off)
            name = words[1]
            dt = p.dtype(words[2], f"array '{name}'", off)
            add(name, p.payload(3 * n, dt, f"array '{name}'").reshape(-1, 3), words[2].lower(), off)
            scalars.append(name)
        elif key == "FIELD":
            n = need_point_data(key, off)
            if len(words) != 3:
                raise p.error(f"expected 'FIELD name count', found '{' '.join(words)}'", off)
            count = p.integer(words[2], "the FIELD array count", off)
            for _ in range(count):
                arr_words, arr_off = p.line(f"array {len(names) + 1} of FIELD {words[1]}")
                if len(arr_words) == 1 and arr_words[0] == "NULL_ARRAY":
                    continue
                if len(arr_words) != 4:
                    raise p.error(
                        f"expected a FIELD array line 'name ncomp ntuples type', "
                        f"found '{' '.join(arr_words)}' (FIELD declares {count} arrays)",
                        arr_off,
                    )
                name = arr_words[0]
                ncomp = p.integer(arr_words[1], f"the components of '{name}'", arr_off)
                ntuples = p.integer(arr_words[2], f"the tuples of '{name}'", arr_off)
                if ncomp < 1:
                    raise p.error(f"array '{name}' has 0 components", arr_off)
                if ntuples != n:
                    raise p.error(
                        f"array '{name}' has {ntuples} tuples but POINT_DATA declares {n}", arr_off
                    )
                dt = p.dtype(arr_words[3], f"array '{name}'", arr_off)
                values = _shape(p.payload(ncomp * ntuples, dt, f"array '{name}'"), ncomp)
                add(name, values, arr_words[3].lower(), arr_off)
        elif key in ("CELL_DATA", "METADATA", "INFORMATION"):
            raise p.error(f"{key} sections are not supported (PartVTK writes none)", off)
        else:
            raise p.error(f"unexpected '{' '.join(words)[:60]}' where a keyword was expected", off)

    if npoints is None:
        raise p.error("no POINTS section")
    if npoint_data is None:
        raise p.error("no POINT_DATA section: the file has points but no particle arrays")
    if not names:
        raise p.error("POINT_DATA is followed by no arrays (truncated?)")
    return RawPart(
        path=path,
        arrays=arrays,
        time=None,
        part=part_number(path),
        fmt=FORMAT,
        meta={
            "names": names,
            "vtk_types": vtk_types,
            "encoding": "binary" if p.binary else "ascii",
            "title": title.decode("ascii"),
            "scalars": scalars,
            "offsets": offsets,
        },
    )


# ---------------------------------------------------------------------------------------------
# Writing
# ---------------------------------------------------------------------------------------------


def check_order(order, n: int) -> np.ndarray | None:
    """Validate a writer's ``order`` (indices into the Idp-sorted frame); None stays None."""
    if order is None:
        return None
    order = np.asarray(order)
    if (
        order.ndim != 1
        or order.dtype.kind not in "iu"
        or (order.size and (order.min() < 0 or order.max() >= n))
    ):
        raise ValueError("order must be a 1-D array of particle indices into the frame")
    return order


def default_arrays(frame: Frame) -> list[str]:
    """Return the arrays PartVTK would write for ``frame``, in PartVTK's order.

    Pressure and mass that did not come from the file (equation of state, case constants) are
    left out, so a re-written file has what the original had.
    """
    available = frame.arrays()
    skip = set()
    if frame.press_source != "file":
        skip.add("Press")
    if frame.mass_source != "file":
        skip.add("Mass")
    head = [name for name in PARTVTK_ORDER[:-2] if name in available and name not in skip]
    others = [name for name in available if name not in PARTVTK_ORDER]
    tail = [name for name in PARTVTK_ORDER[-2:] if name in available]
    return head + others + tail


def vtk_type_for(name: str, values: np.ndarray) -> str:
    """Return the legacy VTK type ``write_partvtk`` uses for an array.

    Floats are written as ``float`` (as PartVTK does), PartVTK's integer arrays with its types
    (``Idp`` unsigned_int, ``Type`` unsigned_char, ``Mk`` unsigned_short, falling back to
    ``int`` when the values do not fit), other arrays by their numpy type.
    """
    values = np.asarray(values)
    if values.dtype.kind == "f":
        return "float"
    if values.dtype.kind == "b":
        return "unsigned_char"
    if values.dtype.kind not in "iu":
        raise ValueError(f"array '{name}' of type {values.dtype} cannot be written to VTK")
    wanted = PARTVTK_TYPES.get(name)
    if wanted is not None:
        info = np.iinfo(np.dtype(VTK_TYPES[wanted]))
        if values.size == 0 or (values.min() >= info.min and values.max() <= info.max):
            return wanted
        return "int" if values.max() <= np.iinfo(np.int32).max else "long"
    return _TYPE_OF_DTYPE[values.dtype.str[1:]]


def _ascii_block(values: np.ndarray, ncomp: int) -> bytes:
    """ASCII payload, one tuple a line (one C-level format call, no loop over particles)."""
    n = values.shape[0]
    if n == 0:
        return b""
    if values.dtype.kind == "f":
        flat = values.astype(np.float64).ravel().tolist()
        fmt = " ".join(["%.9g"] * ncomp) + "\n"
    else:
        flat = values.astype(np.int64).ravel().tolist()
        fmt = " ".join(["%d"] * ncomp) + "\n"
    return ((fmt * n) % tuple(flat)).encode("ascii")


def _block(values: np.ndarray, vtk_type: str, binary: bool) -> bytes:
    dtype = np.dtype(VTK_TYPES[vtk_type])
    ncomp = 1 if values.ndim == 1 else values.shape[1]
    if binary:
        return values.astype(dtype.newbyteorder(">")).tobytes() + b"\n"
    return _ascii_block(values.astype(dtype), ncomp)


def write_partvtk(
    path: str | Path,
    frame: Frame,
    arrays: Sequence[str] | None = None,
    binary: bool = True,
    order: np.ndarray | None = None,
    title: str = "vtk output",
) -> None:
    """Write ``frame`` as a legacy VTK file in PartVTK's dialect.

    Parameters
    ----------
    path : str or Path
        Output file; written atomically (temporary file in the same folder, then renamed).
    frame : Frame
        The particles. Positions become the POINTS (float32), the first array the SCALARS
        entry, the rest one ``FIELD FieldData`` block.
    arrays : sequence of str, optional
        Output names (of :meth:`Frame.arrays`) to write, in this order. Default: what PartVTK
        writes for such a frame (:func:`default_arrays`): ``Idp, Vel, Rhop, Mass, Press, Vol,
        Ace, Vor``, other arrays, then ``Type, Mk``; pressure or mass not read from the file
        are left out.
    binary : bool
        BINARY (big-endian, PartVTK's choice) or ASCII.
    order : ndarray of int, optional
        Particle order of the output as indices into the frame (which is sorted by Idp). To
        reproduce a file's own order: ``np.searchsorted(frame.idp, raw.arrays["idp"])``.
    title : str
        The second header line.

    Raises
    ------
    ValueError
        An unknown array name, an array that is not per-particle, or an invalid ``order``.
    """
    available = frame.arrays()
    names = list(default_arrays(frame) if arrays is None else arrays)
    missing = [name for name in names if name not in available]
    if missing:
        raise ValueError(f"frame has no array(s) {missing}; it has {sorted(available)}")
    if len(set(names)) != len(names):
        raise ValueError(f"array names repeat: {names}")
    n = frame.n
    order = check_order(order, n)
    n_out = n if order is None else order.size

    def take(values: np.ndarray) -> np.ndarray:
        values = np.asarray(values)
        if values.shape[:1] != (n,):
            raise ValueError(f"array of shape {values.shape} is not one value per particle")
        return values if order is None else values[order]

    enc = "BINARY" if binary else "ASCII"
    chunks = [
        f"# vtk DataFile Version 3.0\n{title}\n{enc}\nDATASET POLYDATA\n"
        f"POINTS {n_out} float\n".encode("ascii"),
        _block(take(frame.pos), "float", binary),
        f"VERTICES {n_out} {2 * n_out}\n".encode("ascii"),
    ]
    cells = np.empty((n_out, 2), dtype=np.int32)
    cells[:, 0] = 1
    cells[:, 1] = np.arange(n_out, dtype=np.int32)
    chunks.append(_block(cells, "int", binary))
    chunks.append(f"POINT_DATA {n_out}\n".encode("ascii"))
    for i, name in enumerate(names):
        values = take(available[name])
        if values.ndim > 2:
            raise ValueError(f"array '{name}' has shape {values.shape}")
        vtk_type = vtk_type_for(name, values)
        ncomp = 1 if values.ndim == 1 else values.shape[1]
        if i == 0:
            comp = f" {ncomp}" if ncomp != 1 else ""
            chunks.append(f"SCALARS {name} {vtk_type}{comp}\nLOOKUP_TABLE default\n".encode())
            chunks.append(_block(values, vtk_type, binary))
            if len(names) > 1:
                chunks.append(f"FIELD FieldData {len(names) - 1}\n".encode("ascii"))
        else:
            chunks.append(f"{name} {ncomp} {n_out} {vtk_type}\n".encode("ascii"))
            chunks.append(_block(values, vtk_type, binary))
    write_atomic(path, chunks)


# ---------------------------------------------------------------------------------------
# The format, for discovery and the reader registry
# ---------------------------------------------------------------------------------------


def _has_point_data(path: Path) -> bool:
    """True when a legacy VTK file has a ``POINT_DATA`` section (particle arrays)."""
    import mmap

    with path.open("rb") as fh:
        size = path.stat().st_size
        if size == 0:
            return False
        with mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as mm:
            return mm.find(b"\nPOINT_DATA") >= 0


class PartVtkFormat(PartFormat):
    """PartVTK's legacy VTK files (``PartFluid_XXXX.vtk``, ``PartAll_XXXX.vtk``...)."""

    name = FORMAT
    suffixes = SUFFIXES
    rank = 1
    example = "*_XXXX.vtk"
    no_particles = "VTK files with no particle arrays (no POINT_DATA)"

    def sniff(self, head: bytes) -> bool:
        return sniff(head)

    def holds_particles(self, path: Path) -> bool:
        try:
            return _has_point_data(path)
        except (OSError, ValueError):
            return False

    def peek(self, path: Path) -> PartPeek:
        """Nothing: a legacy VTK file holds no time or part number (the file is not opened)."""
        return PartPeek(time=None, part=None, n=None)

    def count(self, path: Path) -> int:
        """``POINTS`` of the header's first 4 kB (0 when absent or unreadable)."""
        try:
            with path.open("rb") as fh:
                m = re.search(rb"\nPOINTS\s+(\d+)", fh.read(4096))
        except OSError:
            return 0
        return int(m.group(1)) if m else 0

    def read(self, path: Path) -> RawPart:
        return read(path)


PART_FORMAT = PartVtkFormat()
