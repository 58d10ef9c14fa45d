"""PartVTK CSV files (and the solver's ``-sv:csv`` files): reader and writer.

PartVTK writes, with ``;`` or ``,`` as separator::

    TimeStep [s];Np;Nbound;Nfixed;Nmoving;Nfloat;Nfluid
    0.500056;7701;333;151;44;138;7368

    Pos.x [m];Pos.y [m];Pos.z [m];Idp;Vel.x [m/s];...;Rhop [kg/m^3];Type;
      0.0000000E+00;  0.0000000E+00;  0.0000000E+00;0;  0.0000000E+00;...;0;

The column header and every row end with the separator; floats are ``%15.7E`` (8
significant digits), integers plain. The solver's CSV has no summary lines. Columns are
``name [unit]``; ``X.x``, ``X.y``, ``X.z`` are stacked into one ``(N, 3)`` array ``X``.
Parsing is one pandas C-parser call; row shapes are checked with numpy on the raw bytes.
"""

from __future__ import annotations

import io
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import InputError
from ..frame import FIXED, FLOATING, FLUID, MOVING, Frame, RawPart
from .atomic import write_atomic
from .formats import PartFormat, PartPeek
from .partvtk import CANONICAL_NAMES, check_order, default_arrays, part_number

__all__ = [
    "FORMAT",
    "SUFFIXES",
    "UNITS",
    "CsvHeader",
    "read",
    "read_header",
    "sniff",
    "write_partcsv",
]

FORMAT = "partcsv"
SUFFIXES = (".csv",)

#: Units PartVTK prints for its arrays (arrays not listed are written without a unit).
UNITS: dict[str, str] = {
    "Pos": "m",
    "Vel": "m/s",
    "Rhop": "kg/m^3",
    "Rho": "kg/m^3",
    "Mass": "kg",
    "Press": "Pa",
    "Vol": "m^3",
    "Ace": "m/s^2",
    "Vor": "1/s",
}

#: The summary columns of PartVTK's first line.
SUMMARY = ("TimeStep [s]", "Np", "Nbound", "Nfixed", "Nmoving", "Nfloat", "Nfluid")

#: Integer types of the canonical integer arrays (the types PartVTK's VTK files use).
_INT_TYPES = {"idp": np.uint32, "type": np.uint8, "mk": np.uint16}

_COLUMN_RE = re.compile(r"^\s*(?P<name>[^\[\]]*?)\s*(?:\[(?P<unit>[^\[\]]*)\])?\s*$")
_COMPONENTS = ("x", "y", "z")

#: pandas >= 3 parses floats correctly rounded by default (and deprecates the option); older
#: versions need ``float_precision="round_trip"`` for that.
_EXACT_FLOATS = {} if int(pd.__version__.split(".")[0]) >= 3 else {"float_precision": "round_trip"}


@dataclass
class CsvHeader:
    """What the header lines of a PartVTK / solver CSV file say.

    Attributes
    ----------
    sep : str
        The separator, ``;`` or ``,``.
    columns : list of str
        Column names without units (``Pos.x``, ``Idp``, ...), in file order.
    units : dict
        Column name -> unit (``m/s``), or None for a column without one.
    summary : dict or None
        PartVTK's summary line (``TimeStep [s]`` -> ``0.500056``, ``Np`` -> ``7701``, ... as
        text), None for the solver's CSV.
    time : float or None
        ``TimeStep`` of the summary line.
    trailing_sep : bool
        Whether the column header ends with the separator (PartVTK's does).
    data_line : int
        1-based line number of the first data row.
    data_offset : int
        Byte offset of the first data row.
    """

    sep: str
    columns: list[str]
    units: dict[str, str | None]
    summary: dict[str, str] | None = None
    time: float | None = None
    trailing_sep: bool = True
    data_line: int = 1
    data_offset: int = 0


def _first_line(head: bytes) -> str | None:
    line = head.split(b"\n", 1)[0].rstrip(b"\r")
    try:
        return line.decode("ascii")
    except UnicodeDecodeError:
        return None


def _detect_sep(line: str) -> str | None:
    semi, comma = line.count(";"), line.count(",")
    if semi and not comma:
        return ";"
    if comma and not semi:
        return ","
    return None


def sniff(head: bytes) -> bool:
    """Return True when ``head`` starts a PartVTK or solver particle CSV file.

    PartVTK's files start with the summary header ``TimeStep [s];Np;...``, the solver's with
    the column header ``Pos.x [m];...``. Run logs (``Run.csv``, ``RunPARTs.csv``: ``#RunName``
    and the like) are not claimed.

    Parameters
    ----------
    head : bytes
        The first bytes of the file.

    Returns
    -------
    bool
        Whether this module reads the file.
    """
    line = _first_line(head)
    if not line or line.startswith("#"):
        return False
    sep = _detect_sep(line)
    if sep is None:
        return False
    cells = [cell.strip() for cell in line.split(sep)]
    if cells[0] == "TimeStep [s]" and "Np" in cells:
        return True
    names = {_split_column(cell)[0] for cell in cells}
    return cells[0].startswith("Pos.x") and "Idp" in names


def _split_column(cell: str) -> tuple[str, str | None]:
    match = _COLUMN_RE.match(cell)
    if match is None:
        return cell.strip(), None
    unit = match.group("unit")
    return match.group("name"), (unit.strip() if unit is not None else None)


def _read_bytes(path: Path) -> bytes:
    try:
        return path.read_bytes()
    except OSError as exc:
        raise InputError(path, f"cannot read: {exc.strerror or exc}") from exc


def _parse_header(path: Path, buf: bytes) -> CsvHeader:
    lines_seen = 0
    offset = 0

    def next_line(what: str) -> str:
        nonlocal lines_seen, offset
        if offset >= len(buf):
            raise InputError(path, f"the file ends before the {what} (line {lines_seen + 1})")
        end = buf.find(b"\n", offset)
        end = len(buf) if end < 0 else end
        raw = buf[offset:end].rstrip(b"\r")
        offset = end + 1
        lines_seen += 1
        try:
            return raw.decode("ascii")
        except UnicodeDecodeError:
            raise InputError(path, f"line {lines_seen} ({what}) is not ASCII text") from None

    if not buf:
        raise InputError(path, "the file is empty")
    first = next_line("header")
    sep = _detect_sep(first)
    if sep is None:
        raise InputError(
            path, f"line 1 is not a PartVTK CSV header (no ';' or ',' separator): {first[:60]!r}"
        )
    summary = None
    time = None
    cells = first.split(sep)
    if cells[0].strip() == "TimeStep [s]":
        names = [cell.strip() for cell in cells if cell.strip()]
        values_line = next_line("summary values")
        values = [cell.strip() for cell in values_line.split(sep)]
        values = values[:-1] if values and not values[-1] else values
        if len(values) != len(names):
            raise InputError(
                path,
                f"line 2 has {len(values)} summary values for the {len(names)} names of line 1",
            )
        summary = dict(zip(names, values, strict=True))
        try:
            time = float(summary["TimeStep [s]"])
        except ValueError:
            raise InputError(
                path, f"line 2: TimeStep '{summary['TimeStep [s]']}' is not a number"
            ) from None
        if not (math.isfinite(time) and time >= 0):
            raise InputError(
                path, f"line 2: TimeStep {summary['TimeStep [s]']} is not a time (finite, >= 0)"
            )
        header = next_line("column header")
        while not header.strip():
            header = next_line("column header")
    else:
        header = first
    if _detect_sep(header) not in (sep, None) or sep not in header:
        raise InputError(path, f"line {lines_seen}: the column header does not use '{sep}'")
    cells = header.split(sep)
    trailing = not cells[-1].strip()
    if trailing:
        cells = cells[:-1]
    columns: list[str] = []
    units: dict[str, str | None] = {}
    for cell in cells:
        name, unit = _split_column(cell)
        if not name:
            raise InputError(path, f"line {lines_seen}: an empty column name in the header")
        if name in units:
            raise InputError(path, f"line {lines_seen}: column '{name}' appears twice")
        columns.append(name)
        units[name] = unit
    return CsvHeader(
        sep=sep,
        columns=columns,
        units=units,
        summary=summary,
        time=time,
        trailing_sep=trailing,
        data_line=lines_seen + 1,
        data_offset=min(offset, len(buf)),
    )


def read_header(path: str | Path) -> CsvHeader:
    """Read the header lines of a PartVTK / solver CSV file: separator, columns, units.

    Parameters
    ----------
    path : str or Path
        The CSV file.

    Returns
    -------
    CsvHeader
        Separator, column names, units per column, the summary line and the time.

    Raises
    ------
    InputError
        The file is empty, not such a CSV, or its header lines are malformed.
    """
    path = Path(path)
    with _open(path) as fh:
        head = fh.read(1 << 16)
    return _parse_header(path, head)


def _open(path: Path):
    try:
        return path.open("rb")
    except OSError as exc:
        raise InputError(path, f"cannot open: {exc.strerror or exc}") from exc


def _check_rows(path: Path, data: bytes, hdr: CsvHeader) -> int:
    """Check every row has the header's number of fields; return the number of rows."""
    body = data.rstrip(b"\r\n\t ")
    if not body:
        return 0
    u8 = np.frombuffer(body, dtype=np.uint8)
    ends = np.flatnonzero(u8 == ord("\n"))
    ends = np.append(ends, u8.size)
    starts = np.concatenate(([0], ends[:-1] + 1))
    seps = np.flatnonzero(u8 == ord(hdr.sep))
    nsep = np.searchsorted(seps, ends) - np.searchsorted(seps, starts)
    ncols = len(hdr.columns)
    expected = ncols if hdr.trailing_sep else ncols - 1
    bad = np.flatnonzero(nsep != expected)
    if bad.size:
        row = int(bad[0])
        got = int(nsep[row]) + (0 if hdr.trailing_sep else 1)
        line = hdr.data_line + row
        if ends[row] == starts[row] or not body[starts[row] : ends[row]].strip():
            raise InputError(path, f"line {line}: a blank line among the data rows")
        raise InputError(
            path,
            f"line {line}: {got} fields, the header has {ncols} columns ({bad.size} ragged row(s))",
        )
    return int(ends.size)


def _numeric(path: Path, hdr: CsvHeader, name: str, col: pd.Series) -> np.ndarray:
    """Return the column as numbers; name the row and column of the first bad cell."""
    values = col.to_numpy()
    if values.dtype.kind in "iuf":
        if values.dtype.kind == "f" and np.isnan(values).any():
            row = int(np.flatnonzero(np.isnan(values))[0])
            text = col.iloc[row]
            raise InputError(
                path, f"line {hdr.data_line + row}, column '{name}': empty cell ({text!r})"
            )
        return values
    text = col.astype(str).str.strip()
    try:
        return text.to_numpy(dtype=str).astype(np.float64)
    except ValueError:
        coerced = pd.to_numeric(text, errors="coerce").to_numpy(dtype=np.float64)
        lowered = text.str.lower().str.lstrip("+-")
        bad = np.isnan(coerced) & ~lowered.isin(["nan", "inf", "infinity"]).to_numpy()
        row = int(np.flatnonzero(bad)[0]) if bad.any() else 0
        raise InputError(
            path,
            f"line {hdr.data_line + row}, column '{name}': '{text.iloc[row]}' is not a number",
        ) from None


def _as_int(path: Path, hdr: CsvHeader, name: str, values: np.ndarray, dtype) -> np.ndarray:
    if values.dtype.kind == "f":
        frac = values != np.round(values)
        if frac.any():
            row = int(np.flatnonzero(frac)[0])
            raise InputError(
                path,
                f"line {hdr.data_line + row}, column '{name}': {float(values[row])!r} "
                "is not an integer",
            )
    info = np.iinfo(dtype)
    out = (values < info.min) | (values > info.max)
    if out.any():
        row = int(np.flatnonzero(out)[0])
        raise InputError(
            path,
            f"line {hdr.data_line + row}, column '{name}': {values[row]} is outside the range "
            f"of {np.dtype(dtype).name}",
        )
    return values.astype(dtype)


def read(path: str | Path) -> RawPart:
    """Read a PartVTK or solver CSV file.

    Parameters
    ----------
    path : str or Path
        The CSV file.

    Returns
    -------
    RawPart
        ``arrays`` under canonical keys (``pos``, ``idp``, ``vel``, ``rho``, ...; see
        :data:`~dsph_post.io.partvtk.CANONICAL_NAMES`) or the file's own names, in the file's
        row order; vectors ``(N, 3)`` float64, ``idp`` uint32, ``type`` uint8, ``mk``
        uint16. ``time`` from the summary line (None without one); ``part`` from a trailing
        ``_NNNN`` in the file name; ``meta`` holds ``sep``, ``units`` (array name -> unit),
        ``names`` (array names in file order), ``columns`` and ``summary``.

    Raises
    ------
    InputError
        Naming the file and the line / column: malformed header, ragged rows, blank lines
        among the rows, non-numeric or empty cells, non-integer values in an integer column,
        an incomplete vector (``Vel.x`` without ``Vel.z``), duplicate columns, or a summary
        line (Np, counts by type) that disagrees with the rows.
    """
    path = Path(path)
    buf = _read_bytes(path)
    hdr = _parse_header(path, buf)
    data = buf[hdr.data_offset :]
    nrows = _check_rows(path, data, hdr)
    ncols = len(hdr.columns)
    if nrows:
        try:
            frame = pd.read_csv(
                io.BytesIO(data),
                sep=hdr.sep,
                header=None,
                names=list(range(ncols + int(hdr.trailing_sep))),
                usecols=list(range(ncols)),
                engine="c",
                **_EXACT_FLOATS,
                skipinitialspace=True,
                keep_default_na=False,
                na_values=[""],
                skip_blank_lines=True,
            )
        except (ValueError, pd.errors.ParserError) as exc:
            raise InputError(path, f"cannot parse the data rows: {exc}") from exc
        if len(frame) != nrows:
            raise InputError(path, f"parsed {len(frame)} rows, expected {nrows}")
        columns = {name: _numeric(path, hdr, name, frame[i]) for i, name in enumerate(hdr.columns)}
    else:
        columns = {name: np.empty(0) for name in hdr.columns}

    arrays: dict[str, np.ndarray] = {}
    names: list[str] = []
    units: dict[str, str | None] = {}
    done: set[str] = set()
    for name in hdr.columns:
        if name in done:
            continue
        base, dot, comp = name.rpartition(".")
        if dot and comp in _COMPONENTS:
            parts = [f"{base}.{c}" for c in _COMPONENTS]
            missing = [p for p in parts if p not in columns]
            if missing:
                raise InputError(path, f"column(s) {missing} missing: '{base}' is incomplete")
            values = np.column_stack([columns[p].astype(np.float64) for p in parts])
            done.update(parts)
            array_name = base
        else:
            values = columns[name]
            done.add(name)
            array_name = name
        key = "pos" if array_name == "Pos" else CANONICAL_NAMES.get(array_name, array_name)
        if key in arrays:
            raise InputError(path, f"array '{array_name}' appears twice (or under another name)")
        if key in _INT_TYPES:
            values = _as_int(path, hdr, array_name, values, _INT_TYPES[key])
        elif values.dtype.kind == "f" or key in ("vel", "rho", "press", "mass", "pos"):
            values = values.astype(np.float64)
        arrays[key] = values
        names.append(array_name)
        units[array_name] = hdr.units.get(name if array_name == name else f"{array_name}.x")

    _check_summary(path, hdr, arrays, nrows)
    return RawPart(
        path=path,
        arrays=arrays,
        time=hdr.time,
        part=part_number(path),
        fmt=FORMAT,
        meta={
            "sep": hdr.sep,
            "units": units,
            "names": names,
            "columns": hdr.columns,
            "summary": hdr.summary,
        },
    )


def _check_summary(path: Path, hdr: CsvHeader, arrays: dict, nrows: int) -> None:
    if hdr.summary is None:
        return

    def count(key: str) -> int | None:
        text = hdr.summary.get(key)
        if text is None:
            return None
        try:
            return int(text.replace(",", "")) if text else None
        except ValueError:
            raise InputError(path, f"line 2: {key} '{text}' is not an integer") from None

    np_ = count("Np")
    if np_ is not None and np_ != nrows:
        raise InputError(path, f"the summary line says Np = {np_} but the file has {nrows} rows")
    if "type" in arrays and nrows:
        by_type = np.bincount(arrays["type"], minlength=4)
        expect = {
            "Nfixed": by_type[FIXED],
            "Nmoving": by_type[MOVING],
            "Nfloat": by_type[FLOATING],
            "Nfluid": by_type[FLUID],
            "Nbound": by_type[FIXED] + by_type[MOVING] + by_type[FLOATING],
        }
        for key, have in expect.items():
            said = count(key)
            if said is not None and said != have:
                raise InputError(
                    path, f"the summary line says {key} = {said} but the rows hold {int(have)}"
                )


# ---------------------------------------------------------------------------------------------
# Writing
# ---------------------------------------------------------------------------------------------


def write_partcsv(
    path: str | Path,
    frame: Frame,
    sep: str = ";",
    arrays: Sequence[str] | None = None,
    order: np.ndarray | None = None,
    summary: bool = True,
    units: Mapping[str, str] | None = None,
) -> None:
    """Write ``frame`` as a PartVTK CSV file.

    Parameters
    ----------
    path : str or Path
        Output file; written atomically (temporary file in the same folder, then renamed).
    frame : Frame
        The particles.
    sep : str
        ``;`` (PartVTK's default) or ``,``.
    arrays : sequence of str, optional
        Output names (of :meth:`Frame.arrays`) after the positions, in this order. Default:
        :func:`~dsph_post.io.partvtk.default_arrays` (PartVTK's order, pressure / mass left
        out when they did not come from the file).
    order : ndarray of int, optional
        Row order as indices into the frame (sorted by Idp); see
        :func:`~dsph_post.io.partvtk.write_partvtk`.
    summary : bool
        Write PartVTK's summary lines (time and counts by type); False gives the solver's
        layout (column header first).
    units : mapping, optional
        Units for arrays not in :data:`UNITS`, or to override them.

    Raises
    ------
    ValueError
        A bad separator, an unknown array, an array that is neither scalar nor 3-vector, or an
        invalid ``order``.
    """
    if sep not in (";", ","):
        raise ValueError(f"separator must be ';' or ',', not {sep!r}")
    unit_of = dict(UNITS)
    unit_of.update(units or {})
    available = frame.arrays()
    names = list(default_arrays(frame) if arrays is None else arrays)
    missing = [name for name in names if name not in available]
    if missing:
        raise ValueError(f"frame has no array(s) {missing}; it has {sorted(available)}")
    n = frame.n
    order = check_order(order, n)
    n_out = n if order is None else order.size

    header: list[str] = []
    fmts: list[str] = []
    cols: list[np.ndarray] = []
    for name, values in [("Pos", frame.pos)] + [(name, available[name]) for name in names]:
        values = np.asarray(values)
        if values.shape[:1] != (n,):
            raise ValueError(f"array '{name}' of shape {values.shape} is not per particle")
        if order is not None:
            values = values[order]
        unit = unit_of.get(name)
        suffix = f" [{unit}]" if unit else ""
        comps = [values] if values.ndim == 1 else None
        if values.ndim == 2 and values.shape[1] == 3:
            comps = [values[:, k] for k in range(3)]
            header += [f"{name}.{c}{suffix}" for c in _COMPONENTS]
        elif values.ndim == 1:
            header.append(f"{name}{suffix}")
        else:
            raise ValueError(f"array '{name}' of shape {values.shape} is not a scalar or 3-vector")
        for comp in comps:
            if comp.dtype.kind == "f":
                fmts.append("%15.7E")
                cols.append(comp.astype(np.float64))
            elif comp.dtype.kind in "iub":
                fmts.append("%d")
                cols.append(comp.astype(np.int64))
            else:
                raise ValueError(f"array '{name}' of type {comp.dtype} cannot be written")

    chunks: list[bytes] = []
    if summary:
        ptype = frame.ptype if order is None else frame.ptype[order]
        by_type = np.bincount(ptype, minlength=4)
        nbound = int(by_type[FIXED] + by_type[MOVING] + by_type[FLOATING])
        counts = [n_out, nbound, *(int(by_type[t]) for t in (FIXED, MOVING, FLOATING, FLUID))]
        chunks.append(
            (
                sep.join(SUMMARY) + "\n" + sep.join([f"{frame.time:f}", *map(str, counts)]) + "\n\n"
            ).encode("ascii")
        )
    chunks.append((sep.join(header) + sep + "\n").encode("ascii"))
    if n_out:
        table = np.empty((n_out, len(cols)), dtype=object)
        for k, col in enumerate(cols):
            table[:, k] = col.tolist()
        row = sep.join(fmts) + sep + "\n"
        # One C-level formatting call for the whole table: no Python loop over particles.
        chunks.append(((row * n_out) % tuple(table.ravel().tolist())).encode("ascii"))
    write_atomic(path, chunks)


# ---------------------------------------------------------------------------------------
# The format, for discovery and the reader registry
# ---------------------------------------------------------------------------------------


class PartCsvFormat(PartFormat):
    """PartVTK's CSV parts (``-savecsv``) and the solver's particle CSV."""

    name = FORMAT
    suffixes = SUFFIXES
    rank = 2
    example = "*_XXXX.csv"
    no_particles = "CSV files with no particle columns"

    def sniff(self, head: bytes) -> bool:
        return sniff(head)

    def holds_particles(self, path: Path) -> bool:
        try:
            header = read_header(path)
        except (OSError, ValueError, InputError):
            return False
        return any(c.lower().startswith("pos") for c in header.columns)

    def peek(self, path: Path) -> PartPeek:
        """The summary line's time and ``Np`` (None without a summary line)."""
        header = read_header(path)
        summary = header.summary or {}
        n = int(summary["Np"]) if summary.get("Np", "").strip().isdigit() else None
        return PartPeek(time=header.time, part=None, n=n)

    def count(self, path: Path) -> int:
        """The summary's ``Np``, else the number of lines (0 when unreadable)."""
        try:
            summary = read_header(path).summary or {}
            if "Np" in summary:
                return int(summary["Np"])
            with path.open("rb") as fh:
                return sum(block.count(b"\n") for block in iter(lambda: fh.read(1 << 20), b""))
        except (OSError, ValueError, InputError):
            return 0

    def read(self, path: Path) -> RawPart:
        return read(path)


PART_FORMAT = PartCsvFormat()
