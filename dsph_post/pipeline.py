"""The batch over a run directory: read each part, run the requested stages, write outputs.

Outputs (METHOD.md section 7), all written atomically (temporary file, then rename):

- ``OUT/vtp/<case>_NNNN.vtp``: every input array and every stage array, ``TimeValue``;
- ``OUT/<case>.pvd``: the ParaView time series with the physical times;
- ``OUT/summary.csv``: one row per part;
- ``OUT/parts/<case>_NNNN_<table>.csv``: per-part tables (the flagged particles, ...);
- ``OUT/parts/<case>_NNNN_track.npz`` and ``OUT/tracks.csv``: particles followed across
  the folder's parts by Idp (dsph_post/tracks.py, rebuilt after every batch);
- ``OUT/manifest.json``: tool version, settings, input fingerprints and each part's
  summary row, rewritten after every part (at most every ``MANIFEST_MIN_INTERVAL``; in a
  long run, once a save takes long, at a pace bounded by its cost: ``MANIFEST_PACE``)
  and at the end, so an interrupted batch resumes where it stopped and an unchanged part
  is skipped on a re-run.

A part that cannot be read is reported (``status = failed`` with the message) and the
batch goes on; the caller decides the exit code. Inputs are only ever opened for reading.
Readers of the folder (``plot``, ``paraview``, ``dsph_post.open_output``) open it through
:mod:`dsph_post.outputs`, the one model of its files.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import signal
import sys
import time
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Executor, Future, ProcessPoolExecutor, wait
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from . import __version__
from .errors import InputError, SettingsError
from .frame import FLUID, Frame
from .io.atomic import (
    remove_stale_temporaries,
    write_csv_atomic,
    write_text_atomic,
)
from .io.discover import FLUID_ONLY_WARNING, PartEntry, RunDir, discover, fluid_only
from .io.lock import lock_folder
from .io.vtp import write_pvd, write_vtp
from .outputs import MANIFEST, SUMMARY, load_manifest, series_file
from .settings import BATCH_SECTIONS, Settings
from .sph._compiled import WRITER_BUSY, one_thread
from .stages import PartContext, Stage, plan, run_stages
from .timeline import RunTimeline
from .tracks import (
    SIDECAR_KEY,
    TRACKS,
    PublishedPrefix,
    TrackOrder,
    TrackPrefix,
    add_track_arrays,
    rebuild_tracks,
    sidecar_arrays,
    sidecar_cache,
    track_digest_of,
    write_sidecar,
)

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


def file_digest(path: Path) -> str:
    """SHA-256 of a file's bytes (the input fingerprint)."""
    h = hashlib.sha256()
    with path.open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _inputs_of(
    run: RunDir,
    entry: PartEntry,
    stages: list[Stage],
    digests: dict[Path, tuple[str, str]] | None = None,
) -> dict[str, str]:
    """Fingerprints of what a part's results depend on.

    Its files, the constants, and its time (which may come from Run.out or TimeOut, so a
    new Run.out changes it); with a stage that reads the parts around it (``movement``),
    also those parts' files and times (the next part in any series and in the primary
    one, and the previous part where there is no next). ``digests``: the files' resolved
    paths and digests already taken in this batch, by path (added to), so a part's file
    read as the one after the last part is not hashed again.
    """
    files = [entry.path, *entry.secondary]
    if run.constants_source is not None:
        files.append(run.constants_source)
    times = {"time": entry}
    if any(s.reads_adjacent for s in stages):
        timeline = RunTimeline(run, entry)
        for same in (False, True):
            for step in (+1, -1):
                other = timeline.adjacent(step, same)
                if other is not None:
                    near = run.entry(other)
                    files.append(near.path)
                    times[f"time_{other:04d}"] = near
                    break
    if digests is None:
        digests = {}
    for p in dict.fromkeys(files):
        if p not in digests:
            digests[p] = (str(p.resolve()), file_digest(p))
    inputs = dict(digests[p] for p in dict.fromkeys(files))
    for key, part in times.items():
        inputs[key] = f"{part.time!r} ({part.time_source})"
    return inputs


def _check_out_dir(run: RunDir, out_dir: Path) -> None:
    out = out_dir.resolve()
    inputs = {p.resolve() for s in run.series for p in s.files.values()}
    if run.constants_source is not None:
        inputs.add(run.constants_source.resolve())
    if out in {p.parent for p in inputs}:
        raise SettingsError(
            f"output folder {out_dir} holds input files: choose another -o so inputs stay untouched"
        )


def _json_safe(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def manifest_text(manifest: dict[str, Any], cache: dict[int, tuple] | None = None) -> str:
    """The manifest as JSON: indented, but each part's record on one line.

    It is saved after every part (:data:`MANIFEST_PACE`), so its cost grows with the parts
    done: with ``json.dumps(indent=1)`` (the json module's pure-Python encoder: ``indent``
    turns off its C one) a 101-part run spent 2.8 s of 8.4 s in it (cProfile), more than in its
    stages. The records are written by the C encoder, one line each; the values are those
    of :func:`_json_safe` (non-finite floats as null) and ``json.loads`` gives the same
    data back. ``cache`` (kept by the caller from one save to the next) holds each
    record's line by the record's identity, so a save encodes only the records that are
    new or changed since the last: a record is encoded again when it is another object
    or when a value at its top level was replaced or added (``track_digest``, given after
    the part was written). Nothing changes a record's nested values in place (a record is
    made whole by :func:`write_part` or :func:`_failed_record`, or read back from the
    manifest).
    """
    lines = []
    for key, value in manifest.items():
        name = json.dumps(key)
        if key == "parts" and value:
            records = []
            held: dict[int, tuple] = {}
            for record in value:
                shape = tuple((k, id(v)) for k, v in record.items())
                known = (cache or {}).get(id(record))
                if known is not None and known[0] is record and known[1] == shape:
                    line = known[2]
                else:
                    line = json.dumps(_json_safe(record))
                held[id(record)] = (record, shape, line)  # the record kept: its id stays its
                records.append(line)
            if cache is not None:
                cache.clear()
                cache.update(held)
            lines.append(f"{name}: [\n  " + ",\n  ".join(records) + "\n ]")
        else:
            lines.append(f"{name}: " + json.dumps(_json_safe(value), indent=1).replace("\n", "\n "))
    return "{\n " + ",\n ".join(lines) + "\n}"


def _constants_dict(run: RunDir) -> dict[str, Any]:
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


def _require_constants(run: RunDir) -> None:
    if run.constants is None:
        raise InputError(
            run.root,
            "no case constants (case XML, Part_Head.ibi4 or bi4 part): h is unknown; give "
            "--case <Case>.xml (or its Part_Head.ibi4)",
        )


def process_part(
    run: RunDir,
    entry: PartEntry,
    settings: Settings,
    stages: list[Stage],
    frame: Frame | None = None,
) -> PartContext:
    """Read one part and run ``stages`` on it (no output written).

    ``frame``: the part already read (``dsph_post.analyse``; a serial batch's part that
    the part before it read for ``movement``, :meth:`RunTimeline.loaded`), so it is not
    read again.
    """
    _require_constants(run)
    start = time.perf_counter()
    if frame is None:
        frame = run.load(entry)
    ctx = PartContext(
        frame=frame,
        constants=run.constants,
        settings=settings,
        timeline=RunTimeline(run, entry),
    )
    ctx.seconds["read"] = time.perf_counter() - start
    if not np.any(frame.ptype == FLUID):
        ctx.stats["note"] = "no fluid particles"
        frame.notes.append(f"{entry.path.name}: no fluid particles, nothing to analyse")
    return run_stages(ctx, stages)


def _summary_row(ctx: PartContext, entry: PartEntry) -> dict[str, Any]:
    frame = ctx.frame
    row: dict[str, Any] = {
        "part": entry.number,
        "time": frame.time,
        "n_particles": frame.n,
        "n_fluid": int(np.count_nonzero(frame.fluid)),
        "fluid_only": fluid_only(frame),
        "press_source": frame.press_source,
        "mass_source": frame.mass_source,
    }
    row.update(ctx.stats)
    for name, sec in ctx.seconds.items():
        row[f"seconds_{name}"] = round(sec, 6)
    return row


def _write_part_outputs(
    out_dir: Path,
    case: str,
    ctx: PartContext,
    entry: PartEntry,
    settings: Settings,
    track_prefix: TrackPrefix | PublishedPrefix | None = None,
) -> tuple[dict[str, str], str | None]:
    """Write one part's files; ``(outputs, digest of the track arrays its .vtp holds)``.

    ``track_prefix``: the sums over the folder's parts before this one
    (:class:`~dsph_post.tracks.TrackOrder`), so the ``.vtp`` gets its track arrays now; a
    :class:`~dsph_post.tracks.PublishedPrefix` may have none yet (the ``.vtp`` is then
    written without them). The ``.vtp`` is written last, to give the parts before this one
    the most time to finish.
    """
    frame = ctx.frame
    written: dict[str, str] = {}
    stem = f"{case}_{entry.number:04d}"
    # particles followed across parts (dsph_post/tracks.py): this part's sidecar
    sidecar = sidecar_arrays(frame.idp, ctx.arrays)
    if sidecar is not None:
        rel = f"parts/{stem}_track.npz"
        write_sidecar(out_dir / rel, sidecar)
        written[SIDECAR_KEY] = rel
    if settings.output.flagged_csv:
        for name, table in ctx.tables.items():
            rel = f"parts/{stem}_{name}.csv"
            write_csv_atomic(out_dir / rel, table)
            written[name] = rel
    track_digest = None
    if settings.output.vtp:
        rel = f"vtp/{stem}.vtp"
        arrays = frame.arrays()
        for name, values in ctx.arrays.items():
            if name in arrays:
                # a stage recomputes an input array (Vor from PartVTK): keep both
                arrays[f"{name}_input"] = arrays.pop(name)
            arrays[name] = values
        track = None
        if track_prefix is not None and sidecar is not None:
            track = track_prefix.values(sidecar)
        if track is not None:
            arrays.update(track)
            track_digest = track_digest_of(track)
        fields = {
            "TimeValue": np.array([frame.time], dtype=np.float64),
            "PartNumber": np.array([entry.number], dtype=np.int32),
        }
        write_vtp(out_dir / rel, frame.pos, arrays, fields, compressor=settings.output.compressor)
        written["vtp"] = rel
    return written, track_digest


def compute_part(
    run: RunDir,
    entry: PartEntry,
    inputs: dict[str, str] | None,
    settings: Settings,
    stages: list[Stage],
    out_dir: Path,
    track_prefix: TrackPrefix | PublishedPrefix | None = None,
) -> dict[str, Any]:
    """Process one part and write its outputs; returns its manifest record.

    ``track_prefix``: see :func:`_write_part_outputs` (from :meth:`TrackOrder.before`).

    A part that cannot be read gives a ``failed`` record with the message. Runs in a worker
    process when ``run.jobs > 1`` or on a dask worker (``run.scheduler``), so it touches
    only this part's own files and returns only this small record (the arrays stay in the
    worker). The record's ``worker`` says which process made the part and its peak
    resident memory so far (:func:`worker_memory`). A serial batch calls its two halves,
    :func:`process_part` and :func:`write_part`, itself (:func:`_run_serial`).
    ``inputs`` None: :func:`_inputs_of` them here.
    """
    if inputs is None:
        inputs = _inputs_of(run, entry, stages)
    try:
        ctx = process_part(run, entry, settings, stages)
    except InputError as exc:
        return _failed_record(entry, inputs, exc)
    return write_part(run, entry, inputs, settings, out_dir, ctx, track_prefix)


def _failed_record(entry: PartEntry, inputs: dict[str, str], exc: InputError) -> dict[str, Any]:
    return {
        "part": entry.number,
        "time": entry.time,
        "status": "failed",
        "error": str(exc),
        "inputs": inputs,
        "worker": worker_memory(),
    }


def write_part(
    run: RunDir,
    entry: PartEntry,
    inputs: dict[str, str],
    settings: Settings,
    out_dir: Path,
    ctx: PartContext,
    track_prefix: TrackPrefix | PublishedPrefix | None = None,
) -> dict[str, Any]:
    """Write the files of a part :func:`process_part` computed; returns its manifest record.

    Touches only this part's own files, so it may run on a thread beside the next part's
    stages (:func:`_run_serial`).
    """
    try:
        written, track_digest = _write_part_outputs(
            out_dir, run.case_name, ctx, entry, settings, track_prefix
        )
    except InputError as exc:
        return _failed_record(entry, inputs, exc)
    record = {
        "part": entry.number,
        "time": ctx.frame.time,
        "status": "done",
        "n_particles": ctx.frame.n,
        "vtp": written.get("vtp"),
        "inputs": inputs,
        "outputs": written,
        "summary": _summary_row(ctx, entry),
        "notes": list(ctx.frame.notes),
        "worker": worker_memory(),
    }
    if track_digest is not None:
        record["track_digest"] = track_digest  # rebuild_tracks rewrites it only if it differs
    return record


def worker_memory() -> dict[str, Any]:
    """The calling process and its peak resident set size so far (``ru_maxrss``).

    Returns
    -------
    dict
        ``{"pid": int, "host": str, "peak_rss_mib": float}``; ``peak_rss_mib`` is None
        where :mod:`resource` does not exist (Windows). A forked worker's peak starts at
        its size when forked, not at its parent's peak (Linux), so it is the worker's own.
    """
    import platform

    try:
        import resource
    except ImportError:  # pragma: no cover - Windows
        peak = None
    else:
        # ru_maxrss is in KiB on Linux, in bytes on macOS
        unit = 1 if sys.platform == "darwin" else 1024
        peak = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * unit / 2**20, 1)
    return {"pid": os.getpid(), "host": platform.node(), "peak_rss_mib": peak}


def _part_warnings(record: dict[str, Any]) -> list[str]:
    """The run-summary warnings a part's record carries (also for a skipped part)."""
    notes = list(record.get("notes", []))
    if record.get("summary", {}).get("fluid_only"):
        notes.insert(0, FLUID_ONLY_WARNING)
    return notes


class Terminated(BaseException):
    """Raised in the main process on SIGTERM (the CLI installs the handler), like Ctrl-C."""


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

    def __init__(self, result: RunResult, signal_name: str, total: int):
        self.result, self.signal_name, self.total = result, signal_name, total
        saved = sum(1 for r in result.outcomes if r.status != "failed")
        self.saved = saved
        super().__init__(
            f"interrupted ({signal_name}): {saved} of {total} parts saved; the same command resumes"
        )


def summary_columns() -> list[str]:
    """The columns of ``summary.csv``, the same on every run (docs/outputs.md).

    Base columns, then every registered stage's declared statistics in registry order,
    then ``seconds_read`` and ``seconds_<stage>`` for every registered stage, then
    ``error``. A stage that did not run leaves its columns empty.
    """
    from .stages import registry

    stages = registry()
    cols = list(BASE_COLUMNS)
    for stage in stages.values():
        cols.extend(c for c in stage.stats if c not in cols)
    cols.append("seconds_read")
    cols.extend(f"seconds_{name}" for name in stages)
    cols.append("error")
    return cols


#: The first columns of ``summary.csv`` (docs/outputs.md).
BASE_COLUMNS = (
    "part",
    "time",
    "status",
    "n_particles",
    "n_fluid",
    "fluid_only",
    "press_source",
    "mass_source",
    "note",
)


def _flatten(values: Any, prefix: str = "") -> dict[str, Any]:
    if not isinstance(values, dict):
        return {prefix: values}
    out: dict[str, Any] = {}
    for k, v in values.items():
        out.update(_flatten(v, f"{prefix}.{k}" if prefix else str(k)))
    return out


def _identity(run: RunDir, settings: Settings, stage_names: list[str]) -> dict[str, Any]:
    """What must be equal for two batches to share an output folder."""
    return {
        "version": __version__,
        "input": str(run.root.resolve()),
        "source_series": run.primary.label if run.primary else "",
        "stages": stage_names,
        "settings_fingerprint": settings.fingerprint(stage_names),
    }


def _differences(old: dict[str, Any], new: dict[str, Any], settings: Settings) -> list[str]:
    """Human-readable list of what differs between an old manifest and this batch."""
    out = []
    if old.get("version") != new["version"]:
        out.append(f"dsph-post {old.get('version')} -> {new['version']}")
    if old.get("input") != new["input"]:
        out.append(f"input {old.get('input')} -> {new['input']}")
    if old.get("source_series") != new["source_series"]:
        out.append(f"series {old.get('source_series')} -> {new['source_series']}")
    if old.get("stages") != new["stages"]:
        was = "+".join(old.get("stages") or []) or "?"
        out.append(f"stages {was} -> {'+'.join(new['stages'])}")
    if old.get("settings_fingerprint") != new["settings_fingerprint"]:
        keep = set(BATCH_SECTIONS) - {"run"} | set(new["stages"]) | set(old.get("stages") or [])
        was = _flatten({k: v for k, v in (old.get("settings") or {}).items() if k in keep})
        now = _flatten({k: v for k, v in settings.to_dict().items() if k in keep})
        changed = [
            f"{k} {was.get(k, '(unset)')!r} -> {now.get(k, '(unset)')!r}"
            for k in sorted(set(was) | set(now))
            if was.get(k) != now.get(k)
        ]
        if changed:
            out.extend(changed)
        elif old.get("stages") == new["stages"]:  # a stage change explains the fingerprint
            out.append("settings")
    return out


#: A batch saves its manifest after a part only once the time since the last save is this
#: many times what that save took, so the saves take at most about a 30th of the batch.
#: The manifest grows with the parts (about 3-4 KB a record) and each save writes every
#: record's line, encoding only the new and changed ones (:func:`manifest_text`): 12-14 ms
#: at 1,000 parts, 24-32 ms at 2,000 (``python -m benchmarks manifest``), where a part of
#: the v5.4 sloshing tank (4,928 fluid particles) takes about 20 ms in a batch.
#: Until a run is that long every part is saved (a save of 100 records: about 1 ms). The
#: manifest is always saved at the end and on an interrupt; a batch killed outright
#: (``kill -9``) loses at most the last interval's records, whose parts are then swept and
#: computed again.
MANIFEST_PACE = 30.0
#: ... and no sooner than this many seconds after the last save: a run of small parts
#: (the v5.4 tank's, about 20 ms each) saved its manifest after every part, 50 saves in
#: its 101 parts. A ``kill -9`` loses at most about this long's parts.
MANIFEST_MIN_INTERVAL = 0.25

#: Files and folders of an output folder that a batch owns.
_OWNED_DIRS = ("vtp", "parts")


def _owned_files(out_dir: Path) -> list[Path]:
    """The files of ``out_dir`` that dsph-post writes (manifest, summary, tracks, series, parts)."""
    files = [p for p in (out_dir / MANIFEST, out_dir / SUMMARY, out_dir / TRACKS) if p.is_file()]
    files += sorted(out_dir.glob("*.pvd"))
    for name in _OWNED_DIRS:
        folder = out_dir / name
        if folder.is_dir():
            files += sorted(p for p in folder.iterdir() if p.is_file())
    return files


def _claim_out_dir(
    out_dir: Path,
    old: dict[str, Any] | None,
    identity: dict[str, Any],
    settings: Settings,
    force: bool,
) -> dict[str, Any] | None:
    """Check that this batch may write into ``out_dir``; returns the manifest to build on.

    One output folder holds one consistent result: a folder made by a batch with another
    input, series, stages, settings or version is refused (nothing is touched) unless
    ``force``, which removes its results first.
    """
    owned = _owned_files(out_dir) if out_dir.is_dir() else []
    if old is None:
        if not owned:
            return None
        what = "no readable manifest.json" if (out_dir / MANIFEST).exists() else "no manifest.json"
        problem = f"holds dsph-post outputs ({len(owned)} file(s)) but {what}"
    else:
        diff = _differences(old, identity, settings)
        if not diff:
            return old
        problem = "was made with other settings: " + "; ".join(diff)
    if not force:
        raise SettingsError(
            f"output folder {out_dir} {problem}. Give --force to replace its results, or "
            "choose a new -o folder"
        )
    for path in owned:
        path.unlink()
    return None


def _sweep(out_dir: Path, records: dict[int, dict[str, Any]]) -> None:
    """Remove files under ``vtp/`` and ``parts/`` that no finished part lists.

    They are left by a part that failed this time, or by an interrupted write; keeping them
    would put results the ``.pvd`` and ``summary.csv`` do not describe beside the others.
    """
    keep = {
        (out_dir / rel).resolve()
        for r in records.values()
        if r.get("status") == "done"
        for rel in (r.get("outputs") or {}).values()
    }
    for name in _OWNED_DIRS:
        folder = out_dir / name
        if folder.is_dir():
            for path in folder.iterdir():
                if path.is_file() and path.resolve() not in keep:
                    path.unlink()


#: In a worker: the batch's main process, whether a part is being computed, and whether
#: the worker was told to stop (by a SIGTERM while it was).
_WORKER = {"parent": 0, "busy": False, "stopping": False}


class _ParentGone(BaseException):
    """Raised in a worker told to stop (its main process died): the part is abandoned."""


def _worker_sigterm(signum, frame) -> None:
    """Worker SIGTERM (sent by the kernel when the parent dies, or by anyone): exit.

    A part being computed is abandoned by an exception, so its temporary files are
    removed; an idle worker exits at once. (A SIGTERM to the main process alone stops
    the batch there: the parts running in workers finish and are kept.)
    """
    if _WORKER["busy"]:
        # Should the exception be lost (raised in a finaliser, ``__del__``, whose
        # exceptions Python prints and ignores), the part's end exits all the same
        # (_in_worker), rather than the worker waiting for a task from no one.
        _WORKER["stopping"] = True
        raise _ParentGone()
    os._exit(128 + signal.SIGTERM)


def _worker_init(parent: int) -> None:
    """Worker initialiser: Ctrl-C is the main process's; die with it; one numba thread.

    ``parent`` is the main process's PID (0: the parent this worker has at start).

    Ctrl-C reaches the whole process group, so workers ignore SIGINT. On Linux the kernel
    sends SIGTERM to the worker when its parent dies (``prctl(PR_SET_PDEATHSIG)``): after a
    ``kill -9`` of the batch its workers stopped writing and blocked, but lived on.
    """
    _WORKER["parent"] = parent or os.getppid()
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _worker_sigterm)
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(1, int(signal.SIGTERM), 0, 0, 0)  # PR_SET_PDEATHSIG = 1
        except (OSError, AttributeError):  # pragma: no cover - no prctl: the check below
            pass
    if os.getppid() != _WORKER["parent"]:  # the parent died before prctl
        _worker_sigterm(signal.SIGTERM, None)
    one_thread()


def _in_worker(fn: Callable, *args) -> Any:
    """``fn(*args)`` (:func:`compute_part`, ...) in a worker; it exits if the main process died."""
    if os.getppid() != _WORKER["parent"]:  # where no PR_SET_PDEATHSIG exists
        os._exit(128 + signal.SIGTERM)
    try:
        _WORKER["busy"] = True
        try:
            return fn(*args)
        finally:
            _WORKER["busy"] = False
            if _WORKER["stopping"]:  # told to stop, the exception lost on the way
                os._exit(128 + signal.SIGTERM)
    except _ParentGone:
        os._exit(128 + signal.SIGTERM)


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
        _require_distributed()
    out_dir = Path(out_dir)
    run = discover(
        path,
        source=settings.input.source or None,
        merge_extra=settings.input.merge_extra,
        case=settings.input.case or None,
    )
    _require_constants(run)
    stages = plan(requests)
    _check_out_dir(run, out_dir)
    entries = run.select(parts)
    if out_dir.exists() and not out_dir.is_dir():
        raise SettingsError(f"{out_dir}: -o names an existing file, not a folder")
    out_dir.mkdir(parents=True, exist_ok=True)
    # One batch at a time in a folder (docs/outputs.md): two at once mixed their results.
    lock = lock_folder(out_dir)
    try:
        with sidecar_cache():  # the sidecars it writes are read back from memory
            return _run_locked(
                run, out_dir, settings, stages, entries, force, on_part, on_start, lock, start
            )
    finally:
        lock.release()


def _run_warnings(run: RunDir, entries: list[PartEntry]) -> list[str]:
    """The run's warnings but those a selected part's failure repeats (one message each)."""
    failing = {str(InputError(e.path, e.problem)) for e in entries if e.problem}
    return [w for w in run.warnings if w not in failing]


def usable_cores() -> int:
    """The CPU cores this process may run on (its affinity where the platform says)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - macOS, Windows
        return os.cpu_count() or 1


def _jobs_warning(settings: Settings, jobs: int) -> list[str]:
    """A warning when the batch's ``jobs`` worker processes are more than the cores."""
    cores = usable_cores()
    if settings.run.scheduler or jobs <= cores:
        return []
    return [
        f"--jobs {settings.run.jobs} on {cores} usable core(s): the {jobs} workers share "
        f"them, so no more than {cores} parts run at once (each worker holds its own part "
        f"in memory)"
    ]


def _run_locked(run, out_dir, settings, stages, entries, force, on_part, on_start, lock, start):
    """The batch of :func:`run_pipeline`, once it holds the output folder's lock."""
    remove_stale_temporaries(out_dir, *(out_dir / name for name in _OWNED_DIRS))
    stage_names = [s.name for s in stages]
    identity = _identity(run, settings, stage_names)
    old = _claim_out_dir(out_dir, load_manifest(out_dir), identity, settings, force)
    out_dir.mkdir(parents=True, exist_ok=True)

    earlier: dict[int, dict[str, Any]] = {}
    if old is not None:
        earlier = {
            p["part"]: p
            for p in old.get("parts", [])
            if isinstance(p, dict) and p.get("status") == "done" and isinstance(p.get("part"), int)
        }
    # --force recomputes the selected parts; the others of the same run stay in the series.
    reusable = {} if force else earlier
    manifest: dict[str, Any] = {
        "tool": "dsph-post",
        "version": __version__,
        "case": run.case_name,
        "input": identity["input"],
        "source_format": run.fmt,
        "source_series": identity["source_series"],
        "dim": run.constants.dim,
        "data2d_posy": run.constants.data2d_posy,
        "constants": _constants_dict(run),
        "settings": settings.to_dict(),
        "settings_fingerprint": identity["settings_fingerprint"],
        "stages": stage_names,
        "arrays": {s.name: list(s.arrays) for s in stages},
        "warnings": _run_warnings(run, entries) + ([lock.note] if lock.note else []),
        "parts": [],
    }
    # Parts of an earlier batch that this one does not touch stay in the series.
    # (Not one whose outputs were deleted since: the series lists only files present.)
    kept = {
        n: p
        for n, p in earlier.items()
        if n not in {e.number for e in entries}
        and all((out_dir / rel).is_file() for rel in (p.get("outputs") or {}).values())
    }
    records: dict[int, dict[str, Any]] = dict(kept)
    outcomes: list[PartOutcome] = []
    if on_start is not None:
        on_start(len(entries))

    record_lines: dict[int, tuple] = {}  # manifest_text's cache, from one save to the next
    # when the last save ended, and how long it took: none yet, so the first is due at
    # once (perf_counter counts from an arbitrary point: the machine's boot, on Linux)
    last_save = [-math.inf, 0.0]

    def save_manifest(when_due: bool = False) -> None:
        """Save the manifest; ``when_due``: only if the pace allows it now.

        The pace: :data:`MANIFEST_MIN_INTERVAL` since the last save, and at least
        :data:`MANIFEST_PACE` times that save's duration.
        """
        start = time.perf_counter()
        wait = max(MANIFEST_MIN_INTERVAL, MANIFEST_PACE * last_save[1])
        if when_due and start - last_save[0] < wait:
            return
        manifest["parts"] = [records[n] for n in sorted(records)]
        write_text_atomic(out_dir / MANIFEST, manifest_text(manifest, record_lines))
        end = time.perf_counter()
        last_save[:] = [end, end - start]

    def finish(outcome: PartOutcome, notes: list[str]) -> None:
        for note in notes:
            if note not in manifest["warnings"]:
                manifest["warnings"].append(note)
        save_manifest(when_due=True)
        outcomes.append(outcome)
        if on_part is not None:
            on_part(outcome)

    peaks: dict[str, float] = {}

    def done_with(record: dict[str, Any]) -> None:
        if records.get(record["part"]) is record:
            return  # collected already (an interrupt came while it was being reported)
        records[record["part"]] = record
        worker = record.get("worker") or {}
        if worker.get("peak_rss_mib") is not None:
            key = f"{worker['pid']}@{worker['host']}"
            peaks[key] = max(peaks.get(key, 0.0), worker["peak_rss_mib"])
        if record["status"] == "done":
            outcome = PartOutcome(record["part"], "done", "", record["summary"])
            timing = ", ".join(
                f"{k[len('seconds_') :]} {v:.3f} s"
                for k, v in record["summary"].items()
                if k.startswith("seconds_")
            )
            if worker.get("peak_rss_mib") is not None:
                timing += f"; process {worker['pid']} peak RSS {worker['peak_rss_mib']:.0f} MiB"
            log.info("part %04d done: %s", record["part"], timing)
        else:
            outcome = PartOutcome(record["part"], "failed", record["error"])
        finish(outcome, _part_warnings(record))

    interrupted: str | None = None
    try:
        # a part with nothing to reuse is fingerprinted where it is computed (a worker)
        todo: list[tuple[PartEntry, dict[str, str] | None]] = []
        digests: dict[Path, tuple[str, str]] = {}  # each file hashed once a batch (here)
        for entry in entries:
            prev = reusable.get(entry.number)
            inputs = None if prev is None else _inputs_of(run, entry, stages, digests)
            if (
                prev is not None
                and prev.get("inputs") == inputs
                and all((out_dir / rel).is_file() for rel in prev.get("outputs", {}).values())
            ):
                records[entry.number] = prev
                finish(
                    PartOutcome(entry.number, "skipped", "unchanged", prev.get("summary", {})),
                    _part_warnings(prev),
                )
            else:
                todo.append((entry, inputs))
        jobs = max(1, min(settings.run.jobs, len(todo)))
        manifest["warnings"].extend(_jobs_warning(settings, jobs))
        # each .vtp gets its track arrays as soon as the parts before it are done
        tracks = TrackOrder(out_dir, records, [e.number for e, _ in todo], settings.output.vtp)
        if jobs == 1 and not settings.run.scheduler:
            _run_serial(todo, run, settings, stages, out_dir, done_with, tracks, digests)
        elif todo:
            _run_in_pool(jobs, todo, run, settings, stages, out_dir, done_with, tracks)
    except KeyboardInterrupt:
        interrupted = "SIGINT"
    except Terminated:
        interrupted = "SIGTERM"
    finally:
        if interrupted:
            # A signal between a part's record and its outcome (in finish): the part is
            # saved, so it is counted (the message says how many were saved).
            reported = {o.part for o in outcomes}
            for n in sorted(set(records) - reported - set(kept)):
                r = records[n]
                status = "failed" if r.get("status") == "failed" else "done"
                outcomes.append(PartOutcome(n, status, r.get("error", ""), r.get("summary", {})))
        # Whatever happened, the folder's series and summary describe what it holds.
        _sweep(out_dir, records)  # with any sums published for a part that never read them
        save_manifest()
        pvd, summary = _write_series(out_dir, run.case_name, records, settings)
        # tracks.csv and the .vtp track arrays from every part the folder holds
        rebuild_tracks(out_dir, records, settings.output.compressor)
        save_manifest()
    result = RunResult(
        out_dir=out_dir,
        run=run,
        stages=stages,
        outcomes=outcomes,
        pvd=pvd,
        summary=summary,
        seconds=time.perf_counter() - start,
        warnings=list(manifest["warnings"]),
        peak_rss_mib=peaks,
    )
    if interrupted:
        raise BatchInterrupted(result, interrupted, len(entries))
    return result


def _run_serial(todo, run, settings, stages, out_dir, done_with, tracks, digests) -> None:
    """Compute ``todo`` in this process, each part's files written while the next computes.

    The stages run on this (the main) thread, part after part (a part whose positions
    the part before it read for its ``movement`` is not read again:
    :meth:`RunTimeline.loaded`); a part's files
    (:func:`write_part`: the ``.vtp``, its tables and sidecar) are written on a second
    thread while the next part's stages run, which leaves the GIL to it most of the time
    (the compiled kernels release it, numpy's loops too). So at most three parts are in
    memory at once: the one computing, the one being written (its neighbour lists and
    other stage results already dropped) and the next part's frame, which the computing
    part's ``movement`` read. A part's record goes to ``done_with`` once its
    files are written, before the next part's are begun, so each ``.vtp`` still gets its
    track arrays from the parts before it (``tracks``: :class:`~dsph_post.tracks.TrackOrder`).
    On an interrupt the part being written is finished and kept, then the error goes on.
    ``digests``: the files already hashed in this batch (:func:`_inputs_of`), added to.
    """
    from concurrent.futures import ThreadPoolExecutor

    compressor = settings.output.compressor

    def collect(future: Future) -> None:
        done_with(future.result())
        for n, path, values in tracks.collected():  # none: known before each part
            tracks.finished(n, add_track_arrays(path, values, compressor))

    writing: Future | None = None
    before: RunTimeline | None = None  # the last part's, which may have read this one
    with ThreadPoolExecutor(1, thread_name_prefix="dsph-post-write") as writer:
        try:
            for entry, inputs in todo:
                if inputs is None:
                    inputs = _inputs_of(run, entry, stages, digests)
                last, before = before, None
                try:  # a secondary file that cannot be merged fails this part only
                    frame = last.loaded(entry) if last is not None else None
                    ctx: PartContext | InputError = process_part(
                        run, entry, settings, stages, frame
                    )
                except InputError as exc:
                    ctx = exc
                last = None  # what else it read goes (at most three parts in memory)
                if writing is not None:
                    collect(writing)
                    writing = None
                if isinstance(ctx, InputError):
                    done_with(_failed_record(entry, inputs, ctx))
                    continue
                ctx.results.clear()  # neighbour lists and the like: not written
                before, ctx.timeline = ctx.timeline, None
                prefix = tracks.before(entry.number)
                args = (run, entry, inputs, settings, out_dir, ctx, prefix)
                writing = writer.submit(_write_beside, *args)
        except BaseException:
            if writing is not None:
                wait([writing])  # the part being written is kept (done_with skips a repeat)
                if writing.exception() is None:
                    collect(writing)
            raise
        if writing is not None:
            collect(writing)


def _write_beside(*args) -> dict[str, Any]:
    """:func:`write_part` on the serial batch's writer thread, the kernels serial meanwhile.

    While it writes, the stages' compiled kernels take their serial paths
    (:data:`~dsph_post.sph._compiled.WRITER_BUSY`): the writer has the second core.
    """
    WRITER_BUSY.set()
    try:
        return write_part(*args)
    finally:
        WRITER_BUSY.clear()


def _run_in_pool(jobs, todo, run, settings, stages, out_dir, done_with, tracks) -> None:
    """Compute ``todo`` on the batch's executor; on an interrupt keep what finished.

    The executor (:func:`_part_executor`) is ``jobs`` worker processes, or a dask cluster
    when ``settings.run.scheduler`` is set; the workers write each part's own files and
    return its record, which ``done_with`` adds to the manifest in this process. Parts are
    submitted in part order, ``jobs`` at a time, so a task that adds a finished part's
    track arrays (``tracks``: :class:`~dsph_post.tracks.TrackOrder`; the part finished
    before the parts ahead of it) runs next, beside the other parts, not after them all.
    On an interrupt (or a worker's error) no new part starts, the parts already running
    finish and are kept, then the error goes on.
    """
    compressor = settings.output.compressor
    with _part_executor(settings.run.scheduler, jobs) as (executor, task, stop):
        queue = list(reversed(todo))
        parts: dict[Future, int] = {}
        finishing: dict[Future, int] = {}

        def submit_parts() -> None:
            while queue and len(parts) < jobs:
                entry, inputs = queue.pop()
                prefix = tracks.before(entry.number)
                args = (run, entry, inputs, settings, stages, out_dir, prefix)
                parts[executor.submit(task, compute_part, *args)] = entry.number

        try:
            submit_parts()
            while parts or finishing:
                ready, _ = wait([*parts, *finishing], return_when=FIRST_COMPLETED)
                for future in ready:
                    if future in finishing:
                        tracks.finished(finishing.pop(future), future.result())
                for future in sorted((f for f in ready if f in parts), key=parts.get):
                    _collect(future, done_with)
                    del parts[future]
                for n, path, values in tracks.collected():
                    future = executor.submit(task, add_track_arrays, path, values, compressor)
                    finishing[future] = n
                submit_parts()
        except BaseException:
            futures = [*parts, *finishing]
            stop(futures)
            wait(futures)  # parts already running finish and are kept
            for future in futures:
                if future.done() and not future.cancelled() and future.exception() is None:
                    if future in finishing:
                        tracks.finished(finishing[future], future.result())
                    else:
                        _collect(future, done_with)  # done_with skips one collected already
            raise


def _collect(future: Future, done_with: Callable[[dict[str, Any]], None]) -> None:
    record = future.result()
    if record is not None:  # None: a part the batch stopped before it began (dask)
        done_with(record)


#: The message when ``--scheduler`` is given without dask installed.
DISTRIBUTED_MISSING = (
    "--scheduler needs dask.distributed, an optional dependency: "
    "pip install 'dsph-post[distributed]'"
)


def _require_distributed() -> None:
    """Raise :class:`SettingsError` unless ``distributed`` can be imported (not importing it)."""
    from importlib.util import find_spec

    if find_spec("distributed") is None:
        raise SettingsError(DISTRIBUTED_MISSING)


@contextmanager
def _part_executor(scheduler: str, jobs: int) -> Iterator[tuple[Executor, Callable, Callable]]:
    """The executor the parts of a batch run on: ``(executor, task, stop)``.

    ``executor`` is a :class:`concurrent.futures.Executor`; each part is
    ``executor.submit(task, compute_part, run, entry, inputs, settings, stages, out_dir,
    prefix)``, whose result is the part's record or None for a part not begun (any
    function of the workers' share goes the same way: ``add_track_arrays``);
    ``stop(futures)`` on an interrupt lets no further task begin (running ones finish).
    The tasks run numba's kernels on one thread each (:func:`~.sph._compiled.one_thread`;
    on any dask cluster too): the parts are the parallelism, and N workers of a thread per
    core each would oversubscribe the cores. Leaving the context shuts the executor down: the
    pool's processes end, a dask client is closed, and a ``local`` cluster with it.

    Parameters
    ----------
    scheduler : str
        ``""``: ``jobs`` worker processes of this machine (``ProcessPoolExecutor``).
        ``"local"``: a dask ``LocalCluster`` on loopback (``jobs`` worker processes, one
        thread each). Else a dask scheduler's address (``tcp://host:8786``); its workers
        must see the run directory and the output folder at the same paths.
    jobs : int
        Worker processes (ignored for a scheduler's address: its workers decide).
    """
    if scheduler:
        with _dask_executor(scheduler, jobs) as on_cluster:
            yield on_cluster
        return
    import multiprocessing

    # A forked worker's parent is this process; a spawned or forkserver one's is its own
    # parent, which it records at start (0).
    parent = os.getpid() if multiprocessing.get_start_method() == "fork" else 0
    pool = ProcessPoolExecutor(max_workers=jobs, initializer=_worker_init, initargs=(parent,))

    def stop(futures: list[Future]) -> None:
        for future in futures:
            future.cancel()  # only those not yet running are cancelled

    try:
        yield pool, _in_worker, stop
    finally:
        pool.shutdown(wait=True)


@contextmanager
def _dask_executor(scheduler: str, jobs: int) -> Iterator[tuple[Executor, Callable, Callable]]:
    """:func:`_part_executor` on a dask.distributed cluster (imported here: optional)."""
    import functools
    import uuid

    try:
        import distributed
    except ImportError as exc:
        raise SettingsError(DISTRIBUTED_MISSING) from exc
    cluster = None
    try:
        if scheduler == "local":
            cluster = _local_cluster(distributed, jobs)
            client = distributed.Client(cluster)
            client.run(_local_worker_init)
        else:
            # connect timeout: dask's distributed.comm.timeouts.connect (30 s by default)
            client = distributed.Client(scheduler)
    except BaseException as exc:
        if cluster is not None:
            cluster.close()
        if not isinstance(exc, OSError | TimeoutError | ValueError):
            raise  # Ctrl-C while the cluster starts
        if scheduler == "local":
            where = "could not start a local dask cluster"
        else:
            where = f"cannot reach the dask scheduler at {scheduler}"
        raise SettingsError(
            f"--scheduler {scheduler}: {where}: {exc}. Start one with `dask scheduler` and "
            "`dask worker tcp://HOST:8786` (docs/performance.md), or use --scheduler local"
        ) from exc
    # Set on an interrupt: a part that has not begun returns None at once, a running one
    # finishes (a running dask task cannot be cancelled: it would write on unseen).
    stopped = distributed.Event(f"dsph-post-stop-{uuid.uuid4().hex}", client=client)
    task = functools.partial(_on_cluster, stopped.name)
    try:
        yield client.get_executor(pure=False), task, lambda futures: stopped.set()
    except distributed.KilledWorker as exc:  # a part whose workers died (memory?) 3 times
        raise SettingsError(
            f"--scheduler {scheduler}: {exc} (a worker's memory limit, dask worker "
            "--memory-limit, may be below what a part needs: docs/performance.md)"
        ) from exc
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def _local_cluster(distributed, jobs: int):
    """A dask ``LocalCluster`` of ``jobs`` worker processes, one thread each, on loopback.

    Its workers get no ``MALLOC_TRIM_THRESHOLD_`` (dask's default 65536 for the processes
    its nannies spawn): with it glibc's allocator no longer raises its mmap threshold, every
    large temporary array is fresh pages, and a scene-6 part took about 1.6 times the CPU
    seconds (docs/performance.md). The nannies set their workers' variables in this
    process's environment too; it is put back once the workers have started.
    """
    import dask

    environ = dict(os.environ)
    try:
        with dask.config.set({"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None}):
            return distributed.LocalCluster(
                n_workers=jobs,
                threads_per_worker=1,
                processes=True,
                host="127.0.0.1",
                dashboard_address="127.0.0.1:0",  # HTTP server on a free loopback port
                memory_limit=0,  # the neighbour budget bounds a part (docs/performance.md)
                silence_logs=logging.ERROR,  # not "worker still alive, killing" at the end
            )
    finally:
        for key in set(os.environ) - set(environ):
            del os.environ[key]
        os.environ.update(environ)


def _local_worker_init() -> None:
    """On each worker of a ``local`` cluster: Ctrl-C is the main process's (as for --jobs)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _on_cluster(stopped: str, fn: Callable, *args) -> Any:
    """``fn(*args)`` (:func:`compute_part`, ...) on a dask worker; None: the batch had stopped."""
    from distributed import Event

    if Event(stopped).is_set():
        return None
    one_thread()  # here, not in _local_worker_init: numba's count is per thread
    return fn(*args)


def _write_series(
    out_dir: Path, case: str, records: dict[int, dict[str, Any]], settings: Settings
) -> tuple[Path | None, Path]:
    """Write ``<case>.pvd`` and ``summary.csv`` for every part ``records`` holds."""
    done = [records[n] for n in sorted(records) if records[n].get("status") == "done"]
    pvd = None
    entries = [(r["time"], r["vtp"]) for r in done if r.get("vtp")]
    if settings.output.vtp and entries:
        pvd = series_file(out_dir, case)
        write_pvd(pvd, entries)
    else:
        series_file(out_dir, case).unlink(missing_ok=True)  # it would list no file
    rows = []
    for n in sorted(records):
        r = records[n]
        if r.get("status") == "done":
            rows.append({**r["summary"], "status": "done"})
        else:
            rows.append({"part": n, "time": r.get("time"), "status": "failed", "error": r["error"]})
    columns = summary_columns()
    extra = sorted({k for row in rows for k in row} - set(columns))
    table = pd.DataFrame(rows, columns=columns + extra)
    summary = out_dir / SUMMARY
    write_csv_atomic(summary, table)
    return pvd, summary
