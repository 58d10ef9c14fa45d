"""DualSPHysics run logs: ``Run.out``, ``Run.csv`` and (v5.4) ``RunPARTs.csv``.

All three give tables (pandas DataFrames) with one row per saved part (``Run.out``,
``RunPARTs.csv``) or per run (``Run.csv``), so a run directory can be checked against the
parts on disk. DualSPHysics v5.4 prints integers with thousands separators
(``1,234,567``) in these files; with the ``;`` column separator they are read as integers.

``Run.out`` part lines (``JSph::SaveData``), one per saved part after the column header
``PART  PartTime  TotalSteps  Steps  Time/Sec  Finish time``::

    Part_0000        7701 particles successfully stored
    Part_0001      0.010019           110      110      26.96  28-07-2020 12:59:48

A line ``Particles out: n (total: m)`` after a part line, when the solver printed one, gives
that part's ``nout`` / ``nout_total``. ``Run.out`` may list more parts than a (trimmed) run
directory holds; compare with the ``Part_XXXX.bi4`` files present.
"""

from __future__ import annotations

import csv
import io
import re
from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import InputError

__all__ = ["read_run_out", "read_runparts_csv", "read_run_csv"]

_INT = r"\d{1,3}(?:,\d{3})+|\d+"
_FLOAT = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
_PART_FIRST = re.compile(rf"^Part_(\d+)\s+({_INT})\s+particles successfully stored\s*$")
_PART_LINE = re.compile(
    rf"^Part_(\d+)\s+({_FLOAT})\s+({_INT})\s+({_INT})\s+({_FLOAT}|-+|inf|nan)\s*(.*?)\s*$"
)
_PARTS_OUT = re.compile(rf"Particles out:\s*({_INT})\s*\(total:\s*({_INT})\)", re.IGNORECASE)


def _intval(text: str) -> int:
    return int(text.replace(",", ""))


def _read_text(path: Path) -> str:
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise InputError(path, f"cannot read: {exc.strerror or exc}") from exc
    if b"\x00" in raw:
        raise InputError(path, "binary data in a text log")
    return raw.decode("utf-8", errors="replace")


def read_run_out(path: str | Path) -> pd.DataFrame:
    """Per-part table from a DualSPHysics ``Run.out``.

    Returns
    -------
    pandas.DataFrame
        Columns ``part`` (int), ``time`` (physical time [s], 0 for part 0),
        ``total_steps``, ``steps`` (steps since the previous part), ``seconds_per_part``
        (the ``Time/Sec`` column; NaN for part 0), ``finish`` (text), ``np`` (particles
        stored, part 0 only, else -1), ``nout`` and ``nout_total`` (-1 when not printed).
        ``attrs['path']`` is the file.

    Raises
    ------
    InputError
        Unreadable file, no part lines, a ``Part_`` line in neither format, part numbers
        that repeat or go backwards.
    """
    path = Path(path)
    text = _read_text(path)
    rows: list[dict] = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        s = line.strip()
        m_out = _PARTS_OUT.search(s)
        if m_out and rows and not s.startswith("Part_"):
            rows[-1]["nout"] = _intval(m_out.group(1))
            rows[-1]["nout_total"] = _intval(m_out.group(2))
            continue
        if not s.startswith("Part_") or not s[5:6].isdigit():
            continue
        m0 = _PART_FIRST.match(s)
        m = _PART_LINE.match(s) if m0 is None else None
        if m0 is not None:
            row = dict(
                part=int(m0.group(1)),
                time=0.0,
                total_steps=0,
                steps=0,
                seconds_per_part=float("nan"),
                finish="",
                np=_intval(m0.group(2)),
            )
        elif m is not None:
            tsec = m.group(5)
            row = dict(
                part=int(m.group(1)),
                time=float(m.group(2)),
                total_steps=_intval(m.group(3)),
                steps=_intval(m.group(4)),
                seconds_per_part=float(tsec) if re.fullmatch(_FLOAT, tsec) else float("nan"),
                finish=m.group(6),
                np=-1,
            )
        else:
            raise InputError(path, f"line {lineno}: unrecognised part line {s[:80]!r}")
        row.setdefault("nout", -1)
        row.setdefault("nout_total", -1)
        if rows and row["part"] <= rows[-1]["part"]:
            raise InputError(
                path,
                f"line {lineno}: Part_{row['part']:04d} after Part_{rows[-1]['part']:04d} "
                "(part numbers must increase)",
            )
        rows.append(row)
    if not rows:
        raise InputError(path, "no 'Part_XXXX' lines: not a DualSPHysics Run.out")
    df = pd.DataFrame(rows)
    df = df.astype(
        {
            "part": np.int64,
            "total_steps": np.int64,
            "steps": np.int64,
            "np": np.int64,
            "nout": np.int64,
            "nout_total": np.int64,
        }
    )
    df.attrs["path"] = str(path)
    return df


def _read_table(path: Path, text: str, header_at: int) -> pd.DataFrame:
    lines = text.splitlines()
    header = lines[header_at].lstrip("#").lstrip("/").strip()
    sep = ";" if header.count(";") >= header.count(",") else ","
    body = "\n".join([header, *[ln for ln in lines[header_at + 1 :] if ln.strip()]])
    try:
        df = pd.read_csv(
            io.StringIO(body),
            sep=sep,
            thousands="," if sep == ";" else None,
            quoting=csv.QUOTE_NONE,
            dtype=str,
            keep_default_na=False,
            skipinitialspace=True,
        )
    except (pd.errors.ParserError, ValueError) as exc:
        raise InputError(path, f"malformed table: {exc}") from None
    df = df.loc[:, [c for c in df.columns if c.strip() and not c.startswith("Unnamed:")]]
    df.columns = [c.strip() for c in df.columns]
    for col in df.columns:
        df[col] = _convert(df[col], sep)
    return df


def _convert(col: pd.Series, sep: str) -> pd.Series:
    s = col.str.strip()
    ints = s.str.replace(",", "", regex=False) if sep == ";" else s
    if len(s) and ints.str.fullmatch(r"[-+]?\d+").all():
        if sep == ";" and not s.str.fullmatch(rf"[-+]?(?:{_INT})").all():
            return s  # commas in the wrong places: not a number, keep the text
        return ints.astype(np.int64)
    num = pd.to_numeric(s, errors="coerce")
    if len(s) and num.notna().all():
        return num.astype(np.float64)
    return s


def read_runparts_csv(path: str | Path) -> pd.DataFrame:
    """Per-part table from v5.4's ``RunPARTs.csv``.

    The header row is the first whose first field is ``Part``; every column is kept under
    its own name (``TimeStep [s]``, ``Steps``, ``Np``, ...) as int, float or text, integers
    with thousands separators converted. Three normalised columns are added when their
    source exists: ``part`` (from ``Part``), ``time`` (the first column whose name starts
    with ``TimeStep`` or ``PartTime`` or ``Time``), ``steps`` (from ``Steps``).

    Raises
    ------
    InputError
        No ``Part`` header, a malformed table, non-integer part numbers.
    """
    path = Path(path)
    text = _read_text(path)
    lines = text.splitlines()
    header_at = None
    for i, ln in enumerate(lines):
        first = re.split(r"[;,]", ln.lstrip("#").lstrip("/").strip(), maxsplit=1)[0].strip()
        if first.lower() == "part":
            header_at = i
            break
    if header_at is None:
        raise InputError(path, "no header row starting with 'Part': not a RunPARTs.csv")
    df = _read_table(path, text, header_at)
    if df.empty:
        raise InputError(path, "the table has a header and no rows")
    part_col = next(c for c in df.columns if c.lower() == "part")
    if df[part_col].dtype.kind not in "iu":
        raise InputError(path, f"column '{part_col}' holds non-integer part numbers")
    df["part"] = df[part_col]
    tcol = next(
        (c for c in df.columns if c.split(" ")[0] in ("TimeStep", "PartTime", "Time")), None
    )
    if tcol is not None:
        if df[tcol].dtype.kind not in "fiu":
            raise InputError(path, f"column '{tcol}' holds non-numeric times")
        df["time"] = df[tcol].astype(np.float64)
    if "Steps" in df.columns:
        df["steps"] = df["Steps"]
    df.attrs["path"] = str(path)
    return df


def read_run_csv(path: str | Path) -> pd.DataFrame:
    """Read the run summary ``Run.csv``: a ``#RunName;...`` header and one row per run.

    Columns keep DualSPHysics's names (``Np``, ``Steps``, ``PhysicalTime``, ``PartFiles``,
    ``PartsOut``, ``Nbound``, ``Nfixed``, ``Dp``, ``H``, ...), converted to int / float
    where every row is numeric (thousands separators removed).

    Raises
    ------
    InputError
        No ``RunName`` header, a malformed table, or no rows.
    """
    path = Path(path)
    text = _read_text(path)
    lines = text.splitlines()
    header_at = next(
        (i for i, ln in enumerate(lines) if ln.lstrip("#").strip().startswith("RunName")), None
    )
    if header_at is None:
        raise InputError(path, "no '#RunName;...' header: not a DualSPHysics Run.csv")
    df = _read_table(path, text, header_at)
    if df.empty:
        raise InputError(path, "the table has a header and no rows")
    df.attrs["path"] = str(path)
    return df
