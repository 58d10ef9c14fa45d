"""Run-directory discovery: which parts exist, in which formats, at which physical times.

A user points dsph-post at one of:

- the solver's ``<Case>_out/`` directory (``<Case>.xml``, ``Run.out``, ``data/Part_XXXX.bi4``,
  ``data/Part_Head.ibi4``, and often PartVTK output in a sub-folder such as ``particles/``);
- a folder of PartVTK / CSV part files (``PartFluid_0000.vtk`` ...), with or without the
  case XML beside it or in its parent;
- a single part file.

**Which files are used.** Part files form *series*: files in one folder whose names are
``<prefix>_NNNN.<ext>`` with the same prefix and extension. The primary series is, in this
order: the one the user asked for (``source``), else the bi4 series (it has every particle
type, so walls and bodies take part as neighbours, and it stores the physical time), else the
PartVTK series with the most particles (``PartAll`` before ``PartFluid``), else a CSV series.
Extra arrays that only a secondary series has (PartVTK's ``Vor``, ``Ace``, ``Press``...) are
merged into the primary frame by Idp when ``merge_extra`` is on and the positions agree.
Parts that only a secondary series has (bi4 every 10th part, PartVTK every part) are not
read; :meth:`RunDir.secondary_only` names them and the option that includes them.

**Only particle files form series.** A real run directory also holds numbered files that
are not particle parts: gauge and MeasureTool output (``gauges_vtk/GaugesSWL_*_0000.vtk``,
one point, no particle arrays), IsoSurface and FlowSurface meshes, PartVTKOut's excluded
particles (``PartFluidOut_0060.vtk``). They are recognised by name (:data:`NOT_PARTICLE_NAMES`)
or by content (a VTK file with no ``POINT_DATA``, a CSV without particle columns, a bi4 that
is not ``JPartDataBi4``), listed in :attr:`RunDir.not_parts` with the reason, and never
read. A series is judged on up to three of its files, so one damaged file of a real series
still fails its part alone.

**Constants** come from ``--case`` when given, else the case XML (it has everything, the mk
blocks too), else ``Part_Head.ibi4`` (no kernel, no floating masses), else a bi4 part itself
(no kernel, viscosity, gravity or mk blocks); what the source lacks keeps DualSPHysics's
default and is named in one warning (:func:`assumed_warning`); constants that disagree with
those the run's own bi4 part or head stores are refused (:mod:`.crosscheck`). **Times**
come from the part file (bi4), else ``Run.out`` / ``RunPARTs.csv``, else ``TimeOut`` times
the part number (with a warning), else NaN.
"""

from __future__ import annotations

import bisect
import logging
import re
import stat
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..frame import FLUID, CaseConstants, Frame, build_frame
from . import format_for_suffix, format_named, part_formats, read_raw, reader_for
from .formats import PartFormat

log = logging.getLogger(__name__)

PART_NAME = re.compile(r"^(?P<prefix>.*?)_?(?P<num>\d{4,})$")
#: Files that look like parts by name but are not.
#: The largest part number a file name may give: a ``.vtp`` holds its part in an Int32
#: field (``PartNumber``), and DualSPHysics numbers its parts far below it.
MAX_PART = 2**31 - 1

NOT_PARTS = re.compile(r"^(Part_Head|PartInfo|PartOut_\d+|Run|RunPARTs|CfgInit_.*)$", re.I)
#: Series prefixes of DualSPHysics outputs that are numbered like parts but hold no
#: particle parts, with what they are.
NOT_PARTICLE_NAMES = (
    (re.compile(r"^Gauges?", re.I), "gauge output (MeasureTool / gauges)"),
    (re.compile(r"^Measure", re.I), "MeasureTool output"),
    (re.compile(r"^(Iso)?Surface|^IsoSurface|^FlowSurface|^Slices?", re.I), "a surface mesh"),
    (re.compile(r"FluidOut$|^PartOut", re.I), "excluded particles (PartVTKOut), not a part"),
)
#: Positions of the same particle in two files of one part may differ by float32 rounding.
MERGE_POS_TOL = 1e-5


@dataclass
class Series:
    """Part files of one format and name prefix in one folder."""

    folder: Path
    prefix: str
    fmt: str
    files: dict[int, Path]
    note: str = ""  # why the files are not particle parts ("" for a particle series)

    @property
    def format(self) -> PartFormat:
        """The format object of :attr:`fmt` (:func:`dsph_post.io.part_formats`)."""
        return format_named(self.fmt)

    @property
    def label(self) -> str:
        """A short name for messages: ``data/Part_*.bi4``."""
        ext = next(iter(self.files.values())).suffix
        return f"{self.folder.name}/{self.prefix}*{ext}"


@dataclass
class PartEntry:
    """One part of the run: its number, physical time and the file that provides it."""

    number: int
    time: float
    path: Path
    time_source: str
    secondary: list[Path] = field(default_factory=list)
    problem: str = ""  # set when discovery already knows the part cannot be used


def parse_parts(spec: str, last: int) -> tuple[list[tuple[int, int]], list[tuple[int, int]]]:
    """A ``--parts`` spec (``3``, ``2-7``, ``5-``, ``0,4,9``) as closed intervals.

    Returns every interval asked for (an open end runs to ``last``) and those named
    explicitly (a number or a closed range). A range is never expanded, so a huge one costs
    nothing (``--parts 0-100000000`` on 21 parts once took 6 GB). A chunk that cannot be
    read and a reversed range (``7-2``) are :class:`InputError`.
    """
    wanted: list[tuple[int, int]] = []
    explicit: list[tuple[int, int]] = []
    for chunk in spec.split(","):
        chunk = chunk.strip()
        m = re.fullmatch(r"(\d+)?\s*-\s*(\d+)?|(\d+)", chunk)
        if not m:
            raise InputError(None, f"--parts: cannot read '{chunk}' (use 3, 2-7, 5- or 0,4,9)")
        if m.group(3) is not None:
            one = int(m.group(3))
            wanted.append((one, one))
            explicit.append((one, one))
            continue
        lo = int(m.group(1)) if m.group(1) else 0
        hi = int(m.group(2)) if m.group(2) else last
        if m.group(1) and m.group(2) and lo > hi:
            raise InputError(
                None, f"--parts: '{chunk}' is a reversed range (did you mean {hi}-{lo}?)"
            )
        wanted.append((lo, hi))
        if m.group(1) and m.group(2):
            explicit.append((lo, hi))
    return wanted, explicit


def in_parts(number: int, intervals: list[tuple[int, int]]) -> bool:
    """Whether part ``number`` lies in one of the closed ``intervals``."""
    return any(lo <= number <= hi for lo, hi in intervals)


class NumberRanges(Sequence):
    """Sorted integers held as closed intervals: a sequence whose cost is not its length.

    The gaps in a run's numbering (:attr:`RunDir.gaps`): ``Part_0000`` beside
    ``Part_123456789`` leaves 123,456,788 of them, which as a list took minutes and
    gigabytes. Compares equal to a list of the same numbers; ``str`` gives ``2-7, 9``.
    """

    def __init__(self, intervals: list[tuple[int, int]]):
        self.intervals = [(int(lo), int(hi)) for lo, hi in intervals]
        self._starts = [0]  # index of each interval's first number
        for lo, hi in self.intervals:
            self._starts.append(self._starts[-1] + hi - lo + 1)

    def __len__(self) -> int:
        return self._starts[-1]

    def __getitem__(self, index):
        if isinstance(index, slice):
            return [self[i] for i in range(*index.indices(len(self)))]
        if index < 0:
            index += len(self)
        if not 0 <= index < len(self):
            raise IndexError("NumberRanges index out of range")
        k = bisect.bisect_right(self._starts, index) - 1
        return self.intervals[k][0] + index - self._starts[k]

    def __iter__(self):
        for lo, hi in self.intervals:
            yield from range(lo, hi + 1)

    def __contains__(self, number) -> bool:
        k = bisect.bisect_right(self.intervals, (number, float("inf"))) - 1
        return k >= 0 and self.intervals[k][0] <= number <= self.intervals[k][1]

    def __eq__(self, other) -> bool:
        if isinstance(other, NumberRanges):
            return self.intervals == other.intervals
        if isinstance(other, (list, tuple, range)):
            return len(other) == len(self) and all(a == b for a, b in zip(self, other, strict=True))
        return NotImplemented

    __hash__ = None

    def __str__(self) -> str:
        return ", ".join(str(lo) if lo == hi else f"{lo}-{hi}" for lo, hi in self.intervals)

    def __repr__(self) -> str:
        return f"NumberRanges({self.intervals!r})"


@dataclass
class RunDir:
    """What discovery found in a run directory."""

    root: Path
    case_name: str
    constants: CaseConstants | None
    constants_source: Path | None
    primary: Series | None
    series: list[Series]
    parts: list[PartEntry]
    gaps: NumberRanges  # part numbers the primary series lacks between its first and last
    warnings: list[str]
    merge_extra: bool = True
    not_parts: list[Series] = field(default_factory=list)
    part_times: dict[int, float] = field(default_factory=dict)
    part_times_source: Path | None = None

    @property
    def fmt(self) -> str:
        """Format of the primary series."""
        return self.primary.fmt if self.primary else ""

    def select(self, spec: str | None) -> list[PartEntry]:
        """Parts matching ``spec``: None (all), ``"3"``, ``"2-7"``, ``"0,4,9"``, ``"5-"``.

        Asked-for parts the primary series lacks are named in :attr:`warnings`; a reversed
        range (``"7-2"``) and a selection that matches nothing are errors.
        """
        if not spec:
            return list(self.parts)
        last = max(p.number for p in self.parts) if self.parts else 0
        wanted, explicit = parse_parts(spec, last)
        chosen = [p for p in self.parts if in_parts(p.number, wanted)]
        if not chosen:
            raise InputError(self.root, f"no part matches --parts {spec}{self._range_note()}")
        absent = _absent(_union(explicit), sorted({p.number for p in self.parts}))
        if absent:
            label = self.primary.label if self.primary else "the run"
            count = sum(hi - lo + 1 for lo, hi in absent)
            text = ", ".join(str(lo) if lo == hi else f"{lo}-{hi}" for lo, hi in absent)
            self.warnings.append(f"--parts {spec}: {count} part(s) not in {label}: {text}")
        return chosen

    def _range_note(self) -> str:
        if not self.parts:
            return ""
        nums = [p.number for p in self.parts]
        return f" (the run has {len(nums)} part(s), {nums[0]}..{nums[-1]})"

    def secondary_only(self) -> dict[str, list[int]]:
        """Part numbers that only a secondary series has, by series label (not read)."""
        have = {p.number for p in self.parts}
        out: dict[str, list[int]] = {}
        for s in self.series:
            if s is self.primary:
                continue
            extra = sorted(set(s.files) - have)
            if extra:
                out[s.label] = extra
        return out

    def secondary_only_note(self) -> str:
        """One sentence on the parts only a secondary series has, with the option ("" if none).

        Only the series with the most such parts is named with its option; it includes the
        parts of every series of that format.
        """
        only = self.secondary_only()
        if not only:
            return ""
        label = max(only, key=lambda k: len(only[k]))
        series = next(s for s in self.series if s.label == label)
        # --source <format> picks this series when it ranks first in its format.
        first = min((s for s in self.series if s.fmt == series.fmt), key=_rank)
        option = f"--source {series.fmt if first is series else series.prefix}"
        nums = only[label]
        note = (
            f"{len(nums)} part(s) only in {label} ({_ranges(nums)}) not read: {option} reads them"
        )
        more = sorted({n for k, v in only.items() if k != label for n in v} - set(nums))
        if more:
            note += f"; {len(more)} more only in other series ({_ranges(more)})"
        return note

    def time_sources(self) -> str:
        """Where the part times came from, with counts: ``"file (11)"``, ``"RunPARTs.csv (101)"``.

        ``file`` is the part file itself (bi4 ``TimeStep``, PartVTK CSV summary line).
        """
        counts: dict[str, int] = {}
        for p in self.parts:
            counts[p.time_source] = counts.get(p.time_source, 0) + 1
        return ", ".join(f"{k} ({n})" for k, n in counts.items())

    def numbers(self, series: Series | None = None) -> list[int]:
        """Every part number of ``series`` (None: of any series of the run), sorted."""
        chosen = self.series if series is None else [series]
        return sorted({n for s in chosen for n in s.files})

    def entry(self, number: int) -> PartEntry:
        """The part ``number`` from the best series that has it (the primary's entry first).

        A part only a secondary series holds (PartVTK every part, bi4 every 10th) gets its
        time the same way as a primary part: its file, Run.out / RunPARTs.csv, TimeOut.
        """
        for entry in self.parts:
            if entry.number == number:
                return entry
        holders = [s for s in self.series if number in s.files]
        if not holders:
            raise InputError(self.root, f"no part {number} in any series of the run")
        best = holders[0]  # self.series is sorted best first
        entry = PartEntry(number, float("nan"), best.files[number], "unknown")
        _set_time(entry, best.fmt, self.part_times, self.part_times_source, self.constants, [])
        return entry

    def load(self, entry: PartEntry, merge: bool = True) -> Frame:
        """Read one part into a :class:`Frame`, merging secondary-series extras by Idp.

        ``merge`` False: not the extras (the frame of the part's own file; a stage that
        needs only another part's positions, :class:`~dsph_post.timeline.RunTimeline`).
        """
        if entry.problem:
            raise InputError(entry.path, entry.problem)
        log.debug(
            "part %04d: reading %s (t = %r s from %s)",
            entry.number,
            entry.path,
            entry.time,
            entry.time_source,
        )
        raw = read_raw(entry.path)
        if raw.time is None and np.isfinite(entry.time):
            raw.time = entry.time
        if raw.part is None:
            raw.part = entry.number
        frame = build_frame(raw, self.constants)
        return self.with_extras(frame, entry) if merge else frame

    def with_extras(self, frame: Frame, entry: PartEntry) -> Frame:
        """``frame`` (``load(entry, merge=False)``) with its secondary-series extras merged.

        What :meth:`load` does after reading the part's own file; in place (the frame is
        returned). A serial batch's next part, read for ``movement`` without its extras,
        becomes that part's frame so (:meth:`~dsph_post.timeline.RunTimeline.loaded`).
        """
        if self.merge_extra:
            for other in entry.secondary:
                log.debug("part %04d: merging arrays of %s", entry.number, other)
                _merge_extras(frame, other, self.constants)
        return frame


def _merge_extras(frame: Frame, path: Path, constants: CaseConstants | None) -> None:
    """Copy arrays that only ``path`` has into ``frame``, matched by Idp (NaN where absent)."""
    other = build_frame(read_raw(path), constants)
    have = set(frame.arrays()) | {"Pos"}
    new = {name: arr for name, arr in other.extra.items() if name not in have}
    if other.press_source == "file" and frame.press_source != "file":
        new["Press"] = other.press
    if not new:
        return
    where = np.searchsorted(frame.idp, other.idp)
    where = np.clip(where, 0, frame.n - 1)
    found = frame.idp[where] == other.idp
    if not found.all():
        # The secondary has particles the primary lacks (PartAll beside a PartFluid primary):
        # merge those both have.
        frame.notes.append(
            f"{path}: {np.count_nonzero(~found)} particle(s) not in {frame.source.name} "
            "left out of the merge"
        )
        where = where[found]
        other_pos = other.pos[found]
        new = {name: arr[found] for name, arr in new.items()}
    else:
        other_pos = other.pos
    scale = max(float(np.max(np.abs(frame.pos))), 1.0)
    worst = float(np.max(np.abs(frame.pos[where] - other_pos))) if where.size else 0.0
    if worst > MERGE_POS_TOL * scale:
        msg = (
            f"positions differ from {frame.source.name} by up to {worst:.3g} m: "
            "not the same instant, extra arrays not merged"
        )
        frame.notes.append(f"{path}: {msg}")
        return
    complete = where.size == frame.n
    for name, arr in new.items():
        if name == "Press":
            frame.press = frame.press.copy()
            frame.press[where] = arr
            frame.press_source = "file" if complete else "file (where present), eos"
            continue
        if complete:  # same Idp set, both sorted by Idp: rows align, dtype kept
            frame.extra[name] = arr
            continue
        # Particles the secondary file lacks (walls, for fluid-only PartVTK) get NaN.
        fill = np.full((frame.n,) + arr.shape[1:], np.nan)
        fill[where] = arr
        frame.extra[name] = fill


def _not_particle_note(series: Series) -> str:
    """Why a series holds no particle parts, or "" when it does."""
    for pattern, what in NOT_PARTICLE_NAMES:
        if pattern.search(series.prefix):
            return what
    numbers = sorted(series.files)
    probe = {numbers[0], numbers[len(numbers) // 2], numbers[-1]}
    fmt = series.format
    if any(fmt.holds_particles(series.files[n]) for n in sorted(probe)):
        return ""
    return fmt.no_particles


def _file_kind(path: Path) -> str:
    """What a path that is not a regular file is: ``a folder``, ``a FIFO (named pipe)``..."""
    try:
        mode = path.stat().st_mode
    except OSError as exc:
        return f"not readable ({exc.strerror})"
    kinds = (
        (stat.S_ISDIR, "a folder"),
        (stat.S_ISFIFO, "a FIFO (named pipe)"),
        (stat.S_ISSOCK, "a socket"),
        (stat.S_ISCHR, "a character device"),
        (stat.S_ISBLK, "a block device"),
    )
    return next((what for test, what in kinds if test(mode)), "not a regular file")


def _too_large(digits: str) -> str:
    shown = digits if len(digits) <= 24 else f"{digits[:12]}... ({len(digits)} digits)"
    return f"the file name's part number {shown} is beyond {MAX_PART} (the largest a part may have)"


def _series_in(folder: Path, warnings: list[str]) -> list[Series]:
    groups: dict[tuple[str, str], dict[int, Path]] = {}
    for path in sorted(folder.iterdir()):
        part_format = format_for_suffix(path.suffix)
        if part_format is None:
            continue
        fmt = part_format.name
        if path.is_symlink() and not path.exists():
            warnings.append(f"{path}: a broken symbolic link, left out")
            continue
        m = PART_NAME.match(path.stem)
        if not m or NOT_PARTS.match(path.stem):
            continue
        if not path.is_file():  # never opened: a FIFO would block the read
            warnings.append(f"{path}: named like a part but {_file_kind(path)}, left out")
            continue
        if int(m.group("num")) > MAX_PART:
            warnings.append(f"{path}: {_too_large(m.group('num'))}, left out")
            continue
        groups.setdefault((m.group("prefix"), fmt), {})[int(m.group("num"))] = path
    series = [Series(folder, prefix, fmt, files) for (prefix, fmt), files in groups.items()]
    for one in series:
        one.note = _not_particle_note(one)
    return series


def _is_text(head: bytes) -> bool:
    """Whether the start of a file reads as text (UTF-8, a character cut at the end aside)."""
    try:
        head.decode("utf-8")
    except UnicodeDecodeError as exc:
        return exc.start >= len(head) - 3  # a character cut by the 4 KiB read
    return True


def _find_case_xml(folders: list[Path], warnings: list[str] | None = None) -> Path | None:
    """The first ``*.xml`` holding ``<case`` in ``folders``; None when there is none.

    When there is none, the XML files skipped as a folder, unreadable, empty or binary are
    named in ``warnings``, and those named like the run's case (``<name>.xml`` of a
    ``<name>_out`` folder) that are no case XML: a damaged case file is never skipped
    without a word (another XML file of a run folder may be no case XML by right).
    """
    skipped = []
    for folder in folders:
        if not folder.is_dir():
            continue
        for xml in sorted(folder.glob("*.xml")):
            if xml.name.endswith("_Def.xml"):
                continue
            try:
                head = xml.read_bytes()[:4096]
            except IsADirectoryError:
                skipped.append((xml, "a folder"))
                continue
            except OSError as exc:
                skipped.append((xml, f"unreadable ({exc.strerror})"))
                continue
            if b"<case" in head:
                return xml
            if not head.strip():
                skipped.append((xml, "empty"))
            elif b"\0" in head or not _is_text(head):
                skipped.append((xml, "not a case XML (binary, no <case>)"))
            else:
                skipped.append((xml, "not a case XML (no <case>)"))
    if warnings is not None:
        names = {f.name[: -len("_out")] for f in folders if f.name.endswith("_out")}
        for xml, why in skipped:
            named = xml.stem in names or xml.parent.name == f"{xml.stem}_out"
            if named or why != "not a case XML (no <case>)":
                warnings.append(f"{xml}: skipped as the case XML: {why}")
    return None


def _load_constants(
    folders: list[Path],
    warnings: list[str],
    case: Path | None = None,
    parts: list[tuple[PartFormat, Path]] | tuple = (),
):
    """Find the case constants and their file.

    The sources in order: ``--case``, the case XML, ``Part_Head.ibi4``, a part itself
    (``parts``: the parts whose format stores the constants, with that format). What the
    source lacks (:attr:`CaseConstants.assumed`) is named in ``warnings``; constants that
    disagree with those the run's own files store are refused (:func:`_check_against_run`).
    """
    from . import bi4, casexml

    constants, source = None, None
    if case is not None:
        case = Path(case)
        if case.is_dir():
            xmls = sorted(p.name for p in case.glob("*.xml"))[:3]
            hint = f" (it holds {', '.join(xmls)})" if xmls else ""
            raise InputError(
                case, f"a folder, not a case file: give the case XML or Part_Head.ibi4{hint}"
            )
        if not case.is_file():
            raise InputError(case, "case file not found")
        part_format = format_for_suffix(case.suffix)
        if case.suffix.lower() == ".ibi4":
            constants = bi4.read_head(case)
        elif part_format is not None and part_format.stores_constants:
            constants = part_format.constants(case)
        else:
            constants = casexml.read_case_xml(case)
        source = case
    if constants is None:
        xml = _find_case_xml(folders, warnings)
        if xml is not None:
            constants, source = casexml.read_case_xml(xml), xml
    if constants is None:
        heads = [f / n for f in folders for n in ("Part_Head.ibi4", "data/Part_Head.ibi4")]
        head = next((h for h in heads if h.is_file()), None)
        if head is not None:
            constants, source = bi4.read_head(head), head
    if constants is None and parts:
        constants, source = _constants_from_parts(parts, warnings)
    if constants is None:
        warnings.append(
            "no case XML, Part_Head.ibi4 or bi4 part found: constants unknown (give --case FILE)"
        )
        return None, None
    _check_against_run(constants, source, folders, parts)
    if constants.assumed:
        warnings.append(assumed_warning(constants))
    return constants, source


def _check_against_run(constants: CaseConstants, source: Path, folders: list[Path], parts) -> None:
    """Refuse constants that disagree with those the run's files store (:mod:`.crosscheck`).

    The reference is the run's first part that gives its constants (what is analysed), else
    its ``Part_Head.ibi4``; nothing is checked when the constants come from that file or
    the run has neither (a PartVTK folder away from its run).
    """
    from . import bi4, crosscheck

    stored = None
    for fmt, path in parts:
        if Path(path) == Path(source):
            return
        try:
            stored, stored_path = fmt.constants(path), Path(path)
            break
        except InputError:
            continue  # a damaged part fails alone, when it is read
    if stored is None:
        heads = [f / n for f in folders for n in ("Part_Head.ibi4", "data/Part_Head.ibi4")]
        head = next((h for h in heads if h.is_file()), None)
        if head is None or head == Path(source):
            return
        try:
            stored, stored_path = bi4.read_head(head), head
        except InputError:
            return
    crosscheck.check_constants(constants, Path(source), stored, stored_path)


def _constants_from_parts(parts, warnings: list[str]):
    """Constants from the first part that gives them (every part holds the same)."""
    problems = []
    for fmt, path in parts:
        try:
            return fmt.constants(path), path
        except InputError as exc:
            problems.append(exc)
    if problems:
        warnings.append(f"no constants from the bi4 parts: {problems[0]}")
    return None, None


def _gravity_text(c: CaseConstants) -> str:
    return "gravity (" + ", ".join(f"{g:g}" for g in c.gravity) + ") m/s^2"


#: Each constant a source may lack (:attr:`CaseConstants.assumed`): its name in messages,
#: the results that depend on it, and its assumed value as shown.
ASSUMED_CONSTANTS = {
    "kernel": ("kernel", "the vorticity", lambda c: f"kernel {c.kernel_name.capitalize()}"),
    "visco_treatment": (
        "viscosity treatment",
        "the accelerations",
        lambda c: "artificial viscosity" if c.visco_treatment == 1 else "laminar viscosity",
    ),
    "visco": ("Visco", "the accelerations", lambda c: f"Visco {c.visco:g}"),
    "visco_bound_factor": (
        "ViscoBoundFactor",
        "the accelerations",
        lambda c: f"ViscoBoundFactor {c.visco_bound_factor:g}",
    ),
    "gravity": ("gravity", "the accelerations", _gravity_text),
    "masspart": (
        "floating masspart",
        "the sequences next to floating bodies",
        lambda c: "floating particles of mass MassBound",
    ),
}


def assumed_warning(constants: CaseConstants) -> str:
    """Name what ``constants.assumed`` lists: the values taken, what they set, how to set them.

    Parameters
    ----------
    constants : CaseConstants
        Constants from ``Part_Head.ibi4`` or a bi4 part.

    Returns
    -------
    str
        One warning for the run's warnings (``info`` and the run summary), ending with the
        way to give the real values: ``--case FILE`` (settings key ``input.case``).
    """
    known = [n for n in constants.assumed if n in ASSUMED_CONSTANTS] or ["kernel"]
    labels = [ASSUMED_CONSTANTS[n][0] for n in known]
    values = [ASSUMED_CONSTANTS[n][2](constants) for n in known]
    affected = [ASSUMED_CONSTANTS[n][1] for n in known]
    if "kernel" in known:
        affected.append("the accelerations")  # the kernel's gradient enters them too
    src = constants.source
    if src is not None and src.suffix.lower() == ".bi4":
        origin = f"constants from the bi4 part {src.name} itself"
        if not constants.mk_blocks:
            labels.append("mk blocks")
    else:
        origin = f"constants from {src.name if src is not None else 'the case'}"
    return (
        f"{origin}, which holds no {_listing(labels, 'or')}: DualSPHysics's defaults assumed "
        f"({', '.join(values)}), which set {_listing(affected, 'and')}; give --case FILE "
        "(the case XML, or input.case in the settings) to set them"
    )


def _listing(items: list[str], conjunction: str) -> str:
    """``a, b and c`` of the distinct items, in order."""
    items = list(dict.fromkeys(items))
    if len(items) == 1:
        return items[0]
    return ", ".join(items[:-1]) + f" {conjunction} " + items[-1]


def _part_times(folders: list[Path]) -> tuple[dict[int, float], Path | None]:
    from . import runlog

    for folder in folders:
        for name in ("RunPARTs.csv", "Run.out"):
            path = folder / name
            if path.is_file():
                log.debug("part times: reading %s", path)
                try:
                    return runlog.part_times(path), path
                except InputError as exc:
                    log.warning("%s", exc)
    return {}, None


def _rank(series: Series) -> tuple:
    """bi4 first, then PartVTK, then CSV (:attr:`PartFormat.rank`).

    Within a format the most particles first (PartAll before PartFluid), counted in the
    series' first file.
    """
    fmt = series.format
    return (fmt.rank, -fmt.count(series.files[min(series.files)]), series.prefix)


#: The end of the run's warning on a periodic domain, and its end with the period ignored.
PERIODIC_USED = ": neighbours found across it"
PERIODIC_IGNORED = ": ignored ([neighbours] periodic = false), no neighbour across it"


def discover(
    path: str | Path,
    source: str | None = None,
    merge_extra: bool = True,
    case: str | Path | None = None,
) -> RunDir:
    """Describe the run at ``path`` (a run directory, a folder of parts, or one part file).

    Parameters
    ----------
    path : str or Path
        What the user pointed at.
    source : {"bi4", "partvtk", "partcsv"} or a series prefix, optional
        Use this series as the primary one instead of the default rule (module docstring).
    merge_extra : bool
        Merge arrays that only a secondary series has into the primary frames.
    case : str or Path, optional
        The case XML or ``Part_Head.ibi4`` to take the constants from, instead of looking
        beside the parts (for a folder of parts copied away from its run).
    """
    path = Path(path)
    if not path.exists():
        raise InputError(path, "no such file or directory")
    warnings: list[str] = []
    if not path.is_file() and not path.is_dir():
        raise InputError(path, f"{_file_kind(path)}, not a part file or a folder")
    if path.is_file():
        reader_for(path)  # fails early on a file that is not a part
        root = path.parent
        m = PART_NAME.match(path.stem)
        num = int(m.group("num")) if m else 0
        if num > MAX_PART:
            raise InputError(path, _too_large(m.group("num")))
        fmt = (format_for_suffix(path.suffix) or reader_for(path)).name
        series = [Series(root, m.group("prefix") if m else path.stem, fmt, {num: path})]
        folders = [root, root.parent]
    else:
        root = path
        subfolders = sorted(p for p in root.iterdir() if p.is_dir())
        series = []
        for folder in [root, *subfolders]:
            series.extend(_series_in(folder, warnings))
        # A folder of parts inside a run directory (data/, particles/) finds the case in
        # its parent; the run directory itself looks no higher.
        folders = [root] if (root / "data").is_dir() else [root, root.parent]
    not_parts = [s for s in series if s.note]
    series = [s for s in series if not s.note]
    if not series:
        found = ""
        if not_parts:
            found = "; found only " + ", ".join(f"{s.label} ({s.note})" for s in not_parts)
        examples = ", ".join(fmt.example for fmt in part_formats())
        raise InputError(path, f"no DualSPHysics part files ({examples}){found}")

    with_constants = [
        (s.format, p)
        for s in series
        if s.format.stores_constants
        for _, p in sorted(s.files.items())
    ]
    constants, constants_source = _load_constants(folders, warnings, case, with_constants)
    if source:
        chosen = [s for s in series if source in (s.fmt, s.prefix)]
        if not chosen:
            labels = ", ".join(s.label for s in series)
            odd = [s for s in not_parts if source in (s.fmt, s.prefix)]
            if odd:
                raise InputError(
                    path,
                    f"source '{source}': {odd[0].label} holds {odd[0].note}, not particle parts",
                )
            raise InputError(path, f"no series matches source '{source}' (found: {labels})")
        primary = sorted(chosen, key=_rank)[0]
    else:
        primary = sorted(series, key=_rank)[0]
    secondary = [s for s in sorted(series, key=_rank) if s is not primary]

    times, times_source = _part_times(folders)
    parts: list[PartEntry] = []
    for number in sorted(primary.files):
        extra = [s.files[number] for s in secondary if number in s.files]
        parts.append(PartEntry(number, float("nan"), primary.files[number], "unknown", extra))
    for entry in parts:
        _set_time(entry, primary.fmt, times, times_source, constants, warnings)
    sources = {p.time_source for p in parts}
    if "TimeOut x part" in sources:
        warnings.append(
            "some part times are TimeOut x part number (not in the part files, Run.out or "
            "RunPARTs.csv)"
        )
    if "part number" in sources:
        warnings.append(
            "physical times unknown for some parts (no time in the files, no Run.out, no "
            "TimeOut): the part number is used as the time"
        )
    timed = [p for p in parts if np.isfinite(p.time) and not p.problem]
    back = [b.number for a, b in zip(timed, timed[1:], strict=False) if b.time <= a.time]
    if back:
        warnings.append(
            f"part times do not increase with the part number at part(s) {_ranges(back)}"
        )

    numbers = sorted(primary.files)
    gaps = NumberRanges(_absent([(numbers[0], numbers[-1])], numbers))
    elsewhere = sorted({n for s in secondary for n in s.files})
    missing = NumberRanges(_absent(gaps.intervals, elsewhere))  # in no series at all
    if missing:
        warnings.append(f"{len(missing)} part(s) missing from the numbering: {missing}")
    if constants is not None and constants.casenfluid == 0:
        warnings.append(
            "the case has no fluid particles (CaseNfluid = 0): the stages have nothing to analyse"
        )
    if constants is not None and constants.periodic:
        vecs = "; ".join("(" + ", ".join(f"{c:g}" for c in v) + ")" for v in constants.periodic)
        warnings.append(f"periodic domain, period vector(s) {vecs}{PERIODIC_USED}")
    case_name = (
        constants.case_name
        if constants is not None and constants.case_name
        else (root.name[:-4] if root.name.endswith("_out") else root.name)
    )
    return RunDir(
        root=root,
        case_name=case_name,
        constants=constants,
        constants_source=constants_source,
        primary=primary,
        series=sorted(series, key=_rank),
        parts=parts,
        gaps=gaps,
        warnings=warnings,
        merge_extra=merge_extra,
        not_parts=not_parts,
        part_times=times,
        part_times_source=times_source,
    )


def _set_time(
    entry: PartEntry,
    fmt: str,
    times: dict[int, float],
    times_source: Path | None,
    constants: CaseConstants | None,
    warnings: list[str],
) -> None:
    """Physical time of a part: the file's own, else Run.out, else TimeOut x part, else N.

    The file is asked through its format's :meth:`~dsph_post.io.formats.PartFormat.peek`
    (a bi4 part's values, a CSV's summary line, not the particles), so discovery never
    parses a whole part: each is read once, when processed.
    """
    try:
        head = format_named(fmt).peek(entry.path)
        if head.part is not None and head.part != entry.number:
            entry.problem = (
                f"the file name says part {entry.number} but the file holds part "
                f"{head.part} (t = {head.time:g} s): a misnamed copy?"
            )
        if head.time is not None:
            entry.time, entry.time_source = float(head.time), "file"
            return
    except InputError as exc:
        # Reported when the part is processed; one broken part does not stop the rest.
        entry.problem = exc.problem
        entry.time_source = "unreadable"
        warnings.append(str(exc))
        return
    if entry.number in times:
        entry.time, entry.time_source = times[entry.number], times_source.name
    elif constants is not None and constants.time_out:
        entry.time, entry.time_source = entry.number * constants.time_out, "TimeOut x part"
    else:
        entry.time, entry.time_source = float(entry.number), "part number"


def _union(intervals: list[tuple[int, int]]) -> list[tuple[int, int]]:
    """Sorted, disjoint closed intervals covering ``intervals`` (adjacent ones merged)."""
    out: list[tuple[int, int]] = []
    for lo, hi in sorted(intervals):
        if out and lo <= out[-1][1] + 1:
            out[-1] = (out[-1][0], max(out[-1][1], hi))
        else:
            out.append((lo, hi))
    return out


def _absent(intervals: list[tuple[int, int]], have: list[int]) -> list[tuple[int, int]]:
    """The closed intervals of the numbers in ``intervals`` (disjoint, sorted) not in ``have``.

    ``have`` is sorted; the cost is in the number of intervals and of ``have``, not in the
    width of the intervals.
    """
    out: list[tuple[int, int]] = []
    for lo, hi in intervals:
        start = lo
        for n in have[bisect.bisect_left(have, lo) : bisect.bisect_right(have, hi)]:
            if n > start:
                out.append((start, n - 1))
            start = n + 1
        if start <= hi:
            out.append((start, hi))
    return out


def _ranges(numbers: list[int]) -> str:
    out, start, prev = [], numbers[0], numbers[0]
    for n in [*numbers[1:], None]:
        if n is not None and n == prev + 1:
            prev = n
            continue
        out.append(str(start) if start == prev else f"{start}-{prev}")
        if n is not None:
            start = prev = n
    return ", ".join(out)


FLUID_ONLY_WARNING = (
    "fluid-only input: no wall or body particles, so neighbourhoods at walls are truncated "
    "(use the bi4 parts, or PartVTK with -onlytype:all, for full neighbourhoods)"
)


def fluid_only(frame: Frame) -> bool:
    """True when the frame holds no boundary particle (truncated wall neighbourhoods)."""
    return bool(np.all(frame.ptype == FLUID))
