"""The output folder a batch owns: who may write into it, what it holds, its series files.

One output folder holds one consistent result (docs/outputs.md): a batch with another
input, series, stages, settings or version is refused unless ``--force``
(:func:`claim_out_dir`); the ``.pvd`` and ``summary.csv`` list exactly the parts the
folder holds (:func:`write_series`), and files no finished part lists are removed
(:func:`sweep`).
"""

from __future__ import annotations

import re
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import pandas as pd

from .. import __version__
from ..errors import SettingsError
from ..io.atomic import write_csv_atomic
from ..io.discover import RunDir
from ..io.vtp import write_pvd
from ..outputs import MANIFEST, SUMMARY, series_file
from ..settings import BATCH_SECTIONS, Settings
from ..tracks import TRACKS
from .records import RECORDS, PartRecord

#: Folders of an output folder that a batch owns.
OWNED_DIRS = ("vtp", "parts")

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


def summary_columns() -> list[str]:
    """The columns of ``summary.csv``, the same on every run (docs/outputs.md).

    Base columns, then every registered stage's declared statistics in registry order,
    then ``seconds_read`` and ``seconds_<stage>`` for every registered stage, then
    ``error``. A stage that did not run leaves its columns empty.
    """
    from ..stages import registry

    stages = registry()
    cols = list(BASE_COLUMNS)
    for stage in stages.values():
        cols.extend(c for c in stage.stats if c not in cols)
    cols.append("seconds_read")
    cols.extend(f"seconds_{name}" for name in stages)
    cols.append("error")
    return cols


def check_out_dir(run: RunDir, out_dir: Path) -> None:
    """Refuse an output folder that holds input files (inputs are only ever read)."""
    out = out_dir.resolve()
    inputs = {p.resolve() for s in run.series for p in s.files.values()}
    if run.constants_source is not None:
        inputs.add(run.constants_source.resolve())
    if out in {p.parent for p in inputs}:
        raise SettingsError(
            f"output folder {out_dir} holds input files: choose another -o so inputs stay untouched"
        )


def identity(run: RunDir, settings: Settings, stage_names: list[str]) -> dict[str, Any]:
    """What must be equal for two batches to share an output folder."""
    return {
        "version": __version__,
        "input": str(run.root.resolve()),
        "case": run.case_name,
        "source_series": run.primary.label if run.primary else "",
        "stages": stage_names,
        "settings_fingerprint": settings.fingerprint(stage_names),
    }


def _flatten(values: Any, prefix: str = "") -> dict[str, Any]:
    if not isinstance(values, dict):
        return {prefix: values}
    out: dict[str, Any] = {}
    for k, v in values.items():
        out.update(_flatten(v, f"{prefix}.{k}" if prefix else str(k)))
    return out


def differences(old: dict[str, Any], new: dict[str, Any], settings: Settings) -> list[str]:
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
        # a key of an earlier version (a section's REMOVED) changed no output: a folder
        # made with it is this batch's (the fingerprint differs by the key alone)
        removed = {
            f"{name}.{key}"
            for name, section in settings.sections().items()
            for key in getattr(section, "REMOVED", {})
        }
        gone = {k for k in set(was) - set(now) if k in removed}
        changed = [
            f"{k} {was.get(k, '(unset)')!r} -> {now.get(k, '(unset)')!r}"
            for k in sorted(set(was) | set(now))
            if was.get(k) != now.get(k) and k not in gone
        ]
        if changed:
            out.extend(changed)
        elif old.get("stages") == new["stages"] and not gone:  # a stage change explains it
            out.append("settings")
    return out


#: Names of the files a part writes (``<case>_NNNN.vtp``; ``<case>_NNNN_<table>.csv`` and
#: ``<case>_NNNN_track.npz``), by folder, with the case as group ``case``.
_PART_NAMES = {
    "vtp": r"(?P<case>.+)_\d{4,}\.vtp",
    "parts": r"(?P<case>.+)_\d{4,}_[A-Za-z0-9_]+\.(?:csv|npz)",
}


#: The track sums a batch publishes in ``parts/`` for a part still running
#: (:class:`~.track_order.PublishedPrefix`: the batch's token and the part), removed once
#: read; those an interrupted or killed batch left are the sweep's.
PUBLISHED_NAME = re.compile(r"\.prefix-[0-9a-f]{12}-\d{4,}\.npz")


def part_file_name(folder: str, name: str, cases: Iterable[str] | None = None) -> bool:
    """``name`` in ``vtp/`` or ``parts/`` is what a part of one of ``cases`` writes (None: any)."""
    m = re.fullmatch(_PART_NAMES[folder], name)
    return m is not None and (cases is None or m.group("case") in set(cases))


def owned_files(
    out_dir: Path, cases: Iterable[str] | None = None, listed: Iterable[str] = ()
) -> list[Path]:
    """The files of ``out_dir`` that dsph-post wrote: manifest, summary, tracks, series, parts.

    ``cases``: the case names whose ``<case>.pvd`` and part files count (None: any name).
    ``listed``: paths relative to ``out_dir`` that a manifest or record lists as a part's
    output (they count whatever their name). Other files (a user's notes in ``vtp/``) are
    never among them, so never removed.
    """
    cases = None if cases is None else sorted(set(cases))
    files = [p for p in (out_dir / MANIFEST, out_dir / SUMMARY, out_dir / TRACKS) if p.is_file()]
    if cases is None:
        files += sorted(out_dir.glob("*.pvd"))
    else:
        files += [series_file(out_dir, c) for c in cases if series_file(out_dir, c).is_file()]
    listed = {str(Path(rel)) for rel in listed}
    for name in OWNED_DIRS:
        folder = out_dir / name
        if folder.is_dir():
            files += sorted(
                p
                for p in folder.iterdir()
                if p.is_file()
                and (part_file_name(name, p.name, cases) or f"{name}/{p.name}" in listed)
            )
    records = out_dir / RECORDS
    if records.is_dir():
        files += sorted(p for p in records.glob("[0-9]*.json") if p.is_file())
    return files


def listed_outputs(manifest: dict[str, Any] | None) -> set[str]:
    """Every output path the records of ``manifest`` (a :func:`load_state`) list."""
    out: set[str] = set()
    for rec in (manifest or {}).get("parts", []):
        if isinstance(rec, dict) and isinstance(rec.get("outputs"), dict):
            out.update(str(Path(v)) for v in rec["outputs"].values() if isinstance(v, str))
    return out


def claim_out_dir(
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
    cases = None if old is None else {str(old.get("case", "")), identity["case"]}
    owned = owned_files(out_dir, cases, listed_outputs(old)) if out_dir.is_dir() else []
    if old is None:
        if not owned:
            return None
        what = (
            "a damaged manifest.json (see the warning)"
            if (out_dir / MANIFEST).exists()
            else "no manifest.json"
        )
        problem = f"holds dsph-post outputs ({len(owned)} file(s)) but {what}"
    else:
        diff = differences(old, identity, settings)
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


def sweep(out_dir: Path, records: dict[int, PartRecord], case: str, listed: set[str]) -> list[str]:
    """Remove the part files of dsph-post under ``vtp/`` and ``parts/`` no finished part lists.

    Returns the names of the other files there, left alone.

    They are left by a part that failed this time, or by an interrupted write; keeping them
    would put results the ``.pvd`` and ``summary.csv`` do not describe beside the others.
    A file counts as dsph-post's when a record (``listed``: of the folder's earlier
    manifest and records) lists it, or when it has the name of a part's output of
    ``case`` (a batch killed between writing a file and recording it). Temporary files
    of writes under way (:func:`~dsph_post.io.atomic.atomic_path`) are not touched here.
    """
    from ..io.atomic import TEMPORARY_NAME

    keep = {
        (out_dir / rel).resolve() for r in records.values() if r.done for rel in r.outputs.values()
    }
    left = []
    for name in OWNED_DIRS:
        folder = out_dir / name
        if not folder.is_dir():
            continue
        for path in sorted(folder.iterdir()):
            if TEMPORARY_NAME.match(path.name) or path.resolve() in keep:
                continue
            ours = (
                f"{name}/{path.name}" in listed
                or part_file_name(name, path.name, [case])
                or (name == "parts" and PUBLISHED_NAME.fullmatch(path.name) is not None)
            )
            if ours and path.is_file() and not path.is_symlink():
                path.unlink()
            else:
                left.append(f"{name}/{path.name}")
    return left


def left_note(left: list[str]) -> str:
    """The run's warning on the files :func:`sweep` left ("" when none)."""
    if not left:
        return ""
    shown = ", ".join(left[:5]) + (f" and {len(left) - 5} more" if len(left) > 5 else "")
    return (
        f"{len(left)} file(s) in vtp/ or parts/ not written by dsph-post left as they are: {shown}"
    )


def series_damage(out_dir: Path, old: dict[str, Any] | None) -> list[str]:
    """What of the folder's ``summary.csv`` and ``.pvd`` does not match the manifest ``old``.

    Both are rewritten at every batch's end from the records, so a damaged one (cut, hand
    edited, deleted) is repaired then; this says which, for the run's warnings.
    """
    if not old:
        return []
    numbers = sorted(r["part"] for r in old.get("parts", []) if isinstance(r, dict))
    if not numbers:
        return []
    out = []
    path = out_dir / SUMMARY
    try:
        table = pd.read_csv(path)
        heads = list(table.columns[: len(BASE_COLUMNS)])
        if heads != list(BASE_COLUMNS) or sorted(table["part"].tolist()) != numbers:
            out.append(f"{SUMMARY} did not match the manifest (damaged?): written again")
    except FileNotFoundError:
        out.append(f"{SUMMARY} was missing: written again")
    except (OSError, ValueError, KeyError, TypeError, pd.errors.ParserError):
        out.append(f"{SUMMARY} could not be read (damaged?): written again")
    vtps = sorted(
        r["vtp"]
        for r in old.get("parts", [])
        if isinstance(r, dict) and r.get("status") == "done" and r.get("vtp")
    )
    pvd = series_file(out_dir, str(old.get("case", "")))
    if vtps:
        try:
            text = pvd.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError):
            text = ""
        listed = sorted(re.findall(r'file="([^"]*)"', text))
        if listed != vtps or not text.rstrip().endswith("</VTKFile>"):
            out.append(f"{pvd.name} did not match the manifest (damaged?): written again")
    return out


#: The ``summary.csv`` note of a part kept whose input is gone (:meth:`Batch._inputs_gone`).
GONE_NOTE = "input gone: results of an earlier run"


def write_series(
    out_dir: Path,
    case: str,
    records: dict[int, PartRecord],
    settings: Settings,
    gone: Iterable[int] = (),
) -> tuple[Path | None, Path]:
    """Write ``<case>.pvd`` and ``summary.csv`` for every part ``records`` holds.

    ``gone``: parts whose input is gone; their row's ``note`` says so.
    """
    gone = set(gone)
    done = [records[n] for n in sorted(records) if records[n].done]
    pvd = None
    entries = [(r.time, r.vtp) for r in done if r.vtp]
    if settings.output.vtp and entries:
        pvd = series_file(out_dir, case)
        write_pvd(pvd, entries)
    else:
        series_file(out_dir, case).unlink(missing_ok=True)  # it would list no file
    rows = []
    for n in sorted(records):
        r = records[n]
        if r.done:
            rows.append({**r.summary, "status": "done"})
            if n in gone:
                was = rows[-1].get("note")
                rows[-1]["note"] = (
                    f"{was}; {GONE_NOTE}" if isinstance(was, str) and was else GONE_NOTE
                )
        else:
            rows.append({"part": n, "time": r.time, "status": "failed", "error": r.error})
    columns = summary_columns()
    extra = sorted({k for row in rows for k in row} - set(columns))
    table = pd.DataFrame(rows, columns=columns + extra)
    summary = out_dir / SUMMARY
    write_csv_atomic(summary, table)
    return pvd, summary
