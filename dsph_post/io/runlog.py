"""DualSPHysics run logs: ``Run.out``, ``RunPARTs.csv`` and ``Run.csv``.

``Run.out`` lists every saved part::

    Part_0000        7701 particles successfully stored
    ...
    Part_0001      0.010019           110      110      26.96  28-07-2020 12:59:48

(part, physical time, total steps, steps since the previous part, run seconds per
simulated second, finish time). Part 0 is the initial state, at time 0. Lines such as
``Particles out: 3  (total: 3)`` after a part line give the particles excluded there.
The run directory may hold fewer part files than the log lists (the real 2D run logs
parts 0..100, its ``data/`` keeps 0..20): the log is a record of the run, not of the
directory.

DualSPHysics v5.4 prints integers with thousands separators (``1,234,567``) in Run.out,
Run.csv and RunPARTs.csv; the files use ``;`` between fields, so a ``,`` inside a number is
always a thousands separator and is removed. The times Run.out prints have 6 decimals;
the bi4 ``TimeStep`` values are exact.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import InputError

__all__ = [
    "RunLog",
    "RunSummary",
    "read_run_out",
    "read_runparts_csv",
    "read_run_csv",
    "part_times",
]

_INT = r"\d{1,3}(?:,\d{3})+|\d+"
_NUM = r"[-+]?(?:\d{1,3}(?:,\d{3})+|\d+)(?:\.\d*)?(?:[eE][-+]?\d+)?"
_PART0 = re.compile(rf"^\s*Part_(\d+)\s+({_INT})\s+particles successfully stored")
_PART = re.compile(
    rf"^\s*Part_(\d+)\s+({_NUM})\s+({_INT})\s+({_INT})(?:\s+({_NUM}))?(?:\s+(.*?))?\s*$"
)
_OUT = re.compile(rf"Particles out:\s*({_INT})(?:\s*\(total:\s*({_INT})\))?")


@dataclass
class RunLog:
    """Per-part records of a run log.

    Attributes
    ----------
    table : pandas.DataFrame
        One row per part, sorted by part: ``part`` (int), ``time`` (float, s), and where
        the file has them ``total_steps``, ``steps``, ``np`` (particles stored),
        ``nout`` (particles excluded at that part), ``nout_total`` and any other column
        of a RunPARTs.csv under its own name.
    source : Path
        The file read.
    """

    table: pd.DataFrame
    source: Path
    meta: dict = field(default_factory=dict)

    def part_times(self) -> dict[int, float]:
        """Map part number to physical time."""
        return dict(zip(self.table["part"].tolist(), self.table["time"].tolist(), strict=True))


@dataclass
class RunSummary:
    """The one-row ``Run.csv``: every field by its header name, numbers parsed."""

    values: dict
    source: Path


def _to_int(text: str) -> int:
    return int(text.replace(",", ""))


def _to_float(text: str) -> float:
    return float(text.replace(",", ""))


def _read_text(path: Path) -> str:
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise InputError(path, f"cannot read: {exc.strerror or exc}") from exc
    if b"\x00" in raw[:4096]:
        raise InputError(path, "a binary file, not a text log")
    return raw.decode("utf-8", errors="replace")


def _check_table(path: Path, rows: list[dict], what: str) -> pd.DataFrame:
    if not rows:
        raise InputError(path, f"no part records found ({what})")
    table = pd.DataFrame(rows)
    dup = table["part"][table["part"].duplicated()]
    if len(dup):
        raise InputError(path, f"part {int(dup.iloc[0])} is listed twice")
    table = table.sort_values("part", kind="stable").reset_index(drop=True)
    times = table["time"].to_numpy(dtype=float)
    if not np.all(np.isfinite(times)):
        raise InputError(path, "a part time is not a finite number")
    if np.any(np.diff(times) < 0):
        k = int(np.nonzero(np.diff(times) < 0)[0][0])
        raise InputError(
            path,
            f"part times go backwards: part {int(table['part'][k + 1])} at {times[k + 1]} s "
            f"after part {int(table['part'][k])} at {times[k]} s",
        )
    return table


def read_run_out(path: str | Path) -> RunLog:
    """Read the part lines of a ``Run.out``.

    Returns
    -------
    RunLog
        ``part``, ``time``, ``total_steps``, ``steps``, ``np`` (part 0 only, from the
        "particles successfully stored" line), ``nout`` / ``nout_total`` where the log
        reports excluded particles.

    Raises
    ------
    InputError
        No part line, a part listed twice, or times that go backwards.
    """
    path = Path(path)
    rows: list[dict] = []
    for line in _read_text(path).splitlines():
        m = _PART0.match(line)
        if m:
            rows.append(
                {"part": int(m.group(1)), "time": 0.0, "total_steps": 0, "np": _to_int(m.group(2))}
            )
            continue
        m = _PART.match(line)
        if m:
            row = {
                "part": int(m.group(1)),
                "time": _to_float(m.group(2)),
                "total_steps": _to_int(m.group(3)),
                "steps": _to_int(m.group(4)),
            }
            if m.group(5) is not None:
                row["run_seconds_per_second"] = _to_float(m.group(5))
                if not math.isfinite(row["run_seconds_per_second"]):
                    raise InputError(path, f"{m.group(5)} is not a finite number in {line!r}")
            rows.append(row)
            continue
        m = _OUT.search(line)
        if m and rows:
            rows[-1]["nout"] = _to_int(m.group(1))
            if m.group(2) is not None:
                rows[-1]["nout_total"] = _to_int(m.group(2))
    table = _check_table(path, rows, "no 'Part_XXXX ...' lines: not a DualSPHysics Run.out")
    for col in ("total_steps", "steps", "np", "nout", "nout_total"):
        if col in table:
            table[col] = table[col].astype("Int64")
    return RunLog(table=table, source=path)


_NUMBER = re.compile(rf"^\s*{_NUM}\s*$")


def _parse_field(text: str):
    """Parse one CSV field: int, float (thousands separators removed) or the text."""
    s = text.strip()
    if _NUMBER.match(s):
        plain = s.replace(",", "")
        try:
            return int(plain)
        except ValueError:
            value = float(plain)
            return value if math.isfinite(value) else s  # 1e999 is text, not a number
    return s


def _split_csv(path: Path) -> tuple[list[str], list[list[str]]]:
    lines = [ln for ln in _read_text(path).splitlines() if ln.strip()]
    if not lines:
        raise InputError(path, "the file is empty")
    header = lines[0].lstrip("#").rstrip(";").split(";")
    if len(header) < 2:
        raise InputError(path, "no ';'-separated header line")
    rows = []
    for k, ln in enumerate(lines[1:], start=2):
        fields = ln.split(";")
        if len(fields) == len(header) + 1 and fields[-1].strip() == "":
            fields = fields[:-1]  # a row that ends with the separator, like the header
        if len(fields) != len(header):
            raise InputError(path, f"line {k} has {len(fields)} fields, the header {len(header)}")
        rows.append(fields)
    return [h.strip() for h in header], rows


#: RunPARTs.csv column names (lower case) -> RunLog column.
_PARTS_COLUMNS = {
    "part": "part",
    "cpart": "part",
    "parttime": "time",
    "timestep": "time",
    "time": "time",
    "totalsteps": "total_steps",
    "steps": "steps",
    "np": "np",
    "npok": "np",
    "nout": "nout",
}


def read_runparts_csv(path: str | Path) -> RunLog:
    """Read a ``RunPARTs.csv``: one ``;``-separated row per part.

    The part and time columns are found by name (``Part`` / ``Cpart``; ``PartTime`` /
    ``TimeStep`` / ``Time``, any case, units in brackets ignored); ``TotalSteps``,
    ``Steps``, ``Np`` / ``Npok`` and ``Nout`` map to the RunLog names, every other column
    keeps its name. Integers may carry thousands separators (v5.4).

    Raises
    ------
    InputError
        No part or time column, a row with the wrong number of fields, a part or time
        that is not a number, duplicate parts, times that go backwards.
    """
    path = Path(path)
    header, rows = _split_csv(path)
    names = []
    for h in header:
        key = re.sub(r"\s*\[.*?\]\s*$", "", h).strip().lower()
        names.append(_PARTS_COLUMNS.get(key, h))
    if "part" not in names or "time" not in names:
        raise InputError(path, f"no Part and PartTime columns in the header {header}")
    out = []
    for k, fields in enumerate(rows, start=2):
        row = {}
        for name, text in zip(names, fields, strict=True):
            val = _parse_field(text)
            if name in ("part", "time") and isinstance(val, str):
                raise InputError(path, f"line {k}: {name} is '{text}', not a number")
            row[name] = val
        if isinstance(row["part"], float):
            raise InputError(path, f"line {k}: part is '{row['part']}', not an integer")
        out.append(row)
    table = _check_table(path, out, "the file has a header and no rows")
    table["time"] = table["time"].astype(float)
    return RunLog(table=table, source=path)


def read_run_csv(path: str | Path) -> RunSummary:
    """Read the one-row ``Run.csv`` summary (Np, PhysicalTime, PartFiles, PartsOut, Dp, ...).

    Raises
    ------
    InputError
        Not a ``;``-separated header and one value row of the same length.
    """
    path = Path(path)
    header, rows = _split_csv(path)
    if len(rows) != 1:
        raise InputError(path, f"expected one row of values, found {len(rows)}")
    values = {h: _parse_field(v) for h, v in zip(header, rows[0], strict=True)}
    return RunSummary(values=values, source=path)


def part_times(path: str | Path) -> dict[int, float]:
    """Map part number to physical time from ``Run.out`` or ``RunPARTs.csv``.

    Parameters
    ----------
    path : str or Path
        A ``Run.out`` (any name not ending in ``.csv``), a ``RunPARTs.csv``, or a run
        directory holding one of them (RunPARTs.csv preferred: more digits).

    Raises
    ------
    InputError
        No usable log, or the log is not valid (see the readers).
    """
    path = Path(path)
    if path.is_dir():
        for name in ("RunPARTs.csv", "Run.out"):
            if (path / name).is_file():
                return part_times(path / name)
        raise InputError(path, "no RunPARTs.csv or Run.out in the directory")
    if path.suffix.lower() == ".csv":
        if path.name.lower() == "run.csv":
            raise InputError(path, "Run.csv is a one-line summary with no per-part times")
        return read_runparts_csv(path).part_times()
    return read_run_out(path).part_times()
