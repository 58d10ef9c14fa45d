"""DualSPHysics run logs: ``Run.out``, ``RunPARTs.csv`` and ``Run.csv``.

``Run.out`` lists every saved part::

    Part_0000        7701 particles successfully stored
    ...
    Part_0001      0.010019           110      110      26.96  28-07-2020 12:59:48

(part, physical time, total steps, steps since the previous part, run seconds per
simulated second, finish time). Part 0 is the initial state, at time 0. Lines such as
``Particles out: 3  (total: 3)`` after a part line give the particles excluded there.

DualSPHysics v5.4 prints the part table without the ``Part_`` prefix, under a header that
names its columns, and part 0 with the share of particles stored::

    Part_0000        5,632 (100.0%) particles successfully stored
    PART   PartTime   TotalSteps   Steps    Particles    Cells        Time/Sec   Finish time
    =====  =========  ===========  =======  ===========  ===========  =========  ===========
    00001   0.020005          522      522        5,632          968     161.05  13-12-2026 02:53:18
      Particles out: 12  (total out: 12)  -  Current np: 5,489

A bare-number line is read as a part only below such a header, with the header's columns.
``RunPARTs.csv`` of v5.4 ends with ``#`` lines explaining its columns; they are skipped.
The run directory may hold fewer part files than the log lists (the real 2D run logs
parts 0..100, its ``data/`` keeps 0..20): the log is a record of the run, not of the
directory.

DualSPHysics v5.4 prints integers with thousands separators (``1,234,567``) in Run.out,
Run.csv and RunPARTs.csv; the files use ``;`` between fields, so a ``,`` inside a number is
always a thousands separator and is removed. The times Run.out prints have 6 decimals;
the bi4 ``TimeStep`` values are exact.

Besides the part lines, ``Run.out`` prints the run's configuration as ``Name=value`` lines
(``Kernel="Wendland"``, ``  Visco=0.000001``, ``Gravity=(0,0,-9.81)``, ``CaseNp=17291434``)
and its end summary as ``Name......: value`` lines (``PART files.......: 501``); both are
kept in :attr:`RunLog.meta` (the same layout in the v5.0 CPU/GPU, v5.2 GPU and v5.4 CPU logs
read here).

``Run.csv`` is one header line and one row. Its ``Configuration`` field is free text built
by the solver and may hold the separator itself (v5.2: ``Shifting(NoFixed;-2;2.75;Full)``),
so the row can have more fields than the header: the fields before ``Configuration`` are
matched from the start of the row, those after it from the end, and what is left between
is ``Configuration``.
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
    "run_out_values",
    "part_times",
]

_INT = r"\d{1,3}(?:,\d{3})+|\d+"
_NUM = r"[-+]?(?:\d{1,3}(?:,\d{3})+|\d+)(?:\.\d*)?(?:[eE][-+]?\d+)?"
_PART0 = re.compile(
    rf"^\s*Part_(\d+)\s+({_INT})\s+(?:\(\s*[\d.]+\s*%\)\s+)?particles successfully stored"
)
_PART = re.compile(
    rf"^\s*Part_(\d+)\s+({_NUM})\s+({_INT})\s+({_INT})(?:\s+({_NUM}))?(?:\s+(.*?))?\s*$"
)
_OUT = re.compile(rf"Particles out:\s*({_INT})(?:\s*\(total(?: out)?:\s*({_INT})\))?")
#: v5.4 part table: its header line, and a row (5-digit part number, no ``Part_``).
_TABLE_HEAD = re.compile(r"^\s*PART\s+PartTime\s")
_ROW54 = re.compile(rf"^\s*(\d+)\s+({_NUM}(?:\s+{_NUM})*)(?:\s+(\d\d-\d\d-\d{{4}}.*?))?\s*$")
#: v5.4 part-table header names -> RunLog column.
_TABLE_COLUMNS = {
    "PartTime": "time",
    "TotalSteps": "total_steps",
    "Steps": "steps",
    "Particles": "np",
    "Cells": "cells",
    "Time/Sec": "run_seconds_per_second",
}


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
    meta : dict
        Run.out only: the configuration and summary values by their printed names
        (``Kernel``, ``Visco``, ``Gravity``, ``CaseNp``, ``PART files``...), see
        :func:`run_out_values`.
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


def _integer_column(path: Path, column: pd.Series, name: str) -> pd.Series:
    """``column`` as nullable integers; a value that is not a whole number names the file."""
    values = pd.to_numeric(column, errors="coerce")
    finite = np.isfinite(values.to_numpy(dtype=float, na_value=0.0))
    bad = (column.notna() & values.isna()) | ~finite | (values.notna() & (values != values.round()))
    if bad.any():
        raise InputError(path, f"column '{name}' has a value that is not a whole number: "
                         f"{column[bad].iloc[0]!r}")  # fmt: skip
    return values.astype("Int64")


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
    columns: list[str] | None = None  # the v5.4 part table's columns, once its header is seen
    for line in _read_text(path).splitlines():
        if _TABLE_HEAD.match(line):
            columns = _table_columns(line)
            continue
        if columns is not None:
            row = _table_row(path, line, columns)
            if row is not None:
                rows.append(row)
                continue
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
    table = _check_table(
        path, rows, "no 'Part_XXXX ...' lines nor a PART table: not a DualSPHysics Run.out"
    )
    for col in ("total_steps", "steps", "np", "cells", "nout", "nout_total"):
        if col in table:
            table[col] = _integer_column(path, table[col], col)
    return RunLog(table=table, source=path, meta=run_out_values(_read_text(path)))


#: ``Name=value`` configuration lines of Run.out (indented ones belong to the line above).
_SETTING = re.compile(r"^\s*([A-Za-z][\w.\-]*)=(.*?)\s*$")
#: ``Name.......: value`` lines of the summary at the end of Run.out.
_SUMMARY = re.compile(r"^([A-Za-z][\w ()\-]*?)\.{2,}:\s*(.*?)\s*$")
_TRIPLE = re.compile(rf"^\(\s*({_NUM})\s*,\s*({_NUM})\s*,\s*({_NUM})\s*\)")
_LEADING_NUMBER = re.compile(rf"^({_NUM})(?:\s|$)")


def _log_value(text: str):
    """Parse one printed value: quoted text, ``(x,y,z)``, True/False, a number or the text.

    A number keeps only its leading token: ``0.028284  (CoefficientH=1; ...)`` is 0.028284,
    ``100871.765625 sec.`` is 100871.765625.
    """
    if len(text) >= 2 and text[0] == text[-1] == '"':
        return text[1:-1]
    if text in ("True", "False"):
        return text == "True"
    m = _TRIPLE.match(text)
    if m:
        return tuple(_to_float(g) for g in m.groups())
    m = _LEADING_NUMBER.match(text)
    if m:
        return _parse_field(m.group(1))
    return text


def run_out_values(text: str) -> dict:
    """The configuration and summary values printed in a ``Run.out``.

    Parameters
    ----------
    text : str
        The log's text.

    Returns
    -------
    dict
        Each ``Name=value`` line (``Kernel`` -> ``"Wendland"``, ``Visco`` -> 1e-06,
        ``Gravity`` -> ``(0.0, 0.0, -9.81)``, ``CaseNp`` -> 17291434, ``KernelH`` ->
        0.005196) and each ``Name.....: value`` summary line (``PART files`` -> 501,
        ``Total Runtime`` -> 100871.765625), the first occurrence of a name kept.
        Numbers lose their thousands separators and trailing units.
    """
    values: dict = {}
    for line in text.splitlines():
        m = _SETTING.match(line) or _SUMMARY.match(line)
        if m and m.group(1).strip() not in values:
            values[m.group(1).strip()] = _log_value(m.group(2))
    return values


def _table_columns(header: str) -> list[str]:
    """RunLog names of a v5.4 part-table header (``PART  PartTime  TotalSteps ...``)."""
    names = re.split(r"\s{2,}", header.strip())
    return [_TABLE_COLUMNS.get(name, name) for name in names[1:] if name != "Finish time"]


def _table_row(path: Path, line: str, columns: list[str]) -> dict | None:
    """One row of the v5.4 part table, or None when ``line`` is not one."""
    m = _ROW54.match(line)
    if not m:
        return None
    fields = m.group(2).split()
    if len(fields) != len(columns) or "time" not in columns:
        return None
    row: dict = {"part": int(m.group(1))}
    for name, text in zip(columns, fields, strict=True):
        row[name] = (
            _to_float(text) if name in ("time", "run_seconds_per_second") else _parse_field(text)
        )
    if m.group(3):
        row["finish"] = m.group(3)
    return row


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
    # v5.4 RunPARTs.csv explains its columns in '#' lines after the rows.
    lines = lines[:1] + [ln for ln in lines[1:] if not ln.lstrip().startswith("#")]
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
    "npsave": "np",
    "nout": "nout",
    "npout": "nout",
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


#: The Run.csv field that is free text and may hold the separator (module docstring).
RUN_CSV_FREE_TEXT = "Configuration"


def read_run_csv(path: str | Path) -> RunSummary:
    """Read the one-row ``Run.csv`` summary (Np, PhysicalTime, PartFiles, PartsOut, Dp, ...).

    A row longer than the header has the separator inside its ``Configuration`` field: the
    fields are matched from both ends of the row and the surplus joined back into
    ``Configuration`` (module docstring). Empty fields (``GPIPS`` of a GPU run) are None.

    Raises
    ------
    InputError
        Not a ``;``-separated header and one value row; a row shorter than the header, or
        longer with no ``Configuration`` field to hold the surplus.
    """
    path = Path(path)
    lines = [ln for ln in _read_text(path).splitlines() if ln.strip()]
    if not lines:
        raise InputError(path, "the file is empty")
    header = [h.strip() for h in _fields(lines[0].lstrip("#"))]
    if len(header) < 2:
        raise InputError(path, "no ';'-separated header line")
    if len(lines) != 2:
        raise InputError(path, f"expected one row of values, found {len(lines) - 1}")
    fields = _fields(lines[1])
    surplus = len(fields) - len(header)
    if surplus < 0 or (surplus > 0 and RUN_CSV_FREE_TEXT not in header):
        raise InputError(
            path,
            f"line 2 has {len(fields)} fields, the header {len(header)}"
            + (f" (and no {RUN_CSV_FREE_TEXT} field to hold the surplus)" if surplus > 0 else ""),
        )
    if surplus:
        k = header.index(RUN_CSV_FREE_TEXT)
        fields[k : k + surplus + 1] = [";".join(fields[k : k + surplus + 1])]
    values = {
        h: (_parse_field(v) if v.strip() else None) for h, v in zip(header, fields, strict=True)
    }
    return RunSummary(values=values, source=path)


def _fields(line: str) -> list[str]:
    """Split a Run.csv line at ``;``, dropping the empty field after a trailing separator."""
    fields = line.split(";")
    if len(fields) > 1 and fields[-1].strip() == "":
        fields = fields[:-1]
    return fields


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
