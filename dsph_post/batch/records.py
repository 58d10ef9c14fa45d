"""A part's record, written once when the part is done, and the manifest assembled from them.

A batch writes ``OUT/manifest.json`` when it starts (the run, the settings and the parts
it keeps or skips) and when it ends (every part). In between, each finished part's record
goes to a file of its own, ``OUT/.records/NNNN.json`` (:class:`RecordLog`), written once,
atomically; the batch's end folds them into the manifest and removes them. A batch killed
outright (``kill -9``) leaves the manifest of its start and the records of the parts it
finished: the next batch reads both (:func:`load_state`), so those parts are kept and
skipped, and the others are computed again.
"""

from __future__ import annotations

import json
import logging
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError
from ..io.atomic import write_text_atomic
from ..outputs import MANIFEST, load_manifest

log = logging.getLogger(__name__)

#: The folder of an output folder that holds the records of a running (or killed) batch.
RECORDS = ".records"


@dataclass
class PartRecord:
    """What the manifest says of one part (docs/outputs.md).

    ``status`` is ``"done"`` (its files written) or ``"failed"`` (``error`` says why).
    ``worker``: the process that made it and its peak memory
    (:func:`~dsph_post.batch.part.worker_memory`). ``track_digest``: the digest of the
    track arrays its ``.vtp`` holds (:func:`~dsph_post.tracks.rebuild_tracks`), once known.
    ``vtp_crc32``: the CRC-32 of the ``.vtp``'s bytes as last written (by the part, then
    wherever its track arrays rewrite it), so a re-run sees a bit flipped inside its
    compressed data (:mod:`.intact`), which carries no checksum of its own.
    """

    part: int
    time: Any
    status: str
    inputs: dict[str, str]
    worker: dict[str, Any]
    error: str = ""
    n_particles: int | None = None
    vtp: str | None = None
    outputs: dict[str, str] = field(default_factory=dict)
    summary: dict[str, Any] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    track_digest: str | None = None
    #: Bytes of each output but the ``.vtp`` (which the track arrays may rewrite), as
    #: written: a re-run recomputes a part whose file is not that size (:mod:`.intact`).
    sizes: dict[str, int] = field(default_factory=dict)
    vtp_crc32: str | None = None
    #: The record's JSON line once encoded, with the digests it was encoded with (a record
    #: is made whole at once; only ``track_digest`` and ``vtp_crc32`` are given later).
    _line: tuple[tuple[str | None, str | None], str] | None = field(
        default=None, init=False, repr=False, compare=False
    )

    @property
    def done(self) -> bool:
        """The part's files were written."""
        return self.status == "done"

    def as_dict(self) -> dict[str, Any]:
        """The record as the manifest holds it (its keys in this order)."""
        if not self.done:
            return {
                "part": self.part,
                "time": self.time,
                "status": self.status,
                "error": self.error,
                "inputs": self.inputs,
                "worker": self.worker,
            }
        out = {
            "part": self.part,
            "time": self.time,
            "status": self.status,
            "n_particles": self.n_particles,
            "vtp": self.vtp,
            "inputs": self.inputs,
            "outputs": self.outputs,
            **({"sizes": self.sizes} if self.sizes else {}),  # none: kept before they were
            **({"vtp_crc32": self.vtp_crc32} if self.vtp_crc32 else {}),
            "summary": self.summary,
            "notes": self.notes,
            "worker": self.worker,
        }
        if self.track_digest is not None:
            out["track_digest"] = self.track_digest
        return out

    @classmethod
    def from_dict(cls, data: Any) -> PartRecord | None:
        """A record read back from a manifest or a record file; None if it is not one."""
        if not isinstance(data, dict) or not isinstance(data.get("part"), int):
            return None
        if data.get("status") not in ("done", "failed"):
            return None
        return cls(
            part=data["part"],
            time=data.get("time"),
            status=data["status"],
            inputs=data.get("inputs") or {},
            worker=data.get("worker") or {},
            error=data.get("error", ""),
            n_particles=data.get("n_particles"),
            vtp=data.get("vtp"),
            outputs=data.get("outputs") or {},
            summary=data.get("summary") or {},
            notes=list(data.get("notes") or []),
            track_digest=data.get("track_digest"),
            sizes=data.get("sizes") or {},
            vtp_crc32=data["vtp_crc32"] if isinstance(data.get("vtp_crc32"), str) else None,
        )

    def warnings(self) -> list[str]:
        """The run-summary warnings this part carries (also when it is skipped)."""
        from ..io.discover import FLUID_ONLY_WARNING

        notes = list(self.notes)
        if self.summary.get("fluid_only"):
            notes.insert(0, FLUID_ONLY_WARNING)
        return notes


def json_safe(value: Any) -> Any:
    """``value`` with numpy scalars as Python numbers and non-finite floats as None."""
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def record_line(record: PartRecord) -> str:
    """One record as the manifest's line (and a record file's content), encoded once."""
    key = (record.track_digest, record.vtp_crc32)
    if record._line is None or record._line[0] != key:
        record._line = (key, json.dumps(json_safe(record.as_dict())))
    return record._line[1]


def manifest_text(manifest: dict[str, Any]) -> str:
    """The manifest as JSON: indented, but each part's record on one line.

    ``manifest["parts"]`` holds :class:`PartRecord` objects (or their dicts). The records
    are written by the json module's C encoder, one line each (``indent`` turns the C
    encoder off); the values are those of :func:`json_safe` and ``json.loads`` gives the
    same data back.
    """
    lines = []
    for key, value in manifest.items():
        name = json.dumps(key)
        if key == "parts" and value:
            records = [
                record_line(r) if isinstance(r, PartRecord) else json.dumps(json_safe(r))
                for r in value
            ]
            lines.append(f"{name}: [\n  " + ",\n  ".join(records) + "\n ]")
        else:
            lines.append(f"{name}: " + json.dumps(json_safe(value), indent=1).replace("\n", "\n "))
    return "{\n " + ",\n ".join(lines) + "\n}"


class RecordLog:
    """The records of the parts a batch finished, a file each, until its manifest has them.

    Parameters
    ----------
    out_dir : Path
        The output folder; the records go to ``out_dir / RECORDS``.
    """

    def __init__(self, out_dir: Path) -> None:
        self.folder = Path(out_dir) / RECORDS

    def path(self, part: int) -> Path:
        """The file of part ``part``'s record."""
        return self.folder / f"{part:04d}.json"

    def write(self, record: PartRecord) -> None:
        """Write ``record`` (atomically: a record file is whole or absent)."""
        write_text_atomic(self.path(record.part), record_line(record) + "\n")

    def read(self) -> dict[int, PartRecord]:
        """The records in the folder, by part (a file that is not one is left out)."""
        out: dict[int, PartRecord] = {}
        if not self.folder.is_dir():
            return out
        for path in sorted(self.folder.glob("[0-9]*.json")):
            try:
                record = PartRecord.from_dict(json.loads(path.read_text(encoding="utf-8")))
            except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError):
                record = None
            if record is not None:
                out[record.part] = record
            else:
                log.warning(
                    "%s: a damaged part record, not used; that part is computed again", path
                )
        return out

    def clear(self) -> None:
        """Remove the record files (the manifest now holds them)."""
        if self.folder.is_dir():
            for path in self.folder.glob("[0-9]*.json"):  # its own files only
                if path.is_file():
                    path.unlink()
            try:
                self.folder.rmdir()
            except OSError:  # something else put there: left alone
                pass


def load_state(out_dir: Path) -> dict[str, Any] | None:
    """The manifest an earlier batch left, with the records of the parts it finished after it.

    None when there is no usable manifest (:func:`~dsph_post.outputs.load_manifest`).
    """
    manifest = load_manifest(out_dir)
    if manifest is None:
        return None
    found = RecordLog(out_dir).read()
    if found:
        parts = {p["part"]: p for p in manifest["parts"] if isinstance(p, dict) and "part" in p}
        parts.update({n: r.as_dict() for n, r in found.items()})
        manifest["parts"] = [parts[n] for n in sorted(parts, key=_order)]
    return manifest


def _order(part: Any) -> tuple[int, Any]:
    return (0, part) if isinstance(part, int) else (1, str(part))


def parts_saved(out_dir: str | Path) -> list[int]:
    """The parts a batch in ``out_dir`` has saved so far (running or not), in order."""
    state = load_state(Path(out_dir))
    if state is None:
        raise InputError(Path(out_dir) / MANIFEST, "no manifest")
    return [p["part"] for p in state["parts"] if p.get("status") == "done"]


def save_manifest(out_dir: Path, manifest: dict[str, Any]) -> None:
    """Write ``manifest.json`` (:func:`manifest_text`) atomically."""
    write_text_atomic(out_dir / MANIFEST, manifest_text(manifest))
