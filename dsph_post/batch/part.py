"""One part of a batch: its input fingerprints, its stages, its files and its record.

:func:`process_part` reads a part and runs the stages on it (also ``dsph_post.analyse``);
:func:`write_part` writes what they made (the ``.vtp``, the per-part tables, the track
sidecar) and returns the part's :class:`~.records.PartRecord`. :func:`compute_part` is
both, as a worker process runs them. A part touches only its own files.
"""

from __future__ import annotations

import hashlib
import os
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import InputError
from ..frame import FLUID, Frame
from ..io.atomic import write_csv_atomic
from ..io.discover import PartEntry, RunDir, fluid_only
from ..io.vtp import write_vtp
from ..settings import Settings
from ..stages import PartContext, Stage, run_stages
from ..timeline import RunTimeline
from ..tracks import SIDECAR_KEY, sidecar_arrays, track_digest_of, write_sidecar
from .intact import file_crc32
from .records import PartRecord

if TYPE_CHECKING:  # pragma: no cover
    from .track_order import PublishedPrefix, TrackPrefix

    Prefix = TrackPrefix | PublishedPrefix | None


def file_digest(path: Path) -> str:
    """SHA-256 of a file's bytes (the input fingerprint)."""
    h = hashlib.sha256()
    with path.open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def inputs_of(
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


def require_constants(run: RunDir) -> None:
    """:class:`InputError` when the run has no case constants (``h`` unknown)."""
    if run.constants is None:
        raise InputError(
            run.root,
            "no case constants (case XML, Part_Head.ibi4 or bi4 part): h is unknown; give "
            "--case <Case>.xml (or its Part_Head.ibi4)",
        )


#: Test-only: seconds each part sleeps after its stages, so that a batch lasts long enough
#: for a signal or a second batch to land while it runs (tests/test_output_folder.py,
#: ``slow_parts``). Not a setting: nothing but the tests sets it.
TEST_DELAY_ENV = "DSPH_POST_TEST_PART_DELAY"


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
    require_constants(run)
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
    ctx = run_stages(ctx, stages)
    if os.environ.get(TEST_DELAY_ENV):
        time.sleep(float(os.environ[TEST_DELAY_ENV]))
    return ctx


def summary_row(ctx: PartContext, entry: PartEntry) -> dict[str, Any]:
    """A processed part's row of ``summary.csv``."""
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
    track_prefix: Prefix = None,
) -> tuple[dict[str, str], str | None]:
    """Write one part's files; ``(outputs, digest of the track arrays its .vtp holds)``.

    ``track_prefix``: the sums over the folder's parts before this one
    (:class:`~.track_order.TrackOrder`), so the ``.vtp`` gets its track arrays now; a
    :class:`~.track_order.PublishedPrefix` may have none yet (the ``.vtp`` is then written
    without them). The ``.vtp`` is written last, to give the parts before this one the most
    time to finish.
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


def failed_record(entry: PartEntry, inputs: dict[str, str], exc: InputError) -> PartRecord:
    """The record of a part that could not be read or written."""
    return PartRecord(
        part=entry.number,
        time=entry.time,
        status="failed",
        error=str(exc),
        inputs=inputs,
        worker=worker_memory(),
    )


def write_part(
    run: RunDir,
    entry: PartEntry,
    inputs: dict[str, str],
    settings: Settings,
    out_dir: Path,
    ctx: PartContext,
    track_prefix: Prefix = None,
) -> PartRecord:
    """Write the files of a part :func:`process_part` computed; returns its record.

    Touches only this part's own files, so it may run on a thread beside the next part's
    stages (:class:`~.executors.Serial`).
    """
    try:
        written, track_digest = _write_part_outputs(
            out_dir, run.case_name, ctx, entry, settings, track_prefix
        )
    except InputError as exc:
        return failed_record(entry, inputs, exc)
    return PartRecord(
        part=entry.number,
        time=ctx.frame.time,
        status="done",
        n_particles=ctx.frame.n,
        vtp=written.get("vtp"),
        inputs=inputs,
        outputs=written,
        sizes={k: (out_dir / rel).stat().st_size for k, rel in written.items() if k != "vtp"},
        vtp_crc32=file_crc32(out_dir / written["vtp"]) if "vtp" in written else None,
        summary=summary_row(ctx, entry),
        notes=list(ctx.frame.notes),
        worker=worker_memory(),
        track_digest=track_digest,  # rebuild_tracks rewrites the .vtp only if it differs
    )


def compute_part(
    run: RunDir,
    entry: PartEntry,
    inputs: dict[str, str] | None,
    settings: Settings,
    stages: list[Stage],
    out_dir: Path,
    track_prefix: Prefix = None,
) -> PartRecord:
    """Process one part and write its outputs; returns its record.

    ``track_prefix``: see :func:`_write_part_outputs` (from :meth:`TrackOrder.before`).

    A part that cannot be read gives a ``failed`` record with the message. Runs in a worker
    process (``run.jobs > 1``) or on a dask worker (``run.scheduler``), so it touches only
    this part's own files and returns only this small record (the arrays stay in the
    worker). ``inputs`` None: :func:`inputs_of` them here.
    """
    if inputs is None:
        inputs = inputs_of(run, entry, stages)
    try:
        ctx = process_part(run, entry, settings, stages)
    except InputError as exc:
        return failed_record(entry, inputs, exc)
    return write_part(run, entry, inputs, settings, out_dir, ctx, track_prefix)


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
