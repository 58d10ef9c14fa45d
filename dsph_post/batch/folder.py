"""The output folder a batch owns: who may write into it, what it holds, its series files.

One output folder holds one consistent result (docs/outputs.md): a batch with another
input, series, stages, settings or version is refused unless ``--force``
(:func:`claim_out_dir`); the ``.pvd`` and ``summary.csv`` list exactly the parts the
folder holds (:func:`write_series`), and files no finished part lists are removed
(:func:`sweep`).
"""

from __future__ import annotations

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


def owned_files(out_dir: Path) -> list[Path]:
    """The files of ``out_dir`` that dsph-post writes (manifest, summary, tracks, series, parts)."""
    files = [p for p in (out_dir / MANIFEST, out_dir / SUMMARY, out_dir / TRACKS) if p.is_file()]
    files += sorted(out_dir.glob("*.pvd"))
    for name in (*OWNED_DIRS, RECORDS):
        folder = out_dir / name
        if folder.is_dir():
            files += sorted(p for p in folder.iterdir() if p.is_file())
    return files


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
    owned = owned_files(out_dir) if out_dir.is_dir() else []
    if old is None:
        if not owned:
            return None
        what = "no readable manifest.json" if (out_dir / MANIFEST).exists() else "no manifest.json"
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


def sweep(out_dir: Path, records: dict[int, PartRecord]) -> None:
    """Remove files under ``vtp/`` and ``parts/`` that no finished part lists.

    They are left by a part that failed this time, or by an interrupted write; keeping them
    would put results the ``.pvd`` and ``summary.csv`` do not describe beside the others.
    """
    keep = {
        (out_dir / rel).resolve() for r in records.values() if r.done for rel in r.outputs.values()
    }
    for name in OWNED_DIRS:
        folder = out_dir / name
        if folder.is_dir():
            for path in folder.iterdir():
                if path.is_file() and path.resolve() not in keep:
                    path.unlink()


def write_series(
    out_dir: Path, case: str, records: dict[int, PartRecord], settings: Settings
) -> tuple[Path | None, Path]:
    """Write ``<case>.pvd`` and ``summary.csv`` for every part ``records`` holds."""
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
        else:
            rows.append({"part": n, "time": r.time, "status": "failed", "error": r.error})
    columns = summary_columns()
    extra = sorted({k for row in rows for k in row} - set(columns))
    table = pd.DataFrame(rows, columns=columns + extra)
    summary = out_dir / SUMMARY
    write_csv_atomic(summary, table)
    return pvd, summary
