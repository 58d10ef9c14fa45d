"""The notebook API: open a run, read a part, analyse it, run the batch, open its outputs.

Everything here is a thin layer over the modules the command line uses (discovery, the
stage registry, the batch), so a part analysed in a notebook equals the same part of a
``dsph-post run``, bit for bit (tests/test_api.py). docs/api.md shows it in use::

    import dsph_post as dp

    run = dp.open_run("sample_data/CaseSloshing_out")
    part = run.frame(3)
    res = dp.analyse(part, stages=["coherent"], coherent={"c": 2 / 3})
    res.stats["pct_coherent"], res.to_pandas().head()

Options are given as the settings file's sections, one keyword a section and a dict of its
keys (``discontinuities={"q": 0.05}``), checked with the settings file's rules and messages.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Iterable, Mapping
from numbers import Integral
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .errors import SettingsError
from .frame import FLUID, TYPE_NAMES, CaseConstants, Frame
from .io.discover import PartEntry, RunDir, discover
from .settings import BATCH_SECTIONS, Settings, load_settings

if TYPE_CHECKING:  # pragma: no cover
    import pandas as pd

    from .batch import RunResult
    from .outputs import OutputFolder

log = logging.getLogger(__name__)

__all__ = [
    "Analysis",
    "Part",
    "Run",
    "analyse",
    "detect_breaks",
    "open_output",
    "open_run",
    "read",
    "run",
]

#: Where a keyword of :func:`analyse` or :func:`run` is reported from in messages.
ORIGIN = "dsph_post"


def _fmt_time(t: float) -> str:
    return "?" if not math.isfinite(t) else f"{t:.6g} s"


def _vector_columns(name: str, values: np.ndarray) -> dict[str, np.ndarray]:
    """One column per component: ``Vel.x``, ``Vel.y``, ``Vel.z`` (PartVTK's CSV names)."""
    values = np.asarray(values)
    if values.ndim == 1:
        return {name: values}
    if values.ndim == 2 and values.shape[1] == 3:
        return {f"{name}.{c}": values[:, k] for k, c in enumerate("xyz")}
    return {f"{name}.{k}": values[:, k] for k in range(values.shape[1])}


def _frame_table(idp: np.ndarray, arrays: Mapping[str, np.ndarray]) -> pd.DataFrame:
    import pandas as pd

    columns: dict[str, np.ndarray] = {}
    for name, values in arrays.items():
        columns.update(_vector_columns(name, values))
    return pd.DataFrame(columns, index=pd.Index(idp, name="Idp"))


@dataclasses.dataclass(eq=False)
class Part:
    """One part of a run: its validated :class:`~dsph_post.frame.Frame` and its constants.

    Made by :func:`read` and :meth:`Run.frame`. The arrays are the frame's (numpy, sorted by
    Idp); the part remembers its run, so :func:`analyse` gives stages that read the parts
    around it (``movement``) the run's timeline, exactly as the batch does.

    Attributes
    ----------
    frame : Frame
        The arrays as read and validated.
    constants : CaseConstants or None
        The case constants (h, dp, B, ...), None when the run has none.
    run : Run
        The run the part belongs to (a lone part file is a run of one part).
    entry : PartEntry
        The part's entry in the run (number, time, file).
    """

    frame: Frame
    constants: CaseConstants | None
    run: Run
    entry: PartEntry

    @property
    def number(self) -> int:
        """The part number (``Part_0003`` is 3)."""
        return self.entry.number

    @property
    def time(self) -> float:
        """Physical time [s]."""
        return self.frame.time

    @property
    def n(self) -> int:
        """Number of particles."""
        return self.frame.n

    @property
    def idp(self) -> np.ndarray:
        """Particle ids, sorted."""
        return self.frame.idp

    @property
    def pos(self) -> np.ndarray:
        """Positions ``(n, 3)`` [m]."""
        return self.frame.pos

    @property
    def vel(self) -> np.ndarray:
        """Velocities ``(n, 3)`` [m/s]."""
        return self.frame.vel

    @property
    def rho(self) -> np.ndarray:
        """Density [kg/m^3]."""
        return self.frame.rho

    @property
    def press(self) -> np.ndarray:
        """Pressure [Pa] (from the file, else the equation of state)."""
        return self.frame.press

    @property
    def mass(self) -> np.ndarray:
        """Mass [kg]."""
        return self.frame.mass

    @property
    def ptype(self) -> np.ndarray:
        """Type codes: 0 fixed, 1 moving, 2 floating, 3 fluid."""
        return self.frame.ptype

    @property
    def fluid(self) -> np.ndarray:
        """Boolean mask of the fluid particles."""
        return self.frame.ptype == FLUID

    def arrays(self) -> dict[str, np.ndarray]:
        """Every per-particle array under its output name, ``Pos`` first."""
        return {"Pos": self.frame.pos, **self.frame.arrays()}

    def to_pandas(self) -> pd.DataFrame:
        """The particles as a DataFrame indexed by Idp.

        Vectors become one column per component (``Pos.x``, ``Vel.z``). ``df.attrs`` holds
        ``constants`` (the :class:`CaseConstants`), ``time``, ``part`` and ``case``.
        """
        arrays = self.arrays()
        arrays.pop("Idp")
        table = _frame_table(self.frame.idp, arrays)
        table.attrs.update(
            constants=self.constants, time=self.time, part=self.number, case=self.run.case_name
        )
        return table

    def __repr__(self) -> str:
        counts = self.frame.counts_by_type()
        kinds = ", ".join(f"{counts[k]} {k}" for k in TYPE_NAMES.values() if counts[k])
        return (
            f"<Part {self.number:04d} of {self.run.case_name}: t = {_fmt_time(self.time)}, "
            f"{self.n} particles ({kinds}), from {self.entry.path}>"
        )


class Run:
    """A discovered run: its parts, times, constants, series and warnings.

    Made by :func:`open_run`. Its ``repr`` is the text of ``dsph-post info`` (which reads the
    first part once).

    Parameters
    ----------
    rundir : RunDir
        What discovery found.
    source, case : str, optional
        The series and case file asked for (kept for the settings of an analysis).
    """

    def __init__(self, rundir: RunDir, source: str | None = None, case: str | None = None):
        self.rundir = rundir
        self.source = source or ""
        self.case = case or ""
        self._first: Part | None = None

    @property
    def root(self) -> Path:
        """The folder discovered."""
        return self.rundir.root

    @property
    def case_name(self) -> str:
        """The case name (from the constants, else the folder)."""
        return self.rundir.case_name

    @property
    def constants(self) -> CaseConstants | None:
        """The case constants, None when no source of them was found."""
        return self.rundir.constants

    @property
    def parts(self) -> list[int]:
        """The part numbers that are read (the primary series'), in order."""
        return [p.number for p in self.rundir.parts]

    @property
    def times(self) -> np.ndarray:
        """The physical time [s] of each part of :attr:`parts`."""
        return np.array([p.time for p in self.rundir.parts], dtype=np.float64)

    @property
    def series(self) -> list[str]:
        """The labels of the part series found, best first (``data/Part_*.bi4``)."""
        return [s.label for s in self.rundir.series]

    @property
    def warnings(self) -> list[str]:
        """What discovery warns of (assumed constants, gaps, times...)."""
        return list(self.rundir.warnings)

    def __len__(self) -> int:
        return len(self.rundir.parts)

    def entry(self, number: int) -> PartEntry:
        """The entry of part ``number`` (one of :attr:`parts`)."""
        number = _part_number(number, "part")
        for entry in self.rundir.parts:
            if entry.number == number:
                return entry
        raise SettingsError(
            f"part {number} is not in {self.root} (it has {len(self)} part(s): "
            f"{_part_range(self.parts)})"
        )

    def frame(self, number: int | None = None) -> Part:
        """Read one part; ``number`` None is the only part of a one-part run.

        Raises
        ------
        SettingsError
            The run has no part ``number``, or several parts and no ``number``.
        InputError
            The part's file cannot be read.
        """
        if number is None:
            if len(self) != 1:
                raise SettingsError(
                    f"{self.root} holds {len(self)} parts ({_part_range(self.parts)}): "
                    "say which, e.g. part=" + str(self.parts[0])
                )
            number = self.parts[0]
        if self._first is not None and self._first.number == number:
            return self._first
        entry = self.entry(number)
        part = Part(self.rundir.load(entry), self.constants, self, entry)
        if number == self.parts[0]:
            self._first = part
        return part

    def info(self) -> str:
        """The text of ``dsph-post info``: case, constants, series, parts, first part, warnings."""
        from .io.discover import FLUID_ONLY_WARNING, fluid_only

        run = self.rundir
        first = self.frame(self.parts[0]).frame
        c = run.constants
        lines: list[str] = []
        out = lines.append
        out(f"case        {run.case_name}")
        out(f"location    {run.root}")
        if c is not None:
            plane = f" (x-z plane, y = {c.data2d_posy:g})" if c.data2d else ""
            out(f"dimension   {c.dim}D{plane}")
            out(f"constants   from {c.source or run.constants_source}")
            out(
                f"            h={c.h:g} m  dp={c.dp:g} m  B={c.b:g} Pa  gamma={c.gamma:g}  "
                f"rho0={c.rho0:g} kg/m^3  cs0={c.cs0:.6g} m/s"
            )
            out(
                f"            massfluid={c.massfluid:g} kg  massbound={c.massbound:g} kg  "
                f"gravity=({', '.join(f'{g:g}' for g in c.gravity)}) m/s^2"
            )
            out(
                f"            kernel={c.kernel_name}  Visco={c.visco:g}  "
                f"ViscoBoundFactor={c.visco_bound_factor:g}"
            )
            out(
                f"            case particles: {c.casenfixed} fixed, {c.casenmoving} moving, "
                f"{c.casenfloat} floating, {c.casenfluid} fluid"
            )
        else:
            out("constants   none found (case XML or Part_Head.ibi4)")
        nums = [p.number for p in run.parts]
        in_parts = {f for p in run.parts for f in p.secondary}
        secondary = [
            s.label for s in run.series if s is not run.primary and in_parts & set(s.files.values())
        ]
        times = [p.time for p in run.parts]
        out(f"series      {', '.join(s.label + f' ({len(s.files)})' for s in run.series)}")
        out(
            f"reading     {run.primary.label}"
            + (
                "; arrays only in " + ", ".join(secondary) + " are merged by Idp"
                if secondary and run.merge_extra
                else ""
            )
        )
        out(
            f"parts       {len(nums)}: {nums[0]:04d} .. {nums[-1]:04d}, "
            f"t = {_fmt_time(times[0])} .. {_fmt_time(times[-1])}"
            f" (times from {run.time_sources()})"
        )
        only = run.secondary_only_note()
        if only:
            out(f"note        {only}")
        for s in run.not_parts:
            out(f"not parts   {s.label} ({len(s.files)}): {s.note}")
        counts = first.counts_by_type()
        out(
            f"part {first.part:04d}   {first.n} particles: "
            + ", ".join(f"{counts[name]} {name}" for name in TYPE_NAMES.values())
        )
        fields = sorted(set(first.arrays()) | {"Pos"})
        out(f"fields      {' '.join(fields)}")
        out(f"            pressure from {first.press_source}, mass from {first.mass_source}")
        warnings = list(run.warnings)
        if fluid_only(first):
            warnings.append(FLUID_ONLY_WARNING)
        if not np.any(first.fluid) and not any("no fluid" in w for w in warnings):
            warnings.append(f"part {first.part:04d} has no fluid particles: nothing to analyse")
        warnings.extend(first.notes)
        for w in warnings:
            out(f"warning     {w}")
        return "\n".join(lines)

    def __repr__(self) -> str:
        return self.info()


def _part_number(number: Any, name: str) -> int:
    """``number`` as a part number (an int, numpy's too), or a SettingsError saying what it was."""
    if isinstance(number, bool) or not isinstance(number, Integral):
        raise SettingsError(
            f"{ORIGIN}: {name} must be a part number (an int such as 3), got {number!r} "
            f"({type(number).__name__})"
        )
    return int(number)


def _part_range(numbers: list[int]) -> str:
    return f"{numbers[0]}..{numbers[-1]}" if numbers else "none"


def open_run(
    path: str | Path,
    case: str | Path | None = None,
    source: str | None = None,
    merge_extra: bool = True,
) -> Run:
    """Open a run directory, a folder of part files, or one part file.

    Discovery only: each part's time, number and particle count come from its header
    (:func:`dsph_post.io.discover.discover`); no part is read until asked for.

    Parameters
    ----------
    path : str or Path
        The solver's ``<Case>_out/`` directory, a folder of parts, or one part file.
    case : str or Path, optional
        The case XML or ``Part_Head.ibi4`` with the constants (default: found beside).
    source : str, optional
        The series to read: ``bi4``, ``partvtk``, ``partcsv`` or a file prefix
        (``PartAll``); default bi4, else the PartVTK series with the most particles.
    merge_extra : bool
        Merge arrays only a secondary series has (PartVTK's ``Vor``) by Idp.

    Returns
    -------
    Run

    Raises
    ------
    InputError
        No part files at ``path``, an unreadable case file, no series matching ``source``.
    """
    rundir = discover(path, source=source or None, merge_extra=merge_extra, case=case or None)
    return Run(rundir, source=source, case=str(Path(case).resolve()) if case else None)


def read(
    path: str | Path,
    case: str | Path | None = None,
    part: int | None = None,
    source: str | None = None,
) -> Part:
    """Read one part, with its case constants.

    Parameters
    ----------
    path : str or Path
        A part file (``Part_0003.bi4``, ``PartFluid_0003.vtk``, a PartVTK CSV), or a run
        directory / folder of parts with ``part``.
    case : str or Path, optional
        The case XML or ``Part_Head.ibi4`` (default: found beside the file or its folder).
    part : int, optional
        The part number, for a folder of several parts.
    source : str, optional
        The series of a folder to read (as for :func:`open_run`).

    Returns
    -------
    Part
        ``part.pos``, ``part.vel`` ... numpy arrays sorted by Idp; ``part.to_pandas()``.
    """
    return open_run(path, case=case, source=source).frame(part)


def _settings(
    settings: Settings | str | Path | None,
    sections: Mapping[str, Any],
    batch: bool,
) -> Settings:
    """Defaults (or a settings file / object), updated by the keyword sections."""
    if isinstance(settings, Settings):
        base = Settings()
        base.update(settings.to_dict(), origin=ORIGIN)
        base.given = set(settings.given)  # what was set, not every key copied here
    else:
        base = load_settings(settings)
    if not batch:
        given = [name for name in sections if name in BATCH_SECTIONS]
        if given:
            raise SettingsError(
                f"{ORIGIN}.analyse: [{given[0]}] is a section of the batch (dp.run); "
                f"give the input with dp.open_run / dp.read and analyse's stage sections only"
            )
    base.update(dict(sections), origin=ORIGIN)
    return base.validate(origin=ORIGIN)


def _requests(stages: str | Iterable[str] | None) -> list[str] | None:
    if stages is None:
        return None
    if isinstance(stages, str):
        stages = stages.split(",")
    return [s.strip() for s in stages if s.strip()]


@dataclasses.dataclass(eq=False)
class Analysis:
    """The result of :func:`analyse` on one part.

    Attributes
    ----------
    part : Part
        The part analysed.
    stages : list of str
        The stages that ran, in order.
    settings : Settings
        Every option used (the settings file's sections).
    arrays : dict of str to ndarray
        The per-particle stage arrays (the ``.vtp``'s stage arrays), sorted by Idp.
    stats : dict
        The per-part statistics (the ``summary.csv`` row's stage columns).
    tables : dict of str to DataFrame
        The per-part tables (``parts/<case>_NNNN_<name>.csv``).
    results : dict
        Each stage's result object (neighbour lists, detector results...).
    seconds : dict of str to float
        Seconds per stage.
    notes : list of str
        What the part's reading and stages noted (``movement not computed ...``).
    row : dict
        The part's ``summary.csv`` row as the batch writes it.
    """

    part: Part
    stages: list[str]
    settings: Settings
    arrays: dict[str, np.ndarray]
    stats: dict[str, Any]
    tables: dict[str, Any]
    results: dict[str, Any]
    seconds: dict[str, float]
    notes: list[str]
    row: dict[str, Any]

    def to_pandas(self, inputs: bool = False) -> pd.DataFrame:
        """The per-particle stage arrays as a DataFrame indexed by Idp.

        Parameters
        ----------
        inputs : bool
            Also the part's own arrays (``Pos.x``, ``Vel.x``, ``Rhop``...) first; an input
            array a stage recomputes keeps its name with ``_input`` (as in the ``.vtp``).

        Returns
        -------
        DataFrame
            Vectors as one column per component; ``attrs`` holds ``stats``, ``part``,
            ``time`` and ``constants``.
        """
        arrays: dict[str, np.ndarray] = {}
        if inputs:
            arrays = self.part.arrays()
            arrays.pop("Idp")
            for name in list(arrays):
                if name in self.arrays:
                    arrays[f"{name}_input"] = arrays.pop(name)
        arrays.update(self.arrays)
        table = _frame_table(self.part.idp, arrays)
        table.attrs.update(
            stats=dict(self.stats),
            part=self.part.number,
            time=self.part.time,
            constants=self.part.constants,
        )
        return table

    def __repr__(self) -> str:
        return (
            f"<Analysis of part {self.part.number:04d} ({'+'.join(self.stages)}): "
            f"{len(self.arrays)} arrays, {len(self.stats)} statistics, tables "
            f"{', '.join(self.tables) or 'none'}>"
        )


def analyse(
    target: Part | Run | str | Path,
    stages: str | Iterable[str] | None = None,
    *,
    part: int | None = None,
    settings: Settings | str | Path | None = None,
    **sections: Mapping[str, Any],
) -> Analysis:
    """Run the pipeline's stages on one part, as ``dsph-post run`` does.

    Parameters
    ----------
    target : Part, Run, str or Path
        A part (:func:`read`, :meth:`Run.frame`), a run (then ``part`` says which), or a
        path given to :func:`read`.
    stages : str or list of str, optional
        Stage or array names (``"coherent"``, ``["disc_count"]``); only what they need runs.
        Default: every stage (as the batch).
    part : int, optional
        The part of a run or folder to analyse.
    settings : Settings, str or Path, optional
        A settings object or TOML file as the starting point (default: the defaults).
    **sections : dict
        Sections of the settings file, one keyword each with a dict of its keys:
        ``discontinuities={"q": 0.05}, coherent={"c": 2.0}``; checked with the settings
        file's messages (an unknown section or key, a wrong type, a bad value). The batch's
        sections (``input``, ``output``, ``run``) belong to :func:`run`.

    Returns
    -------
    Analysis
        Arrays, statistics and tables of the part.

    Notes
    -----
    A part of a run gets the run's timeline, so ``movement`` uses the next part's time and
    positions (reading that part once more) exactly as the batch; a lone part file has none
    and ``movement`` is left uncomputed with a note in :attr:`Analysis.notes`.
    """
    from .batch import process_part, summary_row
    from .stages import plan

    if isinstance(target, Run):
        target = target.frame(part)
    elif not isinstance(target, Part):
        target = read(target, part=part)
    elif part is not None and _part_number(part, "part") != target.number:
        raise SettingsError(f"{ORIGIN}.analyse: part={part} given with part {target.number}")
    chosen = _settings(settings, sections, batch=False)
    chosen.input.source = target.run.source
    chosen.input.case = target.run.case
    chosen.input.merge_extra = target.run.rundir.merge_extra
    planned = plan(_requests(stages))
    frame = dataclasses.replace(target.frame, notes=list(target.frame.notes))
    for note in chosen.warnings(s.name for s in planned):
        log.warning("%s", note)
        frame.notes.append(note)
    ctx = process_part(target.run.rundir, target.entry, chosen, planned, frame=frame)
    return Analysis(
        part=target,
        stages=[s.name for s in planned],
        settings=chosen,
        arrays=dict(ctx.arrays),
        stats=dict(ctx.stats),
        tables=dict(ctx.tables),
        results=dict(ctx.results),
        seconds=dict(ctx.seconds),
        notes=list(ctx.frame.notes),
        row=summary_row(ctx, target.entry),
    )


def run(
    path: str | Path,
    out: str | Path,
    *,
    parts: str | None = None,
    stages: str | Iterable[str] | None = None,
    settings: Settings | str | Path | None = None,
    force: bool = False,
    **sections: Mapping[str, Any],
) -> RunResult:
    """The batch, ``dsph-post run PATH -o OUT``: every selected part into ``out``.

    Parameters
    ----------
    path : str or Path
        A run directory, a folder of parts, or one part file.
    out : str or Path
        The output folder (docs/outputs.md).
    parts : str, optional
        Part selection: ``"3"``, ``"2-7"``, ``"5-"``, ``"0,4,9"`` (default all).
    stages : str or list of str, optional
        Stage or array names (default every stage).
    settings : Settings, str or Path, optional
        A settings object or TOML file as the starting point.
    force : bool
        Recompute the selected parts; replace a folder made with other settings.
    **sections : dict
        Sections of the settings file (``input={"source": "bi4"}``, ``run={"jobs": 2}``,
        ``coherent={"c": 2.0}``), as for :func:`analyse`.

    Returns
    -------
    RunResult
        Its ``out_dir``, the outcome of each part and the warnings;
        ``dp.open_output(result.out_dir)`` opens what it wrote.
    """
    from .batch import run_pipeline

    if isinstance(parts, Integral) and not isinstance(parts, bool):
        if parts < 0:  # str(-1) is the selection "-1", parts 0-1
            raise SettingsError(f"{ORIGIN}.run: parts={int(parts)} is not a part number (>= 0)")
        parts = str(int(parts))  # parts=3: the part 3
    elif parts is not None and not isinstance(parts, str):
        raise SettingsError(
            f'{ORIGIN}.run: parts must be a selection such as "3", "2-7", "5-" or '
            f'"0,4,9" (a str), or one part number; got {parts!r}'
        )
    if not str(out).strip():
        raise SettingsError(f"{ORIGIN}.run: out is empty; name the output folder")
    chosen = _settings(settings, sections, batch=True)
    return run_pipeline(path, out, chosen, parts=parts, requests=_requests(stages), force=force)


def open_output(out: str | Path) -> OutputFolder:
    """The finished results of a ``dsph-post run`` folder, as an :class:`OutputFolder`.

    Its manifest, ``summary()`` as a DataFrame, ``arrays(part)`` a part's ``.vtp`` arrays,
    ``table(part, name)`` a per-part table.
    """
    from .outputs import open_output as _open

    return _open(out)


def detect_breaks(
    values,
    offsets,
    displacements,
    *,
    fluid=None,
    constants: CaseConstants | None = None,
    method: str = "step",
    **options: Any,
):
    """The discontinuity detector on any sequences in CSR form (METHOD.md section 3).

    Parameters
    ----------
    values : array, shape (nnz,)
        The sequences, each in rank order (closest neighbour first).
    offsets : array of int, shape (n + 1,)
        Sequence c is ``values[offsets[c]:offsets[c + 1]]``.
    displacements : array, shape (nnz, 3)
        ``r_j - r_i`` of every entry (either sign; ``method="paper"`` does not use them).
    fluid : array of bool, shape (nnz,), optional
        The entries that are fluid neighbours (the step method's fit uses them); None: all.
    constants : CaseConstants, optional
        The case constants (``dp.read(...).constants``): the step method's floor is then
        ``floor_factor x massfluid |g| dp / rho0`` (``floor_factor`` default 0.01), the
        pressure ``0.01 rho0 |g| dp`` in the units of ``s_ij``. Without them the floor is
        ``floor_factor`` times one derived from the data
        (:func:`dsph_post.detector.step.data_floor`: the median of the fitted gradient
        times the nearest-neighbour distance, the same number in a hydrostatic column),
        unless ``floor=`` gives it.
    method : {"step", "paper"}
        As ``[discontinuities] method``.
    **options
        ``step``: ``level``, ``fit``, ``floor``, ``floor_factor``, ``spike_k``,
        ``max_spikes``, ``permutations``; ``paper``: ``q``, ``sigma``, ``fdr_quantile``,
        ``coefficients``.

    Returns
    -------
    StepResult or DiscontinuityResult
        ``disc_count`` and ``disc_first`` (length n) as in the ``.vtp``: breaks, and the
        neighbours before the first one (0: none); the step method adds ``disc_pvalue``,
        ``disc_step``, ``disc_spikes`` and ``spike`` (bool per entry).
    """
    if method == "paper":
        from .wavelets.fdr import detect

        allowed = {"q", "sigma", "fdr_quantile", "coefficients"}
    elif method == "step":
        from .detector.step import FLOOR_FACTOR, detect, physical_floor

        allowed = {
            "level",
            "fit",
            "floor",
            "floor_factor",
            "spike_k",
            "max_spikes",
            "permutations",
        }
    else:
        raise SettingsError(f"detect_breaks: method must be 'step' or 'paper', got {method!r}")
    unknown = sorted(set(options) - allowed)
    if unknown:
        raise SettingsError(
            f"detect_breaks: unknown option(s) {', '.join(unknown)} for method {method!r} "
            f"(known: {', '.join(sorted(allowed))})"
        )
    if method == "paper":
        return detect(np.asarray(values, dtype=np.float64), np.asarray(offsets), **options)
    factor = float(options.pop("floor_factor", FLOOR_FACTOR))
    if options.get("floor") is None and constants is not None:
        options["floor"] = factor * physical_floor(constants)
    return detect(values, offsets, displacements, fluid, floor_factor=factor, **options)
