"""Reader fuzzing over every input format (issue 13 item 7).

Real files of ``/work/shared/dualsphysics`` (through the ``dsph_data`` fixture) and files
the project writes itself (a ``synth`` scene run directory, ASCII and comma-separated
variants) are mutated by a seeded numpy RNG: truncation at a random offset, bit flips,
random byte runs written over or inserted, byte spans deleted, header field edits (counts,
type names, sizes, edge values such as 0, -1, 2^32, 10^20), swapped / duplicated / deleted
lines, NaN / inf text or bytes, empty files. Each mutated copy is written under
``tmp_path`` (the real files are only read) and read in-process by the reader the
pipeline uses for it.

Every case must end in exactly one of two ways:

* *parsed*: the reader returned an object that passes the checks below (a frame with
  finite positions, velocities, density, pressure, mass, positive density and mass, Type
  in 0..3, unique sorted Idp; constants that validate, with finite limits; run logs with
  finite, non-decreasing times, non-negative integers and finite numbers);
* *InputError* (or SettingsError) whose message names the mutated file.

Anything else fails the test: another exception type, a numpy (or any) warning, a case
that takes longer than :data:`CASE_SECONDS`, or a parsed object with an impossible value.
Case ``k`` of seed ``s`` is reproducible on its own: its RNG is
``default_rng([SEED, s, k])``. ``python tests/test_fuzz_readers.py`` prints the outcome
table of docs/reliability.md.
"""

from __future__ import annotations

import logging
import math
import re
import signal
import time
import warnings
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from dsph_post.errors import InputError, SettingsError
from dsph_post.frame import CaseConstants, Frame
from dsph_post.io import bi4, casexml, jbinary, read_frame, runlog
from dsph_post.io.partcsv import write_partcsv
from dsph_post.io.partvtk import write_partvtk

#: The master seed of the fuzzer.
SEED = 20261215
#: A case taking longer than this is a failure (a hang, or a runaway loop).
CASE_SECONDS = 5.0

#: Cases per format (the total is above 10,000).
CASES = {
    "PartVTK binary": 2600,
    "PartVTK ASCII": 1400,
    "PartVTK/solver CSV": 1300,
    "bi4 part": 1700,
    "Part_Head.ibi4": 1100,
    "case XML": 1100,
    "Run.out": 400,
    "Run.csv": 400,
    "RunPARTs.csv": 300,
}

MUTATIONS = (
    "truncate",
    "flip",
    "overwrite",
    "insert",
    "delete",
    "field",
    "lines",
    "nan",
    "empty",
)
#: Relative frequency of each mutation.
MUTATION_P = np.array([3, 3, 2, 2, 1, 5, 2, 3, 0.2])
MUTATION_P = MUTATION_P / MUTATION_P.sum()

_NUMBER = re.compile(rb"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?")
_VTK_HEADER_LINE = re.compile(
    rb"(?m)^(?:# vtk|vtk|ASCII|BINARY|DATASET|POINTS|VERTICES|POINT_DATA|SCALARS|LOOKUP_TABLE|"
    rb"FIELD|[A-Za-z][A-Za-z0-9_.]* \d+ \d+ [a-z_]+)[ -~]*$"
)
_WORD = re.compile(rb"[A-Za-z_][A-Za-z0-9_]*")
_IDENT = re.compile(rb"[A-Za-z_][A-Za-z0-9_]{1,39}")

#: Text that replaces a number in a header field or a data cell.
EDGE_TEXT = (
    b"0",
    b"1",
    b"-1",
    b"2",
    b"4294967295",
    b"4294967296",
    b"99999999999999999999",
    b"-99999999999",
    b"1e308",
    b"1e999",
    b"-1e999",
    b"nan",
    b"NaN",
    b"inf",
    b"-inf",
    b"Infinity",
    b"",
    b" ",
    b"abc",
    b"1.5",
    b"0x10",
    b"3;4",
    b"1,000",
)
#: Words that replace a header word (types, keywords, names) of a text or VTK file.
EDGE_WORDS = (
    b"float",
    b"double",
    b"int",
    b"unsigned_char",
    b"unsigned_int",
    b"short",
    b"bit",
    b"long",
    b"char",
    b"POLYDATA",
    b"UNSTRUCTURED_GRID",
    b"ASCII",
    b"BINARY",
    b"FIELD",
    b"SCALARS",
    b"POINTS",
    b"POINT_DATA",
    b"CELL_DATA",
    b"Idp",
    b"Rhop",
    b"Pos",
    b"Vel",
    b"Type",
    b"Mass",
    b"Press",
    b"Mk",
    b"NULL_ARRAY",
)
#: uint32 values written over a bi4 field.
EDGE_U32 = (0, 1, 2, 3, 7, 11, 12, 22, 23, 99, 0x7FFFFFFF, 0x80000000, 0xFFFFFFFF, 0xFFFFFFFE)
#: Binary NaN / inf patterns (float32 and float64, both byte orders).
EDGE_FLOAT_BYTES = tuple(
    np.array([v], dtype=dt).tobytes()
    for v in (np.nan, np.inf, -np.inf, 1e38, -0.0)
    for dt in ("<f4", ">f4", "<f8", ">f8")
)


@dataclass
class Seed:
    """One file to mutate, how to read it and what to check."""

    fmt: str
    label: str
    filename: str
    data: bytes
    read: Callable[[Path], object]
    check: Callable[[object], None]
    parses: bool | None = True  # the unmutated file parses (False: is refused; None: either)
    weight: float = 1.0
    text_fields: np.ndarray = field(default_factory=lambda: np.empty((0, 2), np.int64))
    word_fields: np.ndarray = field(default_factory=lambda: np.empty((0, 2), np.int64))
    bin_fields: np.ndarray = field(default_factory=lambda: np.empty(0, np.int64))
    binary: bool = False


# ---------------------------------------------------------------------------------------
# checks of what a reader returned
# ---------------------------------------------------------------------------------------


class Impossible(AssertionError):
    """A reader returned an object holding an impossible value."""


def _need(ok: bool, what: str) -> None:
    if not ok:
        raise Impossible(what)


def check_frame(frame: object, time_in_file: bool) -> None:
    """The invariants of a validated frame."""
    _need(isinstance(frame, Frame), f"not a Frame: {type(frame)}")
    n = frame.n
    _need(n > 0, "empty frame")
    for name in ("pos", "vel"):
        arr = getattr(frame, name)
        _need(arr.shape == (n, 3) and arr.dtype == np.float64, f"{name} shape {arr.shape}")
        _need(bool(np.all(np.isfinite(arr))), f"{name} not finite")
    for name in ("rho", "press", "mass"):
        arr = getattr(frame, name)
        _need(arr.shape == (n,), f"{name} shape {arr.shape}")
        _need(bool(np.all(np.isfinite(arr))), f"{name} not finite")
    _need(bool(np.all(frame.rho > 0)), "density not positive")
    _need(bool(np.all(frame.mass > 0)), "mass not positive")
    _need(frame.ptype.shape == (n,) and bool(np.all(frame.ptype <= 3)), "Type outside 0..3")
    _need(frame.idp.dtype == np.uint32 and frame.idp.shape == (n,), "Idp not uint32")
    _need(bool(np.all(np.diff(frame.idp.astype(np.int64)) > 0)), "Idp not unique and sorted")
    if frame.mk is not None:
        _need(frame.mk.shape == (n,), "Mk shape")
    for name, arr in frame.extra.items():
        _need(arr.shape[:1] == (n,), f"extra {name} rows")
    if time_in_file:
        _need(math.isfinite(frame.time) and frame.time >= 0, f"time {frame.time}")
    else:
        _need(math.isnan(frame.time) or (math.isfinite(frame.time) and frame.time >= 0), "time")
    if frame.part is not None:
        _need(frame.part >= 0, f"part {frame.part}")


def check_constants(c: object) -> None:
    """Constants that validate, with finite limits and consistent blocks."""
    _need(isinstance(c, CaseConstants), f"not CaseConstants: {type(c)}")
    c.validated()  # raises InputError, which counts as a failure here (must not happen)
    scalars = (c.h, c.dp, c.b, c.gamma, c.rho0, c.massfluid, c.massbound, c.data2d_posy)
    _need(all(math.isfinite(v) for v in scalars), f"non-finite constant in {scalars}")
    _need(all(math.isfinite(v) for v in c.gravity), f"gravity {c.gravity}")
    for limits in (c.domain_min, c.domain_max):
        if limits is not None:
            _need(all(math.isfinite(v) for v in limits), f"limits {limits}")
    for vec in c.periodic:
        _need(all(math.isfinite(v) for v in vec) and any(vec), f"period {vec}")
    if c.mk_blocks:
        total = sum(b.count for b in c.mk_blocks)
        _need(total == c.casenp, f"mk blocks hold {total}, case {c.casenp}")
    if c.time_out is not None:
        _need(math.isfinite(c.time_out) and c.time_out >= 0, f"TimeOut {c.time_out}")


def _finite_numbers(values, what: str) -> None:
    for v in values:
        if isinstance(v, float | np.floating):
            _need(math.isfinite(v), f"{what}: {v}")


def check_runlog(log: object) -> None:
    """A part table: parts unique and non-negative, times finite and non-decreasing."""
    _need(isinstance(log, runlog.RunLog), f"not a RunLog: {type(log)}")
    t = log.table
    _need(len(t) > 0, "empty table")
    parts = t["part"].to_numpy()
    _need(parts.dtype.kind in "iu" and bool(np.all(parts >= 0)), f"parts {parts.dtype}")
    _need(len(set(parts.tolist())) == len(parts), "duplicate parts")
    times = t["time"].to_numpy(dtype=float)
    _need(bool(np.all(np.isfinite(times))), "time not finite")
    _need(bool(np.all(np.diff(times) >= 0)), "times go backwards")
    for col in ("total_steps", "steps", "np", "nout", "nout_total"):
        if col in t:  # counts (only part and time are used; other text is kept as text)
            vals = [v for v in t[col].dropna().tolist() if not isinstance(v, str)]
            _need(all(v >= 0 for v in vals), f"{col} negative")
    for col in t.columns:
        if t[col].dtype.kind == "f":
            vals = t[col].dropna().to_numpy()
            _need(bool(np.all(np.isfinite(vals))), f"column {col} not finite")
        elif t[col].dtype == object:
            _finite_numbers(t[col].tolist(), f"column {col}")


def check_summary(summary: object) -> None:
    """Run.csv: a dict of values, every number finite."""
    _need(isinstance(summary, runlog.RunSummary), f"not a RunSummary: {type(summary)}")
    _need(len(summary.values) > 0, "no values")
    _finite_numbers(summary.values.values(), "value")


# ---------------------------------------------------------------------------------------
# seeds
# ---------------------------------------------------------------------------------------


def _text_fields(data: bytes, limit: int | None = None) -> np.ndarray:
    region = data if limit is None else data[:limit]
    spans = [m.span() for m in _NUMBER.finditer(region)]
    return np.array(spans, dtype=np.int64).reshape(-1, 2)


def _vtk_fields(data: bytes) -> tuple[np.ndarray, np.ndarray]:
    """Numbers and words inside the header lines of a legacy VTK file (binary or ASCII)."""
    nums, words = [], []
    for line in _VTK_HEADER_LINE.finditer(data):
        base = line.start()
        nums += [(base + a, base + b) for a, b in (m.span() for m in _NUMBER.finditer(line[0]))]
        words += [(base + a, base + b) for a, b in (m.span() for m in _WORD.finditer(line[0]))]
    return (
        np.array(nums, dtype=np.int64).reshape(-1, 2),
        np.array(words, dtype=np.int64).reshape(-1, 2),
    )


def _bi4_fields(data: bytes) -> np.ndarray:
    """Offsets just after every length-prefixed name of a JBinaryData file.

    There sit a value's type code and value, or an array's hide flag, type, count and data
    size: the header fields of the format.
    """
    out = []
    for m in _IDENT.finditer(data):
        a, b = m.span()
        if a >= 4 and int.from_bytes(data[a - 4 : a], "little") == b - a:
            out.append(b)
    return np.array(out, dtype=np.int64)


def _make_seed(fmt: str, label: str, filename: str, data: bytes, read, check, **kw) -> Seed:
    seed = Seed(fmt, label, filename, data, read, check, **kw)
    if fmt.startswith("PartVTK") and fmt != "PartVTK/solver CSV":
        seed.text_fields, seed.word_fields = _vtk_fields(data)
        if fmt == "PartVTK ASCII":
            seed.text_fields = _text_fields(data)
        seed.binary = fmt == "PartVTK binary"
    elif fmt in ("bi4 part", "Part_Head.ibi4"):
        seed.bin_fields = _bi4_fields(data)
        seed.binary = True
    else:
        seed.text_fields = _text_fields(data)
        seed.word_fields = np.array(
            [m.span() for m in _WORD.finditer(data[:4096])], dtype=np.int64
        ).reshape(-1, 2)
    return seed


def _frame_reader(constants: CaseConstants | None):
    return lambda path: read_frame(path, constants)


def _seeds(data_root: Path, synth_root: Path) -> list[Seed]:  # noqa: C901 - a list of files
    """Real files and files the project writes (weights favour the small, fast ones)."""
    from dsph_post.synth.rundir import write_run
    from dsph_post.synth.scenes import scene_hydrostatic, scene_rotation

    seeds: list[Seed] = []
    d = data_root

    def add(fmt, label, path: Path, read, check, **kw):
        seeds.append(_make_seed(fmt, label, path.name, path.read_bytes(), read, check, **kw))

    heads = {
        "v5.0": d / "v5.0-CaseOpenFtMove_out/data/Part_Head.ibi4",
        "v5.0-3d": d / "v5.0-CasePendulum_out-3d/data/Part_Head.ibi4",
        "v5.4-3d": d / "v5.4-CaseDambreak3D_dp0.02_out/data/Part_Head.ibi4",
        "v5.4-slosh": d / "v5.4-CaseSloshingMotion_dp0.004_out/data/Part_Head.ibi4",
    }
    consts = {k: bi4.read_head(p) for k, p in heads.items() if p.is_file()}
    xml2d = casexml.read_case_xml(d / "v5.0-CaseOpenFtMove_out/CaseOpenFtMove.xml")
    xmlslosh = casexml.read_case_xml(
        d / "v5.4-CaseSloshingMotion_dp0.004_out/CaseSloshingMotion.xml"
    )

    # files the project writes: a small synthetic run directory, plus variants
    scene = scene_rotation(dp=0.05, parts=1)
    run = write_run(scene, synth_root / "rot", formats=("vtk", "bi4", "csv"))
    hydro = scene_hydrostatic(dp=0.05, parts=1)
    run3 = write_run(hydro, synth_root / "hyd", formats=("bi4",))
    sc = scene.constants
    frame = scene.frames[0]
    write_partvtk(synth_root / "ascii_0000.vtk", frame, binary=False)
    write_partvtk(
        synth_root / "asciiall_0000.vtk",
        frame,
        arrays=["Idp", "Vel", "Rhop", "Mass", "Press", "Type", "Mk"],
        binary=False,
    )
    write_partvtk(
        synth_root / "all_0000.vtk", frame, arrays=["Vel", "Idp", "Rhop", "Press", "Mass", "Type"]
    )
    write_partcsv(synth_root / "comma_0000.csv", frame, sep=",")
    write_partcsv(synth_root / "solver_0000.csv", frame, summary=False)

    tf = lambda f: check_frame(f, True)  # noqa: E731
    nf = lambda f: check_frame(f, False)  # noqa: E731

    # PartVTK binary
    vb = "PartVTK binary"
    add(
        vb, "synth PartFluid", run / "particles/PartFluid_0000.vtk", _frame_reader(sc), nf, weight=4
    )
    add(vb, "synth every array", synth_root / "all_0000.vtk", _frame_reader(None), nf, weight=4)
    add(vb, "v5.0 PartFluid", d / "v5.0-CaseOpenFtMove_out/particles/PartFluid_0000.vtk",
        _frame_reader(xml2d), nf)  # fmt: skip
    add(vb, "v5.0 vtkAll", d / "v5.0-partvtk-allvars/vtkAll_0050.vtk", _frame_reader(xml2d), nf,
        weight=0.6)  # fmt: skip
    slosh = d / "v5.4-CaseSloshingMotion_dp0.004_out"
    add(vb, "v5.4 PartFluid", slosh / "particles/PartFluid_0000.vtk", _frame_reader(xmlslosh), nf)
    add(vb, "v5.4 PartBound", slosh / "boundary/PartBound_0000.vtk", _frame_reader(xmlslosh), nf)
    extras = d / "v5.4-CaseDambreakVal2D-extras"
    add(vb, "v5.4 gauge", extras / "gauges_vtk/GaugesSWL_Swl_x02_0000.vtk", _frame_reader(None),
        nf, parses=False, weight=0.5)  # fmt: skip
    # the extras have no case XML: types from the Idp ranges of another case (a note)
    add(vb, "v5.4 PartFluidOut", extras / "fluidout_vtk/PartFluidOut_0060.vtk",
        _frame_reader(xmlslosh), nf, weight=0.5)  # fmt: skip

    # PartVTK ASCII
    va = "PartVTK ASCII"
    add(va, "synth default", synth_root / "ascii_0000.vtk", _frame_reader(sc), nf)
    add(va, "synth every array", synth_root / "asciiall_0000.vtk", _frame_reader(None), nf)

    # CSV
    cv = "PartVTK/solver CSV"
    add(cv, "synth ';'", run / "particles/PartFluid_0000.csv", _frame_reader(sc), tf, weight=4)
    add(cv, "synth ','", synth_root / "comma_0000.csv", _frame_reader(sc), tf, weight=3)
    add(cv, "synth solver", synth_root / "solver_0000.csv", _frame_reader(sc), nf, weight=3)
    add(cv, "v5.0 csvFull", d / "v5.0-partvtk-allvars/csvFull_0050.csv", _frame_reader(xml2d), tf,
        weight=0.1)  # fmt: skip
    add(cv, "v5.0 csvComma", d / "v5.0-partvtk-allvars/csvComma_0050.csv", _frame_reader(xml2d),
        tf, weight=0.15)  # fmt: skip
    add(cv, "v5.4 PartFluid", slosh / "csv/PartFluid_0000.csv", _frame_reader(xmlslosh), tf,
        weight=0.4)  # fmt: skip
    add(cv, "v5.4 gauge SWL", extras / "GaugesSWL_Swl_x02.csv", _frame_reader(None), tf,
        parses=False, weight=0.5)  # fmt: skip

    # bi4 parts
    b4 = "bi4 part"
    add(b4, "synth 2D", run / "data/Part_0000.bi4", _frame_reader(sc), tf, weight=4)
    add(b4, "synth 2D hydrostatic", run3 / "data/Part_0000.bi4", _frame_reader(hydro.constants),
        tf, weight=3)  # fmt: skip
    add(b4, "v5.0 2D", d / "v5.0-CaseOpenFtMove_out/data/Part_0000.bi4",
        _frame_reader(consts["v5.0"]), tf)  # fmt: skip
    add(b4, "v5.0 3D", d / "v5.0-CasePendulum_out-3d/data/Part_0000.bi4",
        _frame_reader(consts["v5.0-3d"]), tf)  # fmt: skip
    add(b4, "v5.4 3D", d / "v5.4-CaseDambreak3D_dp0.02_out/data/Part_0000.bi4",
        _frame_reader(consts["v5.4-3d"]), tf, weight=0.5)  # fmt: skip
    add(b4, "v5.4 2D", slosh / "data/Part_0000.bi4", _frame_reader(consts["v5.4-slosh"]), tf)
    add(b4, "v5.2 lone part", d / "v5.2-pydsphtools-files/Part_0000.bi4", _frame_reader(None),
        tf, parses=False, weight=0.5)  # fmt: skip

    # heads
    hd = "Part_Head.ibi4"
    add(hd, "synth", run / "data/Part_Head.ibi4", bi4.read_head, check_constants, weight=2)
    for key, path in heads.items():
        add(hd, key, path, bi4.read_head, check_constants)

    # case XML
    cx = "case XML"
    add(cx, "synth", run / f"{scene.case_name}.xml", casexml.read_case_xml, check_constants,
        weight=2)  # fmt: skip
    for label, path in (
        ("v5.0 2D", d / "v5.0-CaseOpenFtMove_out/CaseOpenFtMove.xml"),
        ("v5.0 3D", d / "v5.0-CasePendulum_out-3d/CasePendulum.xml"),
        ("v5.4 3D", d / "v5.4-CaseDambreak3D_dp0.02_out/CaseDambreak.xml"),
        ("v5.4 2D", slosh / "CaseSloshingMotion.xml"),
    ):
        add(cx, label, path, casexml.read_case_xml, check_constants)
    add(cx, "_Def.xml", d / "cases/CaseSloshingMotion_Def.xml", casexml.read_case_xml,
        check_constants, parses=False, weight=0.5)  # fmt: skip

    # run logs
    ro = "Run.out"
    add(ro, "synth", run / "Run.out", runlog.read_run_out, check_runlog)
    for label, path in (
        ("v5.0 2D", d / "v5.0-CaseOpenFtMove_out/Run.out"),
        ("v5.0 3D", d / "v5.0-CasePendulum_out-3d/Run.out"),
        ("v5.2", d / "v5.2-pydsphtools-files/Run.out"),
        ("v5.4 3D", d / "v5.4-CaseDambreak3D_dp0.02_out/Run.out"),
        ("v5.4 2D", slosh / "Run.out"),
        ("v5.4 val2d", extras / "Run.out"),
    ):
        # the two long logs (58 kB, 54 kB) are slow to read: fewer cases
        weight = 0.3 if label in ("v5.0 3D", "v5.2") else 1.0
        # parses=None: v5.4 part lines ('00001 0.020005 ...') are not read until the v5.4
        # fix of the run-log reader lands (the discovery helper's branch)
        parses = None if label.startswith("v5.4") else True
        add(ro, label, path, runlog.read_run_out, check_runlog, weight=weight, parses=parses)
    rc = "Run.csv"
    add(rc, "synth", run / "Run.csv", runlog.read_run_csv, check_summary)
    for label, path in (
        ("v5.0 2D", d / "v5.0-CaseOpenFtMove_out/Run.csv"),
        ("v5.0 3D", d / "v5.0-CasePendulum_out-3d/Run.csv"),
        ("v5.2", d / "v5.2-pydsphtools-files/Run.csv"),
        ("v5.4 3D", d / "v5.4-CaseDambreak3D_dp0.02_out/Run.csv"),
        ("v5.4 2D", slosh / "Run.csv"),
    ):
        # v5.2: a ';' inside Configuration is refused until the fix of the run-log reader
        # lands (the discovery helper's branch)
        parses = None if label == "v5.2" else True
        add(rc, label, path, runlog.read_run_csv, check_summary, parses=parses)
    rp = "RunPARTs.csv"
    for label, path in (
        ("v5.4 3D", d / "v5.4-CaseDambreak3D_dp0.02_out/RunPARTs.csv"),
        ("v5.4 2D", slosh / "RunPARTs.csv"),
        ("v5.4 val2d", extras / "RunPARTs.csv"),
    ):
        # parses=None: the '#' comment lines at the end are refused until the v5.4 fix
        # of the run-log reader lands (issue 13 / the discovery helper's branch)
        add(rp, label, path, runlog.read_runparts_csv, check_runlog, parses=None)
        # its header and first 16 rows without the comment lines: the reader takes these
        # today (and a short table is fast to read)
        rows = [ln for ln in path.read_bytes().split(b"\n") if not ln.startswith(b"#")]
        table_only = b"\n".join(rows[:17]) + b"\n"
        seeds.append(
            _make_seed(
                rp,
                f"{label} rows only",
                "RunPARTs.csv",
                table_only,
                runlog.read_runparts_csv,
                check_runlog,
            )  # fmt: skip
        )
    return seeds


# ---------------------------------------------------------------------------------------
# mutations
# ---------------------------------------------------------------------------------------


def _pick(rng: np.random.Generator, seq):
    return seq[int(rng.integers(len(seq)))]


def _replace(data: bytes, a: int, b: int, new: bytes) -> bytes:
    return data[:a] + new + data[b:]


def _lines_mutation(rng: np.random.Generator, data: bytes) -> bytes:
    lines = data.split(b"\n")
    if len(lines) < 2:
        return data + b"\n" + data
    # most edits near the top (headers), some anywhere
    top = min(len(lines), 12)
    hi = top if rng.random() < 0.6 else len(lines)
    i, j = int(rng.integers(hi)), int(rng.integers(hi))
    op = int(rng.integers(3))
    if op == 0:
        lines[i], lines[j] = lines[j], lines[i]
    elif op == 1:
        lines.insert(j, lines[i])
    else:
        del lines[i]
    return b"\n".join(lines)


def mutate(rng: np.random.Generator, seed: Seed) -> tuple[str, bytes]:
    """One mutated copy of ``seed.data`` and the name of the mutation."""
    data = seed.data
    kind = MUTATIONS[int(rng.choice(len(MUTATIONS), p=MUTATION_P))]
    n = len(data)
    if kind == "empty":
        return kind, _pick(rng, (b"", b"\n", b" \n\n", b"\0" * 64))
    if kind == "truncate":
        # half the cuts near the start (headers), half anywhere
        cut = int(rng.integers(min(n, 2048))) if rng.random() < 0.5 else int(rng.integers(n))
        return kind, data[:cut]
    if kind == "flip":
        buf = bytearray(data)
        for _ in range(int(rng.integers(1, 9))):
            pos = int(rng.integers(min(n, 4096))) if rng.random() < 0.5 else int(rng.integers(n))
            buf[pos] ^= 1 << int(rng.integers(8))
        return kind, bytes(buf)
    if kind in ("overwrite", "insert"):
        run = rng.integers(0, 256, size=int(rng.integers(1, 65)), dtype=np.uint8).tobytes()
        if rng.random() < 0.3:
            run = bytes([int(rng.integers(256))]) * len(run)
        pos = int(rng.integers(min(n, 4096))) if rng.random() < 0.5 else int(rng.integers(n))
        end = pos + (len(run) if kind == "overwrite" else 0)
        return kind, _replace(data, pos, min(end, n), run)
    if kind == "delete":
        pos = int(rng.integers(n))
        return kind, _replace(data, pos, min(n, pos + int(rng.integers(1, 257))), b"")
    if kind == "lines":
        return kind, _lines_mutation(rng, data)
    if kind == "nan":
        if seed.binary:
            pattern = _pick(rng, EDGE_FLOAT_BYTES)
            pos = int(rng.integers(max(n - len(pattern), 1)))
            pos -= pos % len(pattern) if rng.random() < 0.5 else 0
            return kind, _replace(data, pos, pos + len(pattern), pattern)
        if len(seed.text_fields):
            a, b = seed.text_fields[int(rng.integers(len(seed.text_fields)))]
            text = _pick(rng, (b"nan", b"NaN", b"inf", b"-inf", b"Infinity", b"1e999", b"-nan"))
            return kind, _replace(data, int(a), int(b), text)
        kind = "field"
    # header field edits
    if seed.bin_fields.size and seed.binary:
        base = int(seed.bin_fields[int(rng.integers(seed.bin_fields.size))])
        pos = base + 4 * int(rng.integers(5))
        if rng.random() < 0.25:
            new = _pick(rng, EDGE_FLOAT_BYTES)
        else:
            value = _pick(rng, EDGE_U32) if rng.random() < 0.8 else int(rng.integers(2**32))
            if rng.random() < 0.1:
                value = n + int(rng.integers(-8, 9)) % (2**32)
            new = int(value % 2**32).to_bytes(4, "little")
        return "field", _replace(data, pos, min(n, pos + len(new)), new)
    use_word = seed.word_fields.size and (not seed.text_fields.size or rng.random() < 0.3)
    if use_word:
        a, b = seed.word_fields[int(rng.integers(len(seed.word_fields)))]
        return "field", _replace(data, int(a), int(b), _pick(rng, EDGE_WORDS))
    if seed.text_fields.size:
        fields = seed.text_fields
        # mostly the header fields (first 40 numbers), sometimes any number
        k = int(rng.integers(min(len(fields), 40))) if rng.random() < 0.6 else None
        a, b = fields[k if k is not None else int(rng.integers(len(fields)))]
        return "field", _replace(data, int(a), int(b), _pick(rng, EDGE_TEXT))
    return "truncate", data[: int(rng.integers(n))]


# ---------------------------------------------------------------------------------------
# the loop
# ---------------------------------------------------------------------------------------


class CaseTimeout(BaseException):
    """Raised by the alarm when one case runs longer than CASE_SECONDS."""


def _alarm(signum, frame):
    raise CaseTimeout


@dataclass
class Outcome:
    """Counts per format and the failures found."""

    counts: dict[str, Counter] = field(default_factory=dict)
    failures: list[str] = field(default_factory=list)
    slowest: float = 0.0
    seed_seconds: dict[str, tuple[int, float]] = field(default_factory=dict)
    seconds: float = 0.0


def run_case(seed: Seed, data: bytes, path: Path) -> tuple[str, str]:
    """Write ``data`` to ``path``, read it, check it: (outcome, detail)."""
    # A new file each time: truncating a file that holds data makes ext4 flush it (slow).
    path.unlink(missing_ok=True)
    path.write_bytes(data)
    try:
        result = seed.read(path)
    except (InputError, SettingsError) as exc:
        if str(path) not in str(exc):
            return "failure", f"{type(exc).__name__} not naming the file: {exc}"
        return "error", ""
    except CaseTimeout:
        return "failure", f"took longer than {CASE_SECONDS} s"
    except Exception as exc:  # noqa: BLE001 - any other exception is the failure we look for
        return "failure", f"{type(exc).__name__}: {exc}"[:300]
    try:
        seed.check(result)
    except Impossible as exc:
        return "failure", f"parsed with an impossible value: {exc}"
    except (InputError, SettingsError) as exc:
        return "failure", f"parsed, but the object does not validate: {exc}"
    return "parsed", ""


def fuzz(seeds: list[Seed], workdir: Path, cases: dict[str, int] = CASES) -> Outcome:
    """Run every case; count outcomes per format."""
    out = Outcome()
    start = time.perf_counter()
    old = signal.signal(signal.SIGALRM, _alarm)
    # The notes of build_frame (Idp beyond the case, 2D y not constant) stay in frame.notes;
    # logging thousands of them only costs time here.
    logger = logging.getLogger("dsph_post")
    level = logger.level
    logger.setLevel(logging.ERROR)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            for fmt, total in cases.items():
                group = [(i, s) for i, s in enumerate(seeds) if s.fmt == fmt]
                weights = np.array([s.weight for _, s in group], dtype=float)
                share = np.floor(total * weights / weights.sum()).astype(int)
                share[np.argmax(weights)] += total - share.sum()
                counts = out.counts.setdefault(fmt, Counter())
                for (index, seed), ncases in zip(group, share, strict=True):
                    t_seed = time.perf_counter()
                    folder = workdir / f"s{index:02d}"
                    folder.mkdir(exist_ok=True)
                    path = folder / seed.filename
                    for k in range(ncases):
                        rng = np.random.default_rng([SEED, index, k])
                        kind, data = mutate(rng, seed)
                        t0 = time.perf_counter()
                        signal.setitimer(signal.ITIMER_REAL, CASE_SECONDS)
                        try:
                            outcome, detail = run_case(seed, data, path)
                        finally:
                            signal.setitimer(signal.ITIMER_REAL, 0)
                        out.slowest = max(out.slowest, time.perf_counter() - t0)
                        counts[outcome] += 1
                        counts[f"{outcome}:{kind}"] += 1
                        if outcome == "failure":
                            out.failures.append(
                                f"{fmt} / {seed.label} case {k} (seed index {index}, {kind}): "
                                f"{detail}"
                            )
                    out.seed_seconds[f"{fmt} / {seed.label}"] = (
                        ncases,
                        time.perf_counter() - t_seed,
                    )
    finally:
        signal.signal(signal.SIGALRM, old)
        logger.setLevel(level)
    out.seconds = time.perf_counter() - start
    return out


def table(out: Outcome) -> str:
    """The markdown table of docs/reliability.md."""
    rows = [
        "| format | cases | parsed (valid) | InputError naming the file | failures |",
        "|---|---:|---:|---:|---:|",
    ]
    total = Counter()
    for fmt, c in out.counts.items():
        n = c["parsed"] + c["error"] + c["failure"]
        rows.append(f"| {fmt} | {n:,} | {c['parsed']:,} | {c['error']:,} | {c['failure']:,} |")
        total.update({"n": n, "parsed": c["parsed"], "error": c["error"], "f": c["failure"]})
    rows.append(
        f"| **all** | **{total['n']:,}** | **{total['parsed']:,}** | **{total['error']:,}** "
        f"| **{total['f']:,}** |"
    )
    return "\n".join(rows)


def mutation_table(out: Outcome) -> str:
    """Outcomes per mutation, over every format."""
    total = Counter()
    for c in out.counts.values():
        total.update({k: v for k, v in c.items() if ":" in k})
    rows = ["| mutation | parsed (valid) | InputError | failures |", "|---|---:|---:|---:|"]
    for kind in MUTATIONS:
        rows.append(
            f"| {kind} | {total[f'parsed:{kind}']:,} | {total[f'error:{kind}']:,} "
            f"| {total[f'failure:{kind}']:,} |"
        )
    return "\n".join(rows)


# ---------------------------------------------------------------------------------------
# tests
# ---------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def seeds(dsph_data: Path, tmp_path_factory) -> list[Seed]:
    return _seeds(dsph_data, tmp_path_factory.mktemp("synth"))


def test_every_format_has_seeds_that_parse_unmutated(seeds: list[Seed], tmp_path: Path):
    """The fuzzer starts from files that read (or, for the non-parts, that are refused)."""
    assert {s.fmt for s in seeds} == set(CASES)
    for i, seed in enumerate(seeds):
        outcome, detail = run_case(seed, seed.data, tmp_path / f"{i}_{seed.filename}")
        expected = {True: {"parsed"}, False: {"error"}, None: {"parsed", "error"}}[seed.parses]
        assert outcome in expected, (seed.fmt, seed.label, outcome, detail)
        if seed.binary or seed.fmt.startswith("PartVTK "):
            assert seed.text_fields.size or seed.bin_fields.size, (seed.label, "no fields")


@pytest.mark.slow
def test_fuzz_every_reader(seeds: list[Seed], tmp_path: Path):
    """At least 10,000 mutated files: each parses into a valid object or names the file."""
    out = fuzz(seeds, tmp_path)
    total = sum(c["parsed"] + c["error"] + c["failure"] for c in out.counts.values())
    assert total >= 10_000
    for fmt, c in out.counts.items():
        # the mutations must reach both outcomes, or the fuzzer tests nothing; a text log
        # with a damaged line is still a log (its other lines are read), so fewer errors
        n = CASES[fmt]
        least = 0.1 if fmt in ("Run.out", "Run.csv", "RunPARTs.csv") else 0.3
        assert c["error"] > least * n and c["parsed"] > 0.02 * n, (fmt, c)
    assert out.slowest < CASE_SECONDS
    assert not out.failures, f"{len(out.failures)} failure(s):\n" + "\n".join(out.failures[:40])


def test_the_mutations_are_reproducible(seeds: list[Seed]):
    """Case k of seed s is the same bytes whenever it is made."""
    for index in (0, len(seeds) - 1):
        a = [mutate(np.random.default_rng([SEED, index, k]), seeds[index]) for k in range(50)]
        b = [mutate(np.random.default_rng([SEED, index, k]), seeds[index]) for k in range(50)]
        assert a == b
        assert len({data for _, data in a}) > 40  # and the cases differ


if __name__ == "__main__":  # the table of docs/reliability.md
    import sys
    import tempfile

    sys.path.insert(0, str(Path(__file__).parent))
    from conftest import data_dir

    with tempfile.TemporaryDirectory() as tmp:
        result = fuzz(_seeds(data_dir(), Path(tmp) / "synth"), Path(tmp))
    print(table(result))
    print()
    print(mutation_table(result))
    print(f"\n{result.seconds:.1f} s, slowest case {result.slowest * 1000:.0f} ms")
    for key, (ncases, secs) in result.seed_seconds.items():
        print(f"{key:45s} {ncases:5d} cases {secs:6.2f} s")
    for line in result.failures[:60]:
        print(line)
    print(f"{len(result.failures)} failure(s)")


# ---------------------------------------------------------------------------------------
# the fuzzer's findings, one deterministic case each
# ---------------------------------------------------------------------------------------


def _after_name(data: bytes, name: bytes) -> int:
    """Offset just after the length-prefixed ``name`` of a JBinaryData file."""
    at = data.index(len(name).to_bytes(4, "little") + name)
    return at + 4 + len(name)


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    from dsph_post.synth.rundir import write_run
    from dsph_post.synth.scenes import scene_rotation

    scene = scene_rotation(dp=0.05, parts=2)
    root = write_run(scene, tmp_path_factory.mktemp("finds") / "rot", formats=("vtk", "bi4"))
    return root, scene


def _expect_error(path: Path, data: bytes, read, match: str) -> None:
    path.write_bytes(data)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(InputError, match=match) as info:
            read(path)
    assert str(path) in str(info.value)


def test_signalling_nan_in_float32_positions(small_run, tmp_path: Path):
    root, scene = small_run
    data = bytearray((root / "data/Part_0000.bi4").read_bytes())
    at = _after_name(bytes(data), b"Pos") + 16  # hide, type, count, size, then the data
    data[at : at + 4] = (0x7F800001).to_bytes(4, "little")  # a float32 signalling NaN
    _expect_error(
        tmp_path / "Part_0000.bi4", bytes(data), _frame_reader(scene.constants), "NaN or inf"
    )


def test_negative_bi4_time(small_run, tmp_path: Path):
    root, scene = small_run
    data = bytearray((root / "data/Part_0000.bi4").read_bytes())
    at = _after_name(bytes(data), b"TimeStep")
    assert int.from_bytes(data[at : at + 4], "little") == jbinary.T_DOUBLE
    data[at + 4 : at + 12] = np.array([-0.5], "<f8").tobytes()
    _expect_error(
        tmp_path / "Part_0000.bi4", bytes(data), _frame_reader(scene.constants), "TimeStep"
    )


@pytest.mark.parametrize("name", [b"CasePosMin", b"CasePosMax", b"Data2dPosY"])
def test_nan_limits_in_the_head(name, small_run, tmp_path: Path):
    root, _ = small_run
    data = bytearray((root / "data/Part_Head.ibi4").read_bytes())
    at = _after_name(bytes(data), name) + 4
    data[at : at + 8] = np.array([np.nan], "<f8").tobytes()
    _expect_error(tmp_path / "Part_Head.ibi4", bytes(data), bi4.read_head, name.decode())


def test_ascii_vtk_float_beyond_float32_and_huge_count(small_run, tmp_path: Path):
    root, scene = small_run
    path = tmp_path / "ascii_0000.vtk"
    write_partvtk(path, scene.frames[0], binary=False)
    text = path.read_bytes()
    rho = text.index(b"Rhop 1 ")
    line_end = text.index(b"\n", rho) + 1
    big = text[:line_end] + b"1e308" + text[text.index(b"\n", line_end) :]
    _expect_error(path, big, _frame_reader(scene.constants), "beyond the range of float32")
    n = scene.frames[0].n
    huge = text.replace(f"POINTS {n} float".encode(), b"POINTS 99999999999999999999 float")
    _expect_error(path, huge, _frame_reader(scene.constants), "truncated")


@pytest.mark.parametrize("value", ["nan", "inf", "-1"])
def test_csv_time_must_be_a_time(value, small_run, tmp_path: Path):
    root, scene = small_run
    path = tmp_path / "PartFluid_0000.csv"
    write_partcsv(path, scene.frames[0])
    lines = path.read_bytes().split(b"\n")
    cells = lines[1].split(b";")
    lines[1] = b";".join([value.encode(), *cells[1:]])
    _expect_error(path, b"\n".join(lines), _frame_reader(scene.constants), "TimeStep")


def test_xml_with_an_unknown_encoding(small_run, tmp_path: Path):
    root, scene = small_run
    data = (root / f"{scene.case_name}.xml").read_bytes().replace(b"UTF-8", b"UTV-8", 1)
    _expect_error(tmp_path / "Case.xml", data, casexml.read_case_xml, "not valid XML")


def test_run_logs_with_an_infinite_number(small_run, tmp_path: Path):
    root, _ = small_run
    out = (root / "Run.out").read_text().splitlines()
    k = next(i for i, ln in enumerate(out) if re.match(r"\s*Part_0001\s", ln))
    fields = out[k].split()
    fields[4] = "1e999"  # run seconds per simulated second
    out[k] = "  ".join(fields)
    _expect_error(tmp_path / "Run.out", "\n".join(out).encode(), runlog.read_run_out, "finite")
    csv = (root / "Run.csv").read_text().splitlines()
    values = csv[1].split(";")
    i = next(j for j, v in enumerate(values) if re.fullmatch(r"[-+]?\d+\.\d+", v.strip()))
    values[i] = "1e999"
    path = tmp_path / "Run.csv"
    path.write_text("\n".join([csv[0], ";".join(values)]))
    summary = runlog.read_run_csv(path)
    assert list(summary.values.values())[i] == "1e999"  # text, not inf
