"""Output-folder fuzzing (issue 27, deliverable 5): a clear message or a result, never a traceback.

A finished output folder of a small run (a synthetic sloshing run of 2 bi4 parts, every
stage, made once by ``dsph-post run``) is copied and damaged by one seeded mutation: a file
truncated at a random offset, random bytes flipped, a file deleted, replaced by an empty
file, a directory or a symlink to elsewhere (an input part, a file outside, a missing
path), a manifest record duplicated or dropped, the manifest replaced by garbage JSON,
``summary.csv`` / the ``.pvd`` / ``tracks.csv`` removed, a record of a killed batch added
to ``.records/`` (whole, damaged or garbage), an unknown file added. Then the readers a
user would call run on the damaged folder, in-process:

* :func:`dsph_post.open_output`, its summary, settings and one part's arrays: only
  :class:`~dsph_post.errors.DsphPostError` may be raised;
* ``dsph-post plot <one subcommand>`` (click's CliRunner with the real ``main``);
* ``dsph-post run`` on the same input into the folder (a resume), after which, when it
  exits 0, :func:`dsph_post.open_output` must open the folder and read every part.

A CLI call passes when it raised nothing but ``SystemExit`` with exit 0, 1 (parts failed)
or 2 (bad input) and, when not 0, said something. No input file may change (a symlink into
the input is a mutation). Case ``k`` is rebuilt alone from ``default_rng([SEED, k])``.
The suite runs one case of each mutation (:func:`quick_cases`, ~30 s); the full
:data:`CASES` (~1 s each) run with ``python -m benchmarks fuzz_output`` or
``python tests/test_fuzz_output_folder.py [CASES [FIRST]] [--no-draw]``, which print the
table of docs/reliability.md (``--no-draw``: the plots' figures are made but not rendered).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import signal
import sys
import time
import traceback
from collections import Counter
from collections.abc import Iterable
from pathlib import Path
from unittest import mock

import numpy as np
import pytest

#: The master seed of the fuzzer.
SEED = 20261221
#: Cases of the full fuzz (the issue asks for at least 2,000).
CASES = 2000
#: A case taking longer than this fails (a hang).
CASE_SECONDS = 60.0

MUTATIONS = (
    "truncate", "flip", "delete", "empty", "directory", "symlink", "duplicate_record",
    "drop_record", "garbage_json", "remove_summary", "remove_pvd", "remove_tracks",
    "records", "unknown_file",
)  # fmt: skip
PLOTS = ("tracks", "coherent", "sequence", "movement", "grid")
GARBAGE_JSON = [
    "", "{", "[]", "null", "1", '"x"', '{"parts": 3}', '{"parts": [1, 2]}', '{"parts": [{}]}',
    '{"tool": "dsph-post"}', "\ufeff{}", '{"parts": [null]}', "{" * 5000, "nan", "\x00\x01",
    '{"parts": [{"part": -1, "status": "done"}]}', '{"parts": [{"part": 1e400}]}',
]  # fmt: skip


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def snapshot(root: Path) -> dict[str, str]:
    """Every file under ``root`` (the input run) and its digest."""
    return {str(p.relative_to(root)): _sha(p) for p in sorted(root.rglob("*")) if p.is_file()}


def make_base(root: Path) -> tuple[Path, Path, int]:
    """``(input run, finished output folder, a fluid idp)`` under ``root``."""
    from click.testing import CliRunner

    import dsph_post as dp
    from dsph_post.cli import main
    from dsph_post.synth.rundir import write_run
    from dsph_post.synth.scenes import SCENES

    run = write_run(SCENES["sloshing"](dp=0.02, parts=2, seed=1), root / "run", formats=("bi4",))
    out = root / "base"
    res = CliRunner().invoke(main, ["run", str(run), "-o", str(out)])
    assert res.exit_code == 0, res.output
    frame = dp.open_run(run).frame(0)
    idp = int(frame.idp[frame.fluid][len(frame.idp[frame.fluid]) // 2])
    return run, out, idp


def _files(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_file())


def mutate(k: int, folder: Path, run: Path) -> str:
    """Apply case ``k``'s mutation to ``folder`` (a copy of the base); its description."""
    rng = np.random.default_rng([SEED, k])
    mutation = MUTATIONS[int(rng.integers(len(MUTATIONS)))]
    files = _files(folder)
    name = files[int(rng.integers(len(files)))]
    path = folder / name
    manifest = folder / "manifest.json"
    if mutation == "truncate":
        data = path.read_bytes()
        at = int(rng.integers(len(data))) if data else 0
        path.write_bytes(data[:at])
        return f"{mutation} {name} at {at} of {len(data)}"
    if mutation == "flip":
        buf = bytearray(path.read_bytes())
        flips = int(rng.integers(1, 9))
        for _ in range(flips if buf else 0):
            buf[int(rng.integers(len(buf)))] ^= 1 << int(rng.integers(8))
        path.write_bytes(bytes(buf))
        return f"{mutation} {flips} bit(s) of {name}"
    if mutation == "delete":
        path.unlink()
        return f"{mutation} {name}"
    if mutation == "empty":
        path.write_bytes(b"")
        return f"{mutation} {name}"
    if mutation == "directory":
        path.unlink()
        path.mkdir()
        if rng.random() < 0.5:
            (path / "inside.txt").write_text("x")
        return f"{mutation} {name}"
    if mutation == "symlink":
        inputs = sorted(p for p in run.rglob("*") if p.is_file())
        choice = int(rng.integers(3))
        if choice == 0:  # into the input: a writer following it would change an input file
            target = inputs[int(rng.integers(len(inputs)))]
        elif choice == 1:
            target = folder.parent / "elsewhere.bin"
            target.write_bytes(bytes(rng.integers(0, 256, 64, dtype=np.uint8)))
        else:
            target = folder.parent / "missing"
        path.unlink()
        path.symlink_to(target)
        return f"{mutation} {name} -> {target.name}"
    if mutation in ("duplicate_record", "drop_record", "records"):
        data = json.loads(manifest.read_text(encoding="utf-8"))
        parts = data["parts"]
        i = int(rng.integers(len(parts)))
        if mutation == "duplicate_record":
            parts.insert(i, json.loads(json.dumps(parts[i])))
            manifest.write_text(json.dumps(data, indent=1), encoding="utf-8")
            return f"{mutation} {i}"
        if mutation == "drop_record":
            parts.pop(i)
            manifest.write_text(json.dumps(data, indent=1), encoding="utf-8")
            return f"{mutation} {i}"
        records = folder / ".records"
        records.mkdir(exist_ok=True)
        record = json.dumps(parts[i])
        kind = int(rng.integers(3))
        if kind == 1:
            record = record[: int(rng.integers(len(record)))]
        elif kind == 2:
            record = GARBAGE_JSON[int(rng.integers(len(GARBAGE_JSON)))]
        (records / f"{parts[i]['part']:04d}.json").write_text(record, encoding="utf-8")
        return f"{mutation} {parts[i]['part']} ({['whole', 'truncated', 'garbage'][kind]})"
    if mutation == "garbage_json":
        text = GARBAGE_JSON[int(rng.integers(len(GARBAGE_JSON)))]
        manifest.write_text(text, encoding="utf-8")
        return f"{mutation} {text[:20]!r}"
    if mutation in ("remove_summary", "remove_pvd", "remove_tracks"):
        which = {"remove_summary": "summary.csv", "remove_tracks": "tracks.csv"}.get(mutation)
        target = folder / which if which else next(folder.glob("*.pvd"))
        target.unlink()
        return mutation
    # unknown_file
    where = [folder, folder / "vtp", folder / "parts"][int(rng.integers(3))]
    unknown = (
        where / ["notes.txt", "x.vtp", "Case_9999.vtp", "x.csv", ".hidden"][int(rng.integers(5))]
    )
    unknown.write_bytes(bytes(rng.integers(0, 256, int(rng.integers(0, 200)), dtype=np.uint8)))
    return f"{mutation} {unknown.relative_to(folder)}"


def _undrawn(fig, fname, *args, **kwargs) -> None:
    Path(fname).write_bytes(b"\x89PNG\r\n\x1a\n")


class _Timeout(Exception):
    pass


def _alarm(signum, frame):
    raise _Timeout()


def _api(folder: Path, every: bool = False) -> str:
    """Open the folder as a user would; ``""`` or the DsphPostError's message."""
    import dsph_post as dp
    from dsph_post.errors import DsphPostError

    try:
        out = dp.open_output(folder)
        out.summary()
        out.settings()
        numbers = out.numbers
        for number in numbers if every else numbers[:1]:
            out.arrays(number)
    except DsphPostError as exc:
        return str(exc) or "(empty message)"
    return ""


def _cli(args: list[str]) -> tuple[int, str]:
    """``(exit code, output)``; raises AssertionError on a traceback or a silent failure."""
    from click.testing import CliRunner

    from dsph_post.cli import main

    res = CliRunner().invoke(main, args)
    exc = res.exception
    if exc is not None and not isinstance(exc, SystemExit):
        tb = "".join(traceback.format_exception(exc)).strip().splitlines()
        raise AssertionError(f"{type(exc).__name__}: {exc!s:.300} at {tb[-3:-1]}")
    if res.exit_code not in (0, 1, 2):
        raise AssertionError(f"exit {res.exit_code}: {res.output[-300:]}")
    if res.exit_code and not res.output.strip():
        raise AssertionError(f"exit {res.exit_code} without a message")
    return res.exit_code, res.output


def run_case(k: int, base: Path, run: Path, idp: int, work: Path) -> tuple[str, str, str]:
    """``(mutation, outcome, detail)``: outcome ``ok``, ``refused`` (a message), ``FAILED``.

    ``unrepaired``: no traceback, but a resume that exited 0 left a folder
    :func:`dsph_post.open_output` refuses (with a clear message): before the record kept
    each ``.vtp``'s CRC-32, bits flipped inside its compressed data (batch/intact.py).
    """
    folder = work / f"case_{k:05d}"
    shutil.copytree(base, folder, symlinks=True)
    before = snapshot(run)
    what = mutate(k, folder, run)
    rng = np.random.default_rng([SEED, k, 1])
    plot = PLOTS[int(rng.integers(len(PLOTS)))]
    args = ["plot", plot, str(folder), "--png", str(work / f"case_{k:05d}.png")]
    if plot in ("coherent", "sequence", "grid"):
        args += ["--part", str(int(rng.integers(2)))]
    if plot == "sequence":
        args += ["--idp", str(idp)]
    refused = False
    old = signal.signal(signal.SIGALRM, _alarm)
    signal.setitimer(signal.ITIMER_REAL, CASE_SECONDS)
    step = "open_output"
    try:
        refused |= bool(_api(folder))
        step = " ".join(args[:2])
        refused |= _cli(args)[0] != 0
        step = "run"
        code, said = _cli(["run", str(run), "-o", str(folder)])
        refused |= code != 0
        if code == 0:
            step = "open_output after run"
            msg = _api(folder, every=True)
            if msg:  # what a re-run should have repaired (batch/intact.py)
                return what, "unrepaired", f"{step}: run exit 0 left a folder refused: {msg[:300]}"
    except _Timeout:
        return what, "FAILED", f"{step}: longer than {CASE_SECONDS} s"
    except AssertionError as exc:
        return what, "FAILED", f"{step}: {exc}"
    except BaseException as exc:  # noqa: BLE001 - any other exception is the failure
        tb = "".join(traceback.format_exception(exc)).strip().splitlines()
        return what, "FAILED", f"{step}: {type(exc).__name__}: {exc!s:.300} at {tb[-3:-1]}"
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
        shutil.rmtree(folder, ignore_errors=True)
        for stray in (work / f"case_{k:05d}.png", work / "elsewhere.bin"):
            if stray.is_symlink() or stray.is_file():
                stray.unlink()
    if snapshot(run) != before:
        return what, "FAILED", "an input file changed"
    return what, "refused" if refused else "ok", ""


def fuzz(
    root: Path,
    cases: Iterable[int],
    progress: bool = False,
    made: tuple[Path, Path, int] | None = None,
    draw: bool = True,
) -> list[tuple[int, str, str, str]]:
    """The cases numbered ``cases``: ``(k, mutation, outcome, detail)`` each.

    ``made``: what :func:`make_base` returned (made under ``root`` when None). ``draw``
    False: a plot's figure is made from the folder as always, but not rendered (its PNG is
    a stub): 4-5 times faster, as rendering is most of a case's time.
    """
    run, base, idp = made or make_base(root)
    work = root / "work"
    work.mkdir(exist_ok=True)
    results = []
    for k in cases:
        with contextlib.ExitStack() as stack:
            if not draw:
                stack.enter_context(mock.patch("matplotlib.figure.Figure.savefig", _undrawn))
            what, outcome, detail = run_case(k, base, run, idp, work)
        results.append((k, what, outcome, detail))
        if progress and (outcome in ("FAILED", "unrepaired") or (k + 1) % 100 == 0):
            print(f"case {k}: {outcome} ({what}) {detail}", file=sys.stderr, flush=True)
    return results


def _check(results: list[tuple[int, str, str, str]]) -> None:
    failures = [r for r in results if r[2] == "FAILED"]
    assert not failures, "\n".join(f"case {k} ({w}): {d}" for k, w, _, d in failures[:20])


def test_the_cases_are_reproducible(tmp_path: Path):
    def state(k: int, name: str) -> tuple[str, dict[str, str]]:
        folder = tmp_path / name
        (folder / "vtp").mkdir(parents=True)
        (folder / "parts").mkdir()
        for i in range(2):
            (folder / "vtp" / f"C_{i:04d}.vtp").write_bytes(bytes(range(256)) * 4)
        (folder / "summary.csv").write_text("part,x\n0,1\n1,2\n")
        (folder / "tracks.csv").write_text("idp\n1\n")
        (folder / "C.pvd").write_text("<VTKFile/>")
        (folder / "manifest.json").write_text(json.dumps({"parts": [{"part": 0}, {"part": 1}]}))
        what = mutate(k, folder, tmp_path / "in")
        seen = {
            str(p.relative_to(folder)): (os.readlink(p) if p.is_symlink() else _sha(p))
            for p in folder.rglob("*")
            if p.is_file() or p.is_symlink()
        }
        shutil.rmtree(folder)
        return what, seen

    (tmp_path / "in").mkdir()
    (tmp_path / "in" / "Part_0000.bi4").write_bytes(b"x")
    for k in (0, 7, 1999):
        assert state(k, "a") == state(k, "b")
    assert len({state(k, "a")[0].split()[0] for k in range(200)}) == len(MUTATIONS)


def mutation_of(k: int) -> str:
    """Case ``k``'s mutation (the first draw of its RNG), without making it."""
    return MUTATIONS[int(np.random.default_rng([SEED, k]).integers(len(MUTATIONS)))]


def quick_cases() -> list[int]:
    """The first case past the full run's of each mutation: every mutation once."""
    first: dict[str, int] = {}
    k = CASES
    while len(first) < len(MUTATIONS):
        first.setdefault(mutation_of(k), k)
        k += 1
    return sorted(first.values())


@pytest.fixture(scope="module")
def made(tmp_path_factory) -> tuple[Path, Path, int]:
    return make_base(tmp_path_factory.mktemp("fuzz_output"))


@pytest.mark.slow
def test_a_damaged_table_is_named(made, tmp_path: Path):
    """Found by the fuzz: an empty summary.csv, a tracks.csv without its columns."""
    import dsph_post as dp
    from dsph_post.errors import InputError

    _, base, _ = made
    out = tmp_path / "out"
    shutil.copytree(base, out)
    (out / "summary.csv").write_bytes(b"")
    with pytest.raises(InputError, match="summary.csv: not a readable CSV table"):
        dp.open_output(out).summary()
    (out / "tracks.csv").write_text("idp,x\n1,2\n")
    code, said = _cli(["plot", "tracks", str(out), "--png", str(tmp_path / "t.png")])
    assert code == 2 and "tracks.csv: damaged table: no column disc_parts" in said, said


@pytest.mark.slow
def test_fuzz_output_folder_every_mutation(made, tmp_path: Path):
    """One seeded case of each mutation (~30 s); the full run: ``python -m benchmarks
    fuzz_output``."""
    results = fuzz(tmp_path, quick_cases(), made=made)
    assert {w.split()[0] for _, w, _, _ in results} == set(MUTATIONS)
    _check(results)


def report(
    cases: int = CASES, first: int = 0, draw: bool = True
) -> list[tuple[int, str, str, str]]:
    """Run cases ``first .. first + cases - 1`` and print the table of docs/reliability.md."""
    import tempfile

    start = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        results = fuzz(Path(tmp), range(first, first + cases), progress=True, draw=draw)
    took = time.perf_counter() - start
    table = Counter((w.split()[0], o) for _, w, o, _ in results)
    outcomes = ("ok", "refused", "unrepaired", "FAILED")
    print(
        "| mutation | cases | read or repaired | refused with a message | left damaged | failures |"
    )
    print("|---|---:|---:|---:|---:|---:|")
    for m in MUTATIONS:
        row = [table[(m, o)] for o in outcomes]
        print(f"| {m} | {sum(row):,} | " + " | ".join(f"{n:,}" for n in row) + " |")
    row = [sum(table[(m, o)] for m in MUTATIONS) for o in outcomes]
    print(f"| **all** | **{sum(row):,}** | " + " | ".join(f"**{n:,}**" for n in row) + " |")
    drawn = "plots drawn" if draw else "plots not drawn"
    print(
        f"{len(results)} cases (seed {SEED}, {first}-{first + cases - 1}, {drawn}) in {took:.1f} s"
    )
    for k, w, o, d in results:
        if o in ("FAILED", "unrepaired"):
            print(f"case {k} ({w}): {d}")
    return results


if __name__ == "__main__":
    # python tests/test_fuzz_output_folder.py [CASES [FIRST]] [--no-draw]
    numbers = [int(a) for a in sys.argv[1:] if not a.startswith("--")]
    report(*numbers[:2], draw="--no-draw" not in sys.argv)
