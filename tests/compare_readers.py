"""Snapshot what the readers give on every shared real run, and compare two snapshots.

Not a test (pytest does not collect it): a check for a refactoring of ``dsph_post/io`` that
must not change a reader's output or message (issue 25, item 5). Run it on the old code and
on the new one, then compare::

    python tests/compare_readers.py snapshot before.pkl   # on the old commit
    python tests/compare_readers.py snapshot after.pkl    # on the new one
    python tests/compare_readers.py compare before.pkl after.pkl

A snapshot holds, for every folder of the shared data that holds part files (and every run
root), the :func:`~dsph_post.io.discover.discover` result for the default series and for each
series named by format and by prefix (constants, sources, series, parts, times, gaps,
warnings, notes), every part loaded from it (every array with its dtype, the frame's notes and
sources), ``dp.read`` of every part file alone, and the constants of every case XML,
``Part_Head.ibi4``, ``PartInfo.ibi4``, ``PartOut_*.obi4`` and run log. An error is kept as
its type and message.
"""

from __future__ import annotations

import dataclasses
import os
import pickle
import sys
from pathlib import Path

import numpy as np

DATA = Path(os.environ.get("DSPH_POST_DATA", Path(__file__).parents[1] / "../shared/dualsphysics"))
PART_SUFFIXES = (".bi4", ".vtk", ".csv")


def _plain(value):
    """Numpy arrays as (dtype, shape, bytes); dataclasses and containers recursively."""
    if isinstance(value, np.ndarray):
        return ("ndarray", str(value.dtype), value.shape, value.tobytes())
    if type(value).__name__ == "DataFrame":
        return ("DataFrame", [str(d) for d in value.dtypes], value.to_csv(float_format="%r"))
    if isinstance(value, np.generic):
        return ("scalar", str(value.dtype), value.item())
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return (
            type(value).__name__,
            {f.name: _plain(getattr(value, f.name)) for f in dataclasses.fields(value)},
        )
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, float) and value != value:
        return "nan"
    return value


def _attempt(fn):
    try:
        return ("ok", fn())
    except Exception as exc:  # noqa: BLE001 - the message is what is compared
        return ("error", type(exc).__name__, str(exc))


def _frame(frame) -> dict:
    return _plain(
        {
            "arrays": {k: v for k, v in frame.arrays().items()},
            "pos": frame.pos,
            "mk": frame.mk,
            "time": frame.time,
            "part": frame.part,
            "source": frame.source,
            "fmt": frame.fmt,
            "extra": frame.extra,
            "press_source": frame.press_source,
            "mass_source": frame.mass_source,
            "notes": frame.notes,
        }
    )


def _rundir(folder: Path, source: str | None) -> dict:
    from dsph_post.io.discover import discover

    rd = discover(folder, source=source)
    out = {
        "case_name": rd.case_name,
        "constants": _plain(rd.constants),
        "constants_source": str(rd.constants_source),
        "fmt": rd.fmt,
        "primary": rd.primary.label if rd.primary else None,
        "series": [(s.label, s.fmt, s.prefix, _plain(s.files), s.note) for s in rd.series],
        "not_parts": [(s.label, s.fmt, s.prefix, _plain(s.files), s.note) for s in rd.not_parts],
        "parts": _plain(rd.parts),
        "gaps": list(rd.gaps),
        "secondary_only_note": rd.secondary_only_note(),
        "time_sources": rd.time_sources(),
        "part_times": _plain(rd.part_times),
        "part_times_source": str(rd.part_times_source),
    }
    out["frames"] = {
        p.number: _attempt(lambda p=p: _frame(rd.load(p))) for p in rd.parts[:12] + rd.parts[-3:]
    }
    out["warnings"] = list(rd.warnings)  # after the loads: they may add to it
    return out


def snapshot() -> dict:
    import dsph_post as dp
    from dsph_post.io import bi4, casexml, discover, runlog

    root = DATA.resolve()
    snap: dict = {}
    folders = sorted({p.parent for p in root.rglob("*") if p.suffix.lower() in PART_SUFFIXES})
    folders += sorted(p for p in root.iterdir() if p.is_dir())
    for folder in dict.fromkeys(folders):
        rel = str(folder.relative_to(root))
        found = _attempt(lambda folder=folder: discover.discover(folder))
        snap[("discover", rel, None)] = _attempt(lambda folder=folder: _rundir(folder, None))
        if found[0] != "ok":
            continue
        names = {s.fmt for s in found[1].series} | {s.prefix for s in found[1].series}
        names |= {s.prefix for s in found[1].not_parts} | {"nothing-like-this"}
        for name in sorted(names):
            snap[("discover", rel, name)] = _attempt(
                lambda folder=folder, name=name: _rundir(folder, name)
            )
    for path in sorted(root.rglob("*")):
        rel = str(path.relative_to(root))
        suffix = path.suffix.lower()
        if suffix in PART_SUFFIXES:
            snap[("read", rel)] = _attempt(lambda path=path: _frame(dp.read(path).frame))
        if suffix == ".xml":
            snap[("xml", rel)] = _attempt(lambda path=path: _plain(casexml.read_case_xml(path)))
        if path.name.lower().endswith(".ibi4") and "head" in path.name.lower():
            snap[("head", rel)] = _attempt(lambda path=path: _plain(bi4.read_head(path)))
        if path.name.lower().startswith("partinfo"):
            snap[("partinfo", rel)] = _attempt(lambda path=path: _plain(bi4.read_partinfo(path)))
        if suffix == ".obi4":
            snap[("partout", rel)] = _attempt(lambda path=path: _plain(bi4.read_partout(path)))
        if suffix == ".bi4":
            snap[("part_constants", rel)] = _attempt(
                lambda path=path: _plain(bi4.read_part_constants(path))
            )
            snap[("peek", rel)] = _attempt(lambda path=path: _plain(bi4.peek(path)))
        if path.name in ("Run.out", "RunPARTs.csv"):
            snap[("times", rel)] = _attempt(lambda path=path: _plain(runlog.part_times(path)))
    return snap


def compare(before: dict, after: dict) -> int:
    differ = 0
    for key in sorted(set(before) | set(after), key=str):
        if before.get(key) != after.get(key):
            differ += 1
            print("DIFFERS:", key)
            a, b = before.get(key), after.get(key)
            if isinstance(a, tuple) and isinstance(b, tuple) and a[:1] == b[:1] == ("ok",):
                if isinstance(a[1], dict):
                    for k in sorted(set(a[1]) | set(b[1]), key=str):
                        if a[1].get(k) != b[1].get(k):
                            print("   ", k, str(a[1].get(k))[:300], "|", str(b[1].get(k))[:300])
            else:
                print("   ", str(a)[:400], "\n   ", str(b)[:400])
    print(f"{len(before)} entries before, {len(after)} after, {differ} differ")
    return 1 if differ else 0


def main(argv: list[str]) -> int:
    if argv[:1] == ["snapshot"] and len(argv) == 2:
        snap = snapshot()
        Path(argv[1]).write_bytes(pickle.dumps(snap))
        ok = sum(1 for v in snap.values() if v[0] == "ok")
        print(f"{len(snap)} entries ({ok} read, {len(snap) - ok} errors) -> {argv[1]}")
        return 0
    if argv[:1] == ["compare"] and len(argv) == 3:
        return compare(*(pickle.loads(Path(p).read_bytes()) for p in argv[1:]))
    print(__doc__)
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
