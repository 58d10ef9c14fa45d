"""One model of a ``dsph-post run`` output folder: its manifest, series file and summary.

The batch writes the folder (docs/outputs.md); every reader of it (``plot``, ``paraview``,
:func:`dsph_post.open_output`) opens it here, so the manifest is parsed and checked in one
place::

    OUT/manifest.json          tool version, settings, constants, one record per part
    OUT/<case>.pvd             the ParaView series (parts with a .vtp)
    OUT/summary.csv            one row per part
    OUT/vtp/<case>_NNNN.vtp    every input and stage array of a part
    OUT/parts/<case>_NNNN_<table>.csv

A part's record holds ``part``, ``time``, ``status`` (``done`` or ``failed``), and for a
finished part ``n_particles``, ``vtp``, ``outputs`` (table name -> relative path),
``summary`` (its summary row) and ``notes``.
"""

from __future__ import annotations

import json
import logging
import re
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .errors import InputError

if TYPE_CHECKING:  # pragma: no cover
    import numpy as np
    import pandas as pd

    from .settings import Settings

log = logging.getLogger(__name__)

#: The file names of an output folder.
MANIFEST = "manifest.json"
SUMMARY = "summary.csv"


def read_table(path: Path, columns: tuple[str, ...] = ()) -> pd.DataFrame:
    """A CSV table of an output folder; InputError naming the file when it is damaged.

    ``columns``: those it must have (a hand-cut or bit-flipped header loses them).
    """
    import pandas as pd

    try:
        table = pd.read_csv(path)
    except (OSError, UnicodeDecodeError, ValueError) as exc:  # ParserError, EmptyDataError
        problem = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise InputError(path, f"not a readable CSV table (damaged?): {problem}") from None
    missing = [c for c in columns if c not in table.columns]
    if missing:
        raise InputError(path, f"damaged table: no column {', '.join(missing)}")
    return table


def series_file(out_dir: str | Path, case: str) -> Path:
    """The ParaView collection ``OUT/<case>.pvd``."""
    return Path(out_dir) / f"{case}.pvd"


def _parse_manifest(path: Path, batch: bool = False) -> dict[str, Any]:
    """The manifest's JSON object, or :class:`InputError` naming what is wrong."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise InputError(path, f"unreadable manifest: not valid JSON ({exc})") from exc
    except RecursionError as exc:
        raise InputError(path, "unreadable manifest: JSON nested too deeply") from exc
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(path, f"unreadable manifest: {exc}") from exc
    if not isinstance(data, dict):
        raise InputError(path, "manifest is not a JSON object")
    if not isinstance(data.get("parts", []), list):
        raise InputError(path, "not a dsph-post manifest ('parts' is not a list)")
    _check_manifest(path, data, batch)
    return data


#: The type of each manifest entry the tool reads (None allowed where noted).
_TOP_TYPES = {"case": str, "settings": dict, "stages": list, "constants": dict, "warnings": list}
_RECORD_TYPES = {
    "status": str,
    "summary": dict,
    "outputs": dict,
    "inputs": dict,
    "notes": list,
    "sizes": dict,
}


def _check_manifest(path: Path, data: dict[str, Any], batch: bool = False) -> None:
    """:class:`InputError` for a hand-damaged manifest: what the tool reads has its type.

    Every record's part number is a whole number >= 0 and appears once; its time a number
    (or null); a finished part's ``vtp`` a relative path inside the folder (or null), its
    ``n_particles`` a whole number, its ``summary`` and ``outputs`` tables (``inputs`` too); the
    settings a table of tables; the case a plain name. ``batch``: a finished part must
    also have its ``summary`` and ``outputs`` (the batch builds on them; readers do not
    need them). The message says which entry.
    """

    def bad(what: str) -> InputError:
        return InputError(
            path, f"damaged manifest: {what} (a dsph-post run with --force rewrites it)"
        )

    for key, kind in _TOP_TYPES.items():
        if key in data and not isinstance(data[key], kind):
            raise bad(f"{key!r} is {type(data[key]).__name__}, expected {kind.__name__}")
    case = data.get("case", "")
    if "/" in case or "\\" in case or case in (".", ".."):
        raise bad(f"'case' {case!r} is not a plain name")
    for name, section in data.get("settings", {}).items():
        if not isinstance(section, dict):
            raise bad(f"settings section {name!r} is not a table")
    seen: set[int] = set()
    for i, rec in enumerate(data.get("parts", [])):
        if not isinstance(rec, dict):
            raise bad(f"parts[{i}] is not a record")
        number = rec.get("part")
        if number is not None and (
            isinstance(number, bool) or not isinstance(number, int) or number < 0
        ):
            raise bad(f"parts[{i}] 'part' is {number!r}, expected a part number")
        if number in seen:
            raise bad(f"parts[{i}] repeats part {number}")
        seen.add(number)
        t = rec.get("time")
        if t is not None and (isinstance(t, bool) or not isinstance(t, int | float)):
            raise bad(f"parts[{i}] 'time' is {t!r}, expected a number")
        for key, kind in _RECORD_TYPES.items():
            if key in rec and not isinstance(rec[key], kind):
                raise bad(
                    f"parts[{i}] {key!r} is {type(rec[key]).__name__}, expected {kind.__name__}"
                )
        for key in ("outputs", "inputs"):
            if not all(isinstance(v, str) for v in rec.get(key, {}).values()):
                raise bad(f"parts[{i}] {key!r} holds a file name that is not text")
        for key, value in rec.get("summary", {}).items():
            if value is not None and not isinstance(value, str | int | float):
                raise bad(f"parts[{i}] summary {key!r} is a {type(value).__name__}, not a value")
        sizes = rec.get("sizes", {}).values()
        if not all(isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in sizes):
            raise bad(f"parts[{i}] 'sizes' holds a size that is not a whole number")
        if rec.get("status", "done") != "done":
            continue
        for key in ("summary", "outputs") if batch else ():
            if key not in rec:
                raise bad(f"parts[{i}] (a finished part) has no {key!r}")
        vtp = rec.get("vtp")
        if vtp is not None and (
            not isinstance(vtp, str) or Path(vtp).is_absolute() or ".." in Path(vtp).parts
        ):
            raise bad(f"parts[{i}] 'vtp' is {vtp!r}, expected a file name inside the folder")
        for name in rec.get("outputs", {}).values():
            if Path(name).is_absolute() or ".." in Path(name).parts:
                raise bad(f"parts[{i}] output {name!r} is not inside the folder")
        n = rec.get("n_particles")
        if n is not None and (isinstance(n, bool) or not isinstance(n, int) or n < 0):
            raise bad(f"parts[{i}] 'n_particles' is {n!r}, expected a whole number")


#: What to do about a damaged or missing output of a finished part (the readers' messages).
REPAIR = "the same `dsph-post run` command repairs the folder (it recomputes what is damaged)"


def _repairable(exc: InputError) -> InputError:
    """``exc`` (a damaged output file) with what to do about it."""
    return InputError(exc.path, f"{exc.problem}; {REPAIR}") if REPAIR not in str(exc) else exc


def load_manifest(out_dir: str | Path) -> dict[str, Any] | None:
    """The manifest an earlier batch left in ``out_dir``, for the batch to build on.

    Returns None when there is none, and when it cannot be used (with a warning naming the
    damage), so a damaged manifest never ends in a traceback: the batch then refuses the
    folder unless ``--force``, which recomputes every part.
    """
    path = Path(out_dir) / MANIFEST
    if not path.is_file():
        return None
    try:
        return _parse_manifest(path, batch=True)
    except InputError as exc:
        log.warning("%s; its parts are not reused", exc)
        return None


@dataclass(frozen=True)
class OutputFolder:
    """The finished results of a ``dsph-post run`` folder, read from its manifest.

    Made by :func:`open_output` (``dsph_post.open_output``).

    Attributes
    ----------
    out_dir : Path
        The folder.
    data : dict
        The manifest as written (settings, constants, stages, warnings, part records).
    case : str
        Case name; the series is ``out_dir / f"{case}.pvd"``.
    dim : int
        2 or 3.
    data2d_posy : float or None
        The y position of a 2D run's particles.
    parts : list of dict
        The finished parts' records (``status`` done), in part order.
    failed : list of dict
        The parts that failed, with their ``error``.
    stage_arrays : dict of str to list of str
        The point arrays each stage produced.
    """

    out_dir: Path
    data: dict
    case: str
    dim: int
    data2d_posy: float | None
    parts: list[dict]
    failed: list[dict]
    stage_arrays: dict[str, list[str]]

    @property
    def manifest(self) -> Path:
        """The manifest file."""
        return self.out_dir / MANIFEST

    @property
    def pvd(self) -> Path:
        """The ParaView collection file of the series."""
        return series_file(self.out_dir, self.case)

    @property
    def input(self) -> str:
        """The run the batch read (its folder or file)."""
        return str(self.data.get("input", ""))

    @property
    def stages(self) -> list[str]:
        """The stages the batch ran."""
        return [str(s) for s in self.data.get("stages", [])]

    @property
    def warnings(self) -> list[str]:
        """The run's warnings, as the batch reported them."""
        return [str(w) for w in self.data.get("warnings", [])]

    @property
    def numbers(self) -> list[int]:
        """The finished parts' numbers."""
        return [int(p["part"]) for p in self.parts]

    def all_stage_arrays(self) -> list[str]:
        """Every stage array name, in manifest order, without repeats."""
        names: list[str] = []
        for arrays in self.stage_arrays.values():
            names.extend(a for a in arrays if a not in names)
        return names

    def record(self, part: int | dict) -> dict:
        """The record of a finished part (a number or a record of :attr:`parts`)."""
        if isinstance(part, dict):
            return part
        for rec in self.parts:
            if rec["part"] == part:
                return rec
        why = next(
            (f": it failed ({r.get('error')})" for r in self.failed if r["part"] == part), ""
        )
        raise InputError(self.manifest, f"part {part} is not a finished part of this folder{why}")

    def vtp(self, part: int | dict) -> Path:
        """The ``.vtp`` file of one part."""
        rec = self.record(part)
        if not rec.get("vtp"):
            raise InputError(self.manifest, f"part {rec['part']} has no .vtp (output.vtp off)")
        return self.out_dir / rec["vtp"]

    def settings(self) -> Settings:
        """The batch's settings (every section), as a :class:`~dsph_post.settings.Settings`."""
        from .settings import Settings

        saved = self.data.get("settings") or {}
        settings = Settings()
        known = settings.sections()
        settings.update(
            {k: v for k, v in saved.items() if k in known and isinstance(v, dict)},
            origin=str(self.manifest),
        )
        return settings.validate()

    def summary(self) -> pd.DataFrame:
        """``summary.csv`` as a DataFrame, one row per part (docs/outputs.md)."""
        path = self.out_dir / SUMMARY
        if not path.is_file():
            raise InputError(path, f"no summary.csv in the output folder; {REPAIR}")
        try:
            return read_table(path, ("part",))
        except InputError as exc:
            raise _repairable(exc) from None

    def arrays(self, part: int | dict) -> dict[str, np.ndarray]:
        """A part's point arrays from its ``.vtp``: ``Pos`` first, then every array."""
        from .io.vtp import read_vtp

        try:
            points, arrays, _ = read_vtp(self.vtp(part))
        except InputError as exc:
            raise _repairable(exc) from None
        return {"Pos": points, **arrays}

    def table(self, part: int | dict, name: str) -> pd.DataFrame:
        """A per-part table (``parts/<case>_NNNN_<name>.csv``) as a DataFrame."""
        rec = self.record(part)
        outputs = rec.get("outputs") or {}
        if name not in outputs or name == "vtp":
            have = ", ".join(k for k in outputs if k != "vtp") or "none"
            raise InputError(self.manifest, f"part {rec['part']} has no table {name!r} ({have})")
        return read_table(self.out_dir / outputs[name])

    def check_series(self) -> OutputFolder:
        """Check the ``.pvd`` and every finished part's ``.vtp`` are there; returns self.

        Raises
        ------
        InputError
            No finished part with a ``.vtp``, or the series or a ``.vtp`` missing.
        """
        if not self.parts:
            raise InputError(self.manifest, "manifest lists no finished parts")
        if not self.pvd.is_file():
            raise InputError(
                self.pvd, f"the series file named by the manifest's case is missing; {REPAIR}"
            )
        for part in self.parts:
            if not self.vtp(part).is_file():
                raise InputError(
                    self.vtp(part), f"part {part['part']} listed in manifest is missing; {REPAIR}"
                )
        try:
            text = self.pvd.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError):
            text = ""
        listed = sorted(re.findall(r'file="([^"]*)"', text))
        wanted = sorted(str(p["vtp"]) for p in self.parts if p.get("vtp"))
        if listed != wanted or not text.rstrip().endswith("</VTKFile>"):
            raise InputError(self.pvd, f"does not list the manifest's parts (damaged?); {REPAIR}")
        return self

    def __repr__(self) -> str:
        return (
            f"<OutputFolder {self.out_dir}: {self.case}, {len(self.parts)} part(s) done, "
            f"{len(self.failed)} failed, stages {'+'.join(self.stages) or 'none'}>"
        )


def open_output(out_dir: str | Path) -> OutputFolder:
    """Read and check the manifest of a ``dsph-post run`` output folder.

    Parameters
    ----------
    out_dir : str or Path
        Folder written by ``dsph-post run PATH -o OUT``.

    Returns
    -------
    OutputFolder

    Raises
    ------
    InputError
        When the folder or its ``manifest.json`` is missing, unreadable, or lacks a
        required key (``case``, ``dim``, ``parts``, ``arrays``), or a part record lacks
        ``part``, ``time`` or (finished) ``vtp`` / ``n_particles``.
    """
    out = Path(out_dir)
    manifest = out / MANIFEST
    if not out.is_dir():
        raise InputError(out, "not a directory; expected the output of `dsph-post run -o OUT`")
    if not manifest.is_file():
        raise InputError(out, "no manifest.json; is this the output of `dsph-post run -o OUT`?")
    data = _parse_manifest(manifest)
    for key in ("case", "dim", "parts", "arrays"):
        if key not in data:
            raise InputError(manifest, f"manifest has no {key!r}")
    if data["dim"] not in (2, 3):
        raise InputError(manifest, f"manifest 'dim' is {data['dim']!r}, expected 2 or 3")
    done, failed = [], []
    for i, part in enumerate(data["parts"]):
        if not isinstance(part, dict):
            raise InputError(manifest, f"parts[{i}] is not a record")
        status = part.get("status", "done")
        need = ("part", "time") + (("vtp", "n_particles") if status == "done" else ())
        for key in need:
            if key not in part:
                raise InputError(manifest, f"parts[{i}] has no {key!r}")
        (done if status == "done" else failed).append(part)
    arrays = data["arrays"]
    if not isinstance(arrays, dict) or not all(isinstance(v, list) for v in arrays.values()):
        raise InputError(manifest, "manifest 'arrays' must map stage names to lists of arrays")
    posy = data.get("data2d_posy")
    return OutputFolder(
        out_dir=out.resolve(),
        data=data,
        case=str(data["case"]),
        dim=int(data["dim"]),
        data2d_posy=None if posy is None else float(posy),
        parts=sorted(done, key=lambda p: p["part"]),
        failed=failed,
        stage_arrays={str(k): [str(a) for a in v] for k, v in arrays.items()},
    )
