"""The batch over a run directory: read each part, run the requested stages, write outputs.

Outputs (METHOD.md section 7), all written atomically (temporary file, then rename):

- ``OUT/vtp/<case>_NNNN.vtp``: every input array and every stage array, ``TimeValue``;
- ``OUT/<case>.pvd``: the ParaView time series with the physical times;
- ``OUT/summary.csv``: one row per part;
- ``OUT/parts/<case>_NNNN_<table>.csv``: per-part tables (the flagged particles, ...);
- ``OUT/manifest.json``: tool version, settings, input fingerprints and each part's
  summary row, rewritten after every part so an interrupted batch resumes where it stopped
  and an unchanged part is skipped on a re-run.

A part that cannot be read is reported (``status = failed`` with the message) and the
batch goes on; the caller decides the exit code. Inputs are only ever opened for reading.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import time
from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from . import __version__
from .errors import InputError, SettingsError
from .frame import FLUID
from .io.atomic import atomic_path, write_text_atomic
from .io.discover import FLUID_ONLY_WARNING, PartEntry, RunDir, discover, fluid_only
from .io.vtp import write_pvd, write_vtp
from .settings import Settings
from .stages import PartContext, Stage, plan, run_stages

log = logging.getLogger(__name__)

MANIFEST = "manifest.json"
SUMMARY = "summary.csv"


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


def _inputs_of(run: RunDir, entry: PartEntry) -> dict[str, str]:
    """Fingerprints of what a part's results depend on.

    Its files, the constants, and its time (which may come from Run.out or TimeOut, so a
    new Run.out changes it).
    """
    files = [entry.path, *entry.secondary]
    if run.constants_source is not None:
        files.append(run.constants_source)
    inputs = {str(p.resolve()): file_digest(p) for p in files}
    inputs["time"] = f"{entry.time!r} ({entry.time_source})"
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


def _load_manifest(out_dir: Path) -> dict[str, Any] | None:
    path = out_dir / MANIFEST
    if not path.is_file():
        return None
    try:
        manifest = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        log.warning("%s: unreadable manifest (%s); every part is recomputed", path, exc)
        return None
    if not isinstance(manifest, dict) or not isinstance(manifest.get("parts", []), list):
        log.warning("%s: not a dsph-post manifest; every part is recomputed", path)
        return None
    return manifest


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
        raise InputError(run.root, "no case constants (case XML or Part_Head.ibi4): h is unknown")


def process_part(
    run: RunDir, entry: PartEntry, settings: Settings, stages: list[Stage]
) -> PartContext:
    """Read one part and run ``stages`` on it (no output written)."""
    _require_constants(run)
    start = time.perf_counter()
    frame = run.load(entry)
    ctx = PartContext(frame=frame, constants=run.constants, settings=settings)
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
    out_dir: Path, case: str, ctx: PartContext, entry: PartEntry, settings: Settings
) -> dict[str, str]:
    frame = ctx.frame
    written: dict[str, str] = {}
    stem = f"{case}_{entry.number:04d}"
    if settings.output.vtp:
        rel = f"vtp/{stem}.vtp"
        arrays = {**frame.arrays(), **ctx.arrays}
        fields = {
            "TimeValue": np.array([frame.time], dtype=np.float64),
            "PartNumber": np.array([entry.number], dtype=np.int32),
        }
        write_vtp(out_dir / rel, frame.pos, arrays, fields, compressor=settings.output.compressor)
        written["vtp"] = rel
    if settings.output.flagged_csv:
        for name, table in ctx.tables.items():
            rel = f"parts/{stem}_{name}.csv"
            with atomic_path(out_dir / rel) as tmp:
                table.to_csv(tmp, index=False, float_format="%.9g")
            written[name] = rel
    return written


def compute_part(
    run: RunDir,
    entry: PartEntry,
    inputs: dict[str, str],
    settings: Settings,
    stages: list[Stage],
    out_dir: Path,
) -> dict[str, Any]:
    """Process one part and write its outputs; returns its manifest record.

    A part that cannot be read gives a ``failed`` record with the message. Runs in a worker
    process when ``run.jobs > 1``, so it touches only this part's own files.
    """
    try:
        ctx = process_part(run, entry, settings, stages)
        written = _write_part_outputs(out_dir, run.case_name, ctx, entry, settings)
    except InputError as exc:
        return {
            "part": entry.number,
            "time": entry.time,
            "status": "failed",
            "error": str(exc),
            "inputs": inputs,
        }
    return {
        "part": entry.number,
        "time": ctx.frame.time,
        "status": "done",
        "n_particles": ctx.frame.n,
        "vtp": written.get("vtp"),
        "inputs": inputs,
        "outputs": written,
        "summary": _summary_row(ctx, entry),
        "notes": list(ctx.frame.notes),
    }


def _part_warnings(record: dict[str, Any]) -> list[str]:
    """The run-summary warnings a part's record carries (also for a skipped part)."""
    notes = list(record.get("notes", []))
    if record.get("summary", {}).get("fluid_only"):
        notes.insert(0, FLUID_ONLY_WARNING)
    return notes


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
        Where the outputs go (created; must not be a folder holding input files).
    settings : Settings, optional
        Defaults when None.
    parts : str, optional
        Part selection (``"3"``, ``"2-7"``, ``"0,4,9"``).
    requests : iterable of str, optional
        Stage or array names; only the stages they need run. None: every stage.
    force : bool
        Recompute parts even when the manifest says they are unchanged.
    on_part : callable, optional
        Called with each part's :class:`PartOutcome` (the CLI's progress bar).
    on_start : callable, optional
        Called once with the number of parts selected, before the first is processed.
    """
    start = time.perf_counter()
    settings = (settings or Settings()).validate()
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

    stage_names = [s.name for s in stages]
    old = _load_manifest(out_dir)
    earlier: dict[int, dict[str, Any]] = {}
    if (
        old is not None
        and old.get("version") == __version__
        and old.get("input") == str(run.root.resolve())
        and old.get("source_series") == (run.primary.label if run.primary else "")
        and old.get("settings_fingerprint") == settings.fingerprint(stage_names)
        and old.get("stages") == stage_names
    ):
        earlier = {
            p["part"]: p
            for p in old["parts"]
            if isinstance(p, dict) and p.get("status") == "done" and isinstance(p.get("part"), int)
        }
    # --force recomputes the selected parts; the others of the same run stay in the series.
    reusable = {} if force else earlier
    manifest: dict[str, Any] = {
        "tool": "dsph-post",
        "version": __version__,
        "case": run.case_name,
        "input": str(run.root.resolve()),
        "source_format": run.fmt,
        "source_series": run.primary.label if run.primary else "",
        "dim": run.constants.dim,
        "data2d_posy": run.constants.data2d_posy,
        "constants": _constants_dict(run),
        "settings": settings.to_dict(),
        "settings_fingerprint": settings.fingerprint(stage_names),
        "stages": stage_names,
        "arrays": {s.name: list(s.arrays) for s in stages},
        "warnings": list(run.warnings),
        "parts": [],
    }
    # Parts of an earlier batch that this one does not touch stay in the series.
    kept = {n: p for n, p in earlier.items() if n not in {e.number for e in entries}}
    records: dict[int, dict[str, Any]] = dict(kept)
    outcomes: list[PartOutcome] = []
    if on_start is not None:
        on_start(len(entries))

    def save_manifest() -> None:
        manifest["parts"] = [records[n] for n in sorted(records)]
        write_text_atomic(out_dir / MANIFEST, json.dumps(_json_safe(manifest), indent=1))

    def finish(outcome: PartOutcome, notes: list[str]) -> None:
        for note in notes:
            if note not in manifest["warnings"]:
                manifest["warnings"].append(note)
        save_manifest()
        outcomes.append(outcome)
        if on_part is not None:
            on_part(outcome)

    todo: list[tuple[PartEntry, dict[str, str]]] = []
    for entry in entries:
        inputs = _inputs_of(run, entry)
        prev = reusable.get(entry.number)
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

    def done_with(record: dict[str, Any]) -> None:
        records[record["part"]] = record
        if record["status"] == "done":
            outcome = PartOutcome(record["part"], "done", "", record["summary"])
        else:
            outcome = PartOutcome(record["part"], "failed", record["error"])
        finish(outcome, _part_warnings(record))

    jobs = max(1, min(settings.run.jobs, len(todo)))
    if jobs == 1:
        for entry, inputs in todo:
            done_with(compute_part(run, entry, inputs, settings, stages, out_dir))
    else:
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            futures = [
                pool.submit(compute_part, run, entry, inputs, settings, stages, out_dir)
                for entry, inputs in todo
            ]
            try:
                for future in as_completed(futures):
                    done_with(future.result())
            except BaseException:
                for future in futures:
                    future.cancel()
                raise

    done = [records[n] for n in sorted(records) if records[n].get("status") == "done"]
    pvd = None
    if settings.output.vtp and done:
        pvd = out_dir / f"{run.case_name}.pvd"
        write_pvd(pvd, [(r["time"], r["vtp"]) for r in done if r.get("vtp")])
    summary = out_dir / SUMMARY
    frame_rows = [r["summary"] for r in done]
    failed_rows = [
        {"part": r["part"], "time": r.get("time"), "error": r["error"]}
        for r in records.values()
        if r.get("status") == "failed"
    ]
    table = pd.DataFrame(frame_rows + failed_rows)
    if not table.empty:
        table = table.sort_values("part", kind="stable")
    with atomic_path(summary) as tmp:
        table.to_csv(tmp, index=False, float_format="%.9g")
    return RunResult(
        out_dir=out_dir,
        run=run,
        stages=stages,
        outcomes=outcomes,
        pvd=pvd,
        summary=summary,
        seconds=time.perf_counter() - start,
        warnings=list(manifest["warnings"]),
    )
