"""The batch: the parts of a run into an output folder, what it reuses, and how it ends.

:func:`run_pipeline` finds the run, locks the output folder and runs a :class:`Batch`:
it claims the folder (:func:`~.folder.claim_out_dir`), skips the parts whose inputs are
unchanged, computes the others on an executor (:mod:`.executors`), records each part as
it finishes (:mod:`.records`), and at the end, however it ends, writes the series, the
summary, the tracks and the manifest of everything the folder holds.
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Callable, Iterable
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .. import __version__
from ..errors import InputError, SettingsError
from ..io.atomic import remove_stale_temporaries
from ..io.discover import PERIODIC_IGNORED, PERIODIC_USED, PartEntry, RunDir, discover
from ..io.lock import lock_folder
from ..outputs import load_manifest
from ..settings import Settings
from ..stages import Stage, plan
from ..tracks import SIDECAR_KEY, rebuild_tracks, sidecar_cache
from . import executors
from .folder import (
    OWNED_DIRS,
    check_out_dir,
    claim_out_dir,
    identity,
    left_note,
    listed_outputs,
    series_damage,
    sweep,
    write_series,
)
from .intact import damage, file_crc32
from .part import inputs_of, require_constants
from .records import RECORDS, PartRecord, RecordLog, load_state, save_manifest
from .track_order import TrackOrder

log = logging.getLogger(__name__)


@dataclass
class PartOutcome:
    """What happened to one part."""

    part: int
    status: str  # "done", "skipped" (unchanged), "failed"
    message: str = ""
    row: dict[str, Any] = field(default_factory=dict)


@dataclass
class RunResult:
    """What a batch did."""

    out_dir: Path
    run: RunDir
    stages: list[Stage]
    outcomes: list[PartOutcome]
    pvd: Path | None
    summary: Path
    seconds: float
    warnings: list[str] = field(default_factory=list)
    #: Peak resident memory (MiB) of each process that computed a part of this batch, by
    #: ``"pid@host"`` (the main process itself when it ran the parts serially).
    peak_rss_mib: dict[str, float] = field(default_factory=dict)

    @property
    def failed(self) -> list[PartOutcome]:
        """The parts that could not be processed."""
        return [o for o in self.outcomes if o.status == "failed"]

    def counts(self) -> dict[str, int]:
        """Parts per status."""
        out = {"done": 0, "skipped": 0, "failed": 0}
        for o in self.outcomes:
            out[o.status] += 1
        return out


class Terminated(BaseException):
    """Raised in the main process on SIGTERM (the CLI installs the handler), like Ctrl-C."""


#: The signals whose handler ran (the CLI's appends the name before raising): a batch
#: that catches the exception clears it; one lost on the way (raised inside a finaliser,
#: whose exceptions Python prints and drops) is raised again when the next part is done.
PENDING: list[str] = []


def raise_pending() -> None:
    """Raise the exception of a signal :data:`PENDING` holds (one that was lost)."""
    if PENDING:
        raise KeyboardInterrupt() if PENDING[0] == "SIGINT" else Terminated()


class BatchInterrupted(Exception):
    """The batch was stopped by SIGINT or SIGTERM; the finished parts were saved.

    Attributes
    ----------
    result : RunResult
        What was saved: the ``.pvd`` and ``summary.csv`` list exactly those parts.
    signal_name : str
        ``"SIGINT"`` or ``"SIGTERM"``.
    total : int
        The number of parts the batch was asked for.
    """

    def __init__(self, result: RunResult, signal_name: str, total: int, again: str = "") -> None:
        self.result, self.signal_name, self.total = result, signal_name, total
        saved = sum(1 for r in result.outcomes if r.status != "failed")
        self.saved, self.again = saved, again
        super().__init__(
            f"interrupted ({signal_name}): {saved} of {total} parts saved"
            f"{'; ' + again if again else ''}; the same command resumes"
        )


def signal_name(exc: BaseException) -> str | None:
    """The signal (``"SIGINT"``, ``"SIGTERM"``) whose exception ``exc`` is, else None.

    Also through a SystemError numba wrapped one in (raised while compiled code ran, or
    while it loaded a cached kernel); None for any other exception.
    """
    for _ in range(20):
        if isinstance(exc, KeyboardInterrupt):
            return "SIGINT"
        if isinstance(exc, Terminated):
            return "SIGTERM"
        if not isinstance(exc, SystemError):
            return None
        exc = exc.__cause__ or exc.__context__
    return None


@contextmanager
def signals_deferred(again: list[str] | None = None):
    """SIGINT and SIGTERM held back (main thread) until the block ends, then raised.

    Around the writes that make the folder consistent (:meth:`Batch._finish`): a signal
    there waits for them instead of leaving ``summary.csv`` behind the manifest. The
    handlers are swapped for one that notes the signal (a mask of the main thread would
    not do: the kernel then delivers the signal to another thread, numba's or tqdm's, and
    Python runs its handler on the main thread all the same); at the end the handlers
    are put back and the first signal noted is raised again (:func:`signal.raise_signal`:
    a handler's exception, or the default action).

    ``again``: the batch is stopping on a signal already: the names of those noted are
    added to it instead (a second Ctrl-C while the finished parts are saved; said in the
    closing line, :class:`BatchInterrupted`).
    """
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    held: list[int] = []

    def hold(signum, frame) -> None:
        held.append(signum)

    before = {}
    try:
        for signum in (signal.SIGINT, signal.SIGTERM):
            before[signum] = signal.signal(signum, hold)
        yield
    finally:
        for signum, handler in before.items():
            signal.signal(signum, handler)
        if held and again is not None:
            again.extend(signal.Signals(signum).name for signum in held)
        elif held:
            signal.raise_signal(held[0])


def usable_cores() -> int:
    """The CPU cores this process may run on (its affinity where the platform says)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - macOS, Windows
        return os.cpu_count() or 1


def jobs_warning(settings: Settings, jobs: int) -> list[str]:
    """A warning when the batch's ``jobs`` worker processes are more than the cores."""
    cores = usable_cores()
    if settings.run.scheduler or jobs <= cores:
        return []
    return [
        f"--jobs {settings.run.jobs} on {cores} usable core(s): the {jobs} workers share "
        f"them, so no more than {cores} parts run at once (each worker holds its own part "
        f"in memory)"
    ]


def run_warnings(
    run: RunDir, entries: list[PartEntry], settings: Settings | None = None
) -> list[str]:
    """The run's warnings but those a selected part's failure repeats (one message each).

    With ``[neighbours] periodic = false`` the periodic domain's warning says the period
    is ignored (not that neighbours are found across it).
    """
    failing = {str(InputError(e.path, e.problem)) for e in entries if e.problem}
    out = [w for w in run.warnings if w not in failing]
    if settings is not None and not settings.neighbours.periodic:
        out = [
            w[: -len(PERIODIC_USED)] + PERIODIC_IGNORED
            if w.startswith("periodic domain") and w.endswith(PERIODIC_USED)
            else w
            for w in out
        ]
    return out


def constants_dict(run: RunDir) -> dict[str, Any]:
    """The case constants as the manifest holds them."""
    c = run.constants
    if c is None:
        return {}
    keys = ("h", "dp", "b", "gamma", "rho0", "massfluid", "massbound", "visco")
    out = {k: getattr(c, k) for k in keys}
    out.update(
        cs0=c.cs0,
        visco_bound_factor=c.visco_bound_factor,
        kernel=c.kernel_name,
        gravity=list(c.gravity),
        periodic=[list(v) for v in c.periodic],
    )
    return out


@dataclass
class Batch:
    """One batch in a locked output folder (:func:`run_pipeline` makes it).

    Attributes
    ----------
    work : executors.Work
        The run, the settings, the stages and the output folder.
    entries : list of PartEntry
        The parts selected.
    force : bool
        Recompute them even when unchanged; replace a folder made with other settings.
    on_part, on_start : callable or None
        See :func:`run_pipeline`.
    lock_note : str
        The lock's note for the run's warnings (a stale lock taken over), or "".
    """

    work: executors.Work
    entries: list[PartEntry]
    force: bool = False
    on_part: Callable[[PartOutcome], None] | None = None
    on_start: Callable[[int], None] | None = None
    lock_note: str = ""
    records: dict[int, PartRecord] = field(default_factory=dict)
    outcomes: list[PartOutcome] = field(default_factory=list)
    peaks: dict[str, float] = field(default_factory=dict)
    manifest: dict[str, Any] = field(default_factory=dict)
    log: RecordLog | None = None
    gone: list[int] = field(default_factory=list)
    listed: set[str] = field(default_factory=set)

    @property
    def out_dir(self) -> Path:
        """The output folder."""
        return self.work.out_dir

    def run(self, start: float) -> RunResult:
        """Claim the folder, skip or compute each part, then write what the folder holds."""
        out_dir, run = self.out_dir, self.work.run
        remove_stale_temporaries(out_dir, *(out_dir / name for name in (*OWNED_DIRS, RECORDS)))
        earlier = self._claim()
        self.log = RecordLog(out_dir)
        # --force recomputes the selected parts; the others of the same run stay in the series.
        reusable = {} if self.force else earlier
        # Parts of an earlier batch that this one does not touch stay in the series.
        # (Not one whose outputs were deleted since: the series lists only files present.)
        selected = {e.number for e in self.entries}
        kept = {}
        for n, p in earlier.items():
            if n in selected or not all((out_dir / rel).is_file() for rel in p.outputs.values()):
                continue
            problem = damage(out_dir, p)
            if problem:  # not selected, so not recomputed: dropped, and said
                self.manifest["warnings"].append(
                    f"part {n:04d} dropped: its output {problem}; a run that selects it "
                    "computes it again"
                )
            else:
                kept[n] = p
        self.gone = self._inputs_gone(kept)
        for n in self.gone if self.force else ():
            del kept[n]  # --force: the folder describes the input as it is now
        self.records = dict(kept)
        if self.on_start is not None:
            self.on_start(len(self.entries))
        interrupted: str | None = None
        try:
            todo = self._skip_unchanged(reusable)
            jobs = max(1, min(self.work.settings.run.jobs, len(todo)))
            self.manifest["warnings"].extend(jobs_warning(self.work.settings, jobs))
            self._save()  # what the folder holds as the computing starts
            # each .vtp gets its track arrays as soon as the parts before it are done
            numbers = [e.number for e, _ in todo]
            self.work.tracks = TrackOrder(
                self.out_dir,
                self.records,
                numbers,
                self.work.settings.output.vtp,
                on_change=self.log.write,
            )
            if jobs == 1 and not self.work.settings.run.scheduler:
                executors.run_serial(self.work, todo, self._done_with)
            elif todo:
                executors.run_in_pool(self.work, jobs, todo, self._done_with)
        except (KeyboardInterrupt, Terminated, SystemError) as exc:
            interrupted = signal_name(exc)
            if interrupted is None:
                raise
            PENDING.clear()
        finally:
            series: list = []
            again = self.work.signals_again
            while not series:  # a signal before the deferral began: the folder is finished
                try:
                    with signals_deferred(again if interrupted else None):
                        if interrupted:
                            self._count_unreported(set(kept))
                        series.extend(self._finish())
                except (KeyboardInterrupt, Terminated) as exc:  # held till the folder was done
                    if interrupted:
                        again.append(signal_name(exc) or "")
                    interrupted = interrupted or signal_name(exc)
                    PENDING.clear()
            pvd, summary = series
        result = RunResult(
            out_dir=out_dir,
            run=run,
            stages=self.work.stages,
            outcomes=self.outcomes,
            pvd=pvd,
            summary=summary,
            seconds=time.perf_counter() - start,
            warnings=list(self.manifest["warnings"]),
            peak_rss_mib=self.peaks,
        )
        if interrupted:
            raise BatchInterrupted(result, interrupted, len(self.entries), self._again_note())
        return result

    def _again_note(self) -> str:
        """What a signal after the one that stopped the batch did ("" if none came)."""
        names = [n for n in self.work.signals_again if n]
        if not names:
            return ""
        said = "then " + " and ".join(dict.fromkeys(names))
        halted = self.work.halted
        if halted:
            return f"{said}: the {halted} part(s) running stopped, not saved"
        return f"{said}: held until the finished parts were saved"

    def _claim(self) -> dict[int, PartRecord]:
        """Claim the folder, set the manifest's header; the done parts of the one it holds."""
        run, settings, stages = self.work.run, self.work.settings, self.work.stages
        stage_names = [s.name for s in stages]
        ident = identity(run, settings, stage_names)
        state = load_state(self.out_dir)
        self.listed = listed_outputs(state)
        old = claim_out_dir(self.out_dir, state, ident, settings, self.force)
        repaired = series_damage(self.out_dir, load_manifest(self.out_dir) if old else None)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        earlier: dict[int, PartRecord] = {}
        for p in (old or {}).get("parts", []):
            record = PartRecord.from_dict(p)
            if record is not None and record.done:
                earlier[record.part] = record
        self.manifest = {
            "tool": "dsph-post",
            "version": __version__,
            "case": run.case_name,
            "input": ident["input"],
            "source_format": run.fmt,
            "source_series": ident["source_series"],
            "dim": run.constants.dim,
            "data2d_posy": run.constants.data2d_posy,
            "constants": constants_dict(run),
            "settings": settings.to_dict(),
            "settings_fingerprint": ident["settings_fingerprint"],
            "stages": stage_names,
            "arrays": {s.name: list(s.arrays) for s in stages},
            "warnings": run_warnings(run, self.entries, settings)
            + settings.warnings(stage_names)
            + ([self.lock_note] if self.lock_note else [])
            + repaired,
            "parts": [],
        }
        return earlier

    def _inputs_gone(self, kept: dict[int, PartRecord]) -> list[int]:
        """The kept parts whose input the run no longer has, with the run's warning on them.

        Their results stay (an input deleted to save space must not cost its results) but
        are marked: a warning on every run, the note of their ``summary.csv`` row and the
        manifest's ``inputs_gone``; ``--force`` removes them.
        """
        present = {e.number for e in self.work.run.parts}
        gone = sorted(n for n in kept if n not in present)
        if gone:
            names = _numbers(gone)
            if self.force:
                note = f"removed the results of {len(gone)} part(s) whose input is gone: {names}"
            else:
                note = (
                    f"{len(gone)} part(s) kept from an earlier run whose input is gone: {names} "
                    f"(marked in summary.csv; --force removes them)"
                )
            self.manifest["warnings"].append(note)
        return gone

    def _skip_unchanged(self, reusable: dict[int, PartRecord]) -> list[executors.Todo]:
        """Keep each part whose inputs and outputs are as recorded; the others, to compute.

        A part with nothing to reuse is fingerprinted where it is computed (a worker).
        """
        todo: list[executors.Todo] = []
        work = self.work
        for entry in self.entries:
            prev = reusable.get(entry.number)
            inputs = None if prev is None else inputs_of(work.run, entry, work.stages, work.digests)
            same = prev is not None and prev.inputs == inputs
            problem = damage(self.out_dir, prev) if same else ""
            if problem:  # never trusted: computed again, and said
                self.manifest["warnings"].append(
                    f"part {entry.number:04d} recomputed: its output {problem}"
                )
            if same and not problem:
                self.records[entry.number] = prev
                outcome = PartOutcome(entry.number, "skipped", "unchanged", prev.summary)
                self._report(outcome, prev.warnings())
            else:
                todo.append((entry, inputs))
        return todo

    def _done_with(self, record: PartRecord) -> None:
        """A part finished (done or failed): record it, then report it."""
        if self.records.get(record.part) is record:
            return  # collected already (an interrupt came while it was being reported)
        self.records[record.part] = record
        worker = record.worker or {}
        if worker.get("peak_rss_mib") is not None:
            key = f"{worker['pid']}@{worker['host']}"
            self.peaks[key] = max(self.peaks.get(key, 0.0), worker["peak_rss_mib"])
        self.log.write(record)
        raise_pending()  # a signal lost since the last part stops the batch here (it is saved)
        if record.done:
            outcome = PartOutcome(record.part, "done", "", record.summary)
            timing = ", ".join(
                f"{k[len('seconds_') :]} {v:.3f} s"
                for k, v in record.summary.items()
                if k.startswith("seconds_")
            )
            if worker.get("peak_rss_mib") is not None:
                timing += f"; process {worker['pid']} peak RSS {worker['peak_rss_mib']:.0f} MiB"
            log.info("part %04d done: %s", record.part, timing)
        else:
            outcome = PartOutcome(record.part, "failed", record.error)
        self._report(outcome, record.warnings())

    def _report(self, outcome: PartOutcome, notes: list[str]) -> None:
        for note in notes:
            if note not in self.manifest["warnings"]:
                self.manifest["warnings"].append(note)
        self.outcomes.append(outcome)
        if self.on_part is not None:
            self.on_part(outcome)

    def _count_unreported(self, kept: set[int]) -> None:
        """A signal between a part's record and its outcome: the part is saved, so counted."""
        reported = {o.part for o in self.outcomes}
        for n in sorted(set(self.records) - reported - kept):
            r = self.records[n]
            status = "done" if r.done else "failed"
            self.outcomes.append(PartOutcome(n, status, r.error, r.summary))

    def _save(self) -> None:
        self.manifest["parts"] = [self.records[n] for n in sorted(self.records)]
        save_manifest(self.out_dir, self.manifest)

    def _finish(self) -> tuple[Path | None, Path]:
        """Whatever happened, the folder's series, summary and tracks describe what it holds."""
        out_dir, settings = self.out_dir, self.work.settings
        left = sweep(out_dir, self.records, self.work.run.case_name, self.listed)
        note = left_note(left)
        if note and note not in self.manifest["warnings"]:
            self.manifest["warnings"].append(note)
        gone = [] if self.force else [n for n in self.gone if n in self.records]
        if gone:
            self.manifest["inputs_gone"] = gone
        self._save()  # before the series: a sidecar that cannot be read stops them
        pvd, summary = write_series(
            out_dir, self.work.run.case_name, self.records, settings, gone=gone
        )
        # tracks.csv and the .vtp track arrays from every part the folder holds
        parts = {
            n: (r.outputs[SIDECAR_KEY], r.vtp, r.track_digest)
            for n, r in self.records.items()
            if r.done and SIDECAR_KEY in r.outputs
        }
        for n, digest in rebuild_tracks(out_dir, parts, settings.output.compressor).items():
            record = self.records[n]
            record.track_digest = digest
            record.vtp_crc32 = file_crc32(out_dir / record.vtp)  # what it holds now
        self._save()
        self.log.clear()  # the manifest holds every record now
        return pvd, summary


def check_tensile(run: RunDir, settings: Settings, stages: list[Stage]) -> None:
    """Refuse ``movement.tensile`` on a case whose kernel is not the cubic spline.

    A :class:`SettingsError` before any part is read (``kernel.name = "case"``: the case's
    kernel is known once the case is read). The explicit kernel names are checked with
    the settings (:meth:`Settings.validate`).
    """
    if not any(s.name == "movement" for s in stages) or not settings.movement.tensile:
        return
    if settings.kernel.name == "case" and run.constants.kernel_name != "cubic":
        source = run.constants_source or run.root
        raise SettingsError(
            f"movement.tensile = true is the cubic spline's correction, but the case's kernel "
            f'is {run.constants.kernel_name} ({source}): set kernel.name = "cubic" or '
            "movement.tensile = false"
        )


def _numbers(parts: list[int]) -> str:
    """Part numbers for a message: the first ten, then how many more."""
    text = ", ".join(f"{n:04d}" for n in parts[:10])
    return text + (f" and {len(parts) - 10} more" if len(parts) > 10 else "")


def run_pipeline(
    path: str | Path,
    out_dir: str | Path,
    settings: Settings | None = None,
    parts: str | None = None,
    requests: Iterable[str] | None = None,
    force: bool = False,
    on_part: Callable[[PartOutcome], None] | None = None,
    on_start: Callable[[int], None] | None = None,
) -> RunResult:
    """Process the parts of the run at ``path`` into ``out_dir``.

    Parameters
    ----------
    path : str or Path
        A run directory, a folder of part files, or one part file.
    out_dir : str or Path
        Where the outputs go (created; must not be a folder holding input files). A folder
        made by a batch with other input, series, stages, settings or tool version is
        refused unless ``force``; one made with the same ones is added to: its ``.pvd``
        and ``summary.csv`` then list every part it holds.
    settings : Settings, optional
        Defaults when None.
    parts : str, optional
        Part selection (``"3"``, ``"2-7"``, ``"0,4,9"``).
    requests : iterable of str, optional
        Stage or array names; only the stages they need run. None: every stage.
    force : bool
        Recompute the selected parts even when the manifest says they are unchanged, and
        replace the results of a folder made with other settings.
    on_part : callable, optional
        Called with each part's :class:`PartOutcome` (the CLI's progress bar).
    on_start : callable, optional
        Called once with the number of parts selected, before the first is processed.

    Raises
    ------
    BatchInterrupted
        On SIGINT (KeyboardInterrupt) or SIGTERM (:class:`Terminated`), after the finished
        parts' ``.pvd`` and ``summary.csv`` are written.
    SettingsError
        Among others: ``settings.run.scheduler`` set without dask.distributed installed
        (before anything is written), a scheduler that cannot be reached.
    """
    start = time.perf_counter()
    settings = (settings or Settings()).validate()
    if settings.run.scheduler:
        executors.require_distributed()
    out_dir = Path(out_dir)
    run = discover(
        path,
        source=settings.input.source or None,
        merge_extra=settings.input.merge_extra,
        case=settings.input.case or None,
    )
    require_constants(run)
    stages = plan(requests)
    check_tensile(run, settings, stages)
    check_out_dir(run, out_dir)
    entries = run.select(parts)
    if out_dir.exists() and not out_dir.is_dir():
        raise SettingsError(f"{out_dir}: -o names an existing file, not a folder")
    out_dir.mkdir(parents=True, exist_ok=True)
    # One batch at a time in a folder (docs/outputs.md): two at once mixed their results.
    lock = lock_folder(out_dir)
    try:
        batch = Batch(
            work=executors.Work(run, settings, stages, out_dir),
            entries=entries,
            force=force,
            on_part=on_part,
            on_start=on_start,
            lock_note=lock.note or "",
        )
        with sidecar_cache():  # the sidecars it writes are read back from memory
            return batch.run(start)
    finally:
        with signals_deferred():  # the lock file goes whatever comes
            lock.release()
