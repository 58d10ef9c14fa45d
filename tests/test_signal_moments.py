"""SIGINT / SIGTERM at many moments of ``dsph-post run``, then the same command resumes.

Issue 27, deliverable 2: any SIGINT or SIGTERM at any moment gives 130 / 143 with the
finished parts kept and the folder consistent, and the same command then resumes to
outputs identical to an uninterrupted run's, serial and ``-j 2``. A trial starts the CLI in
a process of its own on parts 0-2 of the real 2D run (the ``discontinuities`` stage),
sends one signal at a seeded moment, checks the exit code, the message and the folder,
then runs the same command again and compares the folder with an uninterrupted run's byte
for byte (``summary.csv`` and ``manifest.json`` with their timing columns and the
worker's PID and memory left out: :func:`comparable`).

A moment is drawn (``default_rng([SEED, k])``) either as a delay from the start
(0 to the uninterrupted run's wall time: Python starting, the imports, reading the
settings, discovery, the first part's kernels loading) or as a short delay after an event
seen in the folder: the first ``.vtp`` (or its temporary) in ``vtp/`` (a part's writes,
the next part's computation) or the last part's record in ``.records/`` (the final
writes: the series, the summary, the tracks, the manifest).

The suite runs one moment for each signal and ``--jobs`` (4.5 minutes at a load average
of 8); the full run is ``PYTHONPATH=$PWD python tests/test_signal_moments.py [MOMENTS
[FIRST]]``, which prints the table of docs/reliability.md (issue 27, "Signals at many
moments").
"""

from __future__ import annotations

import io
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

ROOT = Path(__file__).resolve().parents[1]
CASE = "CaseOpenFtMove"
PARTS = 3
STAGES = "discontinuities"
SEED = 20261221
CLI = "from dsph_post._entry import main; main()"  # the console script (pyproject.toml)
CODES = {"SIGINT": 130, "SIGTERM": 143}
#: The configurations a moment is drawn for: (signal, --jobs).
CONFIGS = [(s, j) for j in (1, 2) for s in ("SIGINT", "SIGTERM")]
STALE_LOCK = "took over the stale lock of a dsph-post run"
EVENTS = ("start", "first vtp", "last record")
#: Seconds one command may take (a loaded machine: the real run takes 10-25 s here).
TIMEOUT = 300


def make_run(dst: Path, run2d: Path) -> Path:
    """Parts 0-2 of the real 2D run with its case XML, in ``dst``."""
    (dst / "data").mkdir(parents=True)
    shutil.copy(run2d / f"{CASE}.xml", dst)
    for k in range(PARTS):
        shutil.copy(run2d / "data" / f"Part_{k:04d}.bi4", dst / "data")
    return dst


def command(run: Path, out: Path, jobs: int, extra: tuple[str, ...] = ()) -> list[str]:
    return [sys.executable, "-c", CLI, "run", str(run), "-o", str(out), "-j", str(jobs)] + [
        "--stages",
        STAGES,
        *extra,
    ]


def start(args: list[str], cwd: Path, session: bool = False) -> subprocess.Popen:
    """The command; ``session``: in a process group of its own (for :func:`os.killpg`)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.Popen(
        args,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        cwd=cwd,
        start_new_session=session,
    )


def uninterrupted(run: Path, out: Path, jobs: int, extra: tuple[str, ...] = ()) -> float:
    """Run the batch whole; its wall time."""
    t0 = time.perf_counter()
    proc = start(command(run, out, jobs, extra), out.parent)
    _, err = proc.communicate(timeout=TIMEOUT)
    assert proc.returncode == 0, err
    return time.perf_counter() - t0


def moment(k: int, wall: float) -> tuple[str, float]:
    """Moment ``k``: ``(event, seconds after it)``, seeded."""
    rng = np.random.default_rng([SEED, k])
    event = EVENTS[int(rng.integers(len(EVENTS)))]
    if event == "start":
        return event, float(rng.uniform(0, wall))
    return event, float(rng.uniform(0, 0.4))


def _seen(out: Path, event: str) -> bool:
    if event == "start":
        return True
    if event == "computing":  # the manifest of the batch's start, no part recorded yet
        return (out / "manifest.json").is_file()
    if event == "first vtp":
        return (out / "vtp").is_dir() and any((out / "vtp").iterdir())
    records = out / ".records"
    return records.is_dir() and len(list(records.glob("[0-9]*.json"))) >= PARTS


def comparable(out: Path) -> dict[str, bytes]:
    """The folder's files by name, byte for byte, but the parts that differ run to run.

    ``summary.csv`` without its ``seconds_*`` columns (the other cells as written);
    ``manifest.json`` without each record's ``worker`` (PID, host, memory), the
    summaries' ``seconds_*`` and the warning of a stale lock taken over.
    """
    files: dict[str, bytes] = {}
    for path in sorted(out.rglob("*")):
        if not path.is_file():
            continue
        rel = str(path.relative_to(out))
        data = path.read_bytes()
        if rel == "summary.csv":
            table = pd.read_csv(io.BytesIO(data), dtype=str, keep_default_na=False)
            data = (
                table[[c for c in table.columns if not c.startswith("seconds_")]]
                .to_csv(index=False)
                .encode()
            )
        elif rel == "manifest.json":
            manifest = json.loads(data)
            # the resume of a batch killed outright says it took over its lock (only then)
            manifest["warnings"] = [w for w in manifest["warnings"] if STALE_LOCK not in w]
            for record in manifest["parts"]:
                record.pop("worker", None)
                for key in [k for k in record.get("summary", {}) if k.startswith("seconds_")]:
                    del record["summary"][key]
            data = json.dumps(manifest, sort_keys=True).encode()
        files[rel] = data
    return files


def folder_problem(out: Path) -> str:
    """What is inconsistent in an interrupted batch's folder ("" if nothing)."""
    import re

    leftovers = [
        str(p.relative_to(out))
        for p in out.rglob("*")
        if p.name.endswith(".tmp") or p.name.startswith(".prefix-") or p.name == ".dsph-post.lock"
    ]
    if leftovers:
        return f"left behind: {leftovers}"
    if (out / ".records").exists():
        return ".records/ left (the manifest should hold them)"
    manifest = out / "manifest.json"
    if not manifest.is_file():
        written = [p for p in out.rglob("*") if p.is_file()]
        return f"no manifest but {len(written)} file(s)" if written else ""
    parts = json.loads(manifest.read_text())["parts"]
    done = [p["part"] for p in parts if p["status"] == "done"]
    names = [f"vtp/{CASE}_{k:04d}.vtp" for k in done]
    pvd = out / f"{CASE}.pvd"
    # no .pvd: no part saved (the batch writes none then)
    listed = re.findall(r'file="([^"]*)"', pvd.read_text()) if pvd.is_file() else []
    vtps = (
        sorted(f"vtp/{p.name}" for p in (out / "vtp").iterdir()) if (out / "vtp").is_dir() else []
    )
    summary = out / "summary.csv"
    rows = list(pd.read_csv(summary)["part"]) if summary.is_file() else None
    if not (listed == vtps == names and rows == done):
        return f"manifest {done}, .pvd {listed}, vtp/ {vtps}, summary.csv {rows}"
    return ""


def trial(
    run: Path,
    work: Path,
    k: int,
    name: str,
    jobs: int,
    wall: float,
    ref: Path,
    at: tuple[str, float] | None = None,
    group: bool = False,
    extra: tuple[str, ...] = (),
) -> dict:
    """One interrupted batch and its resume; what happened (``problem`` "" when all held).

    ``at``: the moment (default :func:`moment`). ``name`` ``"SIGKILL"``: only the resume
    is checked (a batch killed outright leaves its records and lock for the next one).
    ``group``: the signal goes to the command's whole process group, its workers too (as
    Ctrl-C in a terminal, ``kill -TERM -PGID`` or a job scheduler's stop send it), not to
    the main process alone. ``extra``: more options of the command. ``saved`` in the
    result: the parts the interrupted batch's manifest holds as done.
    """
    out = work / f"moment_{k:04d}"
    shutil.rmtree(out, ignore_errors=True)
    event, delay = at or moment(k, wall)
    args = command(run, out, jobs, extra)
    proc = start(args, work, session=group)
    t0 = time.perf_counter()
    while not _seen(out, event) and proc.poll() is None:
        time.sleep(0.002)
    t1 = time.perf_counter()
    while proc.poll() is None and time.perf_counter() - t1 < delay:
        time.sleep(0.002)
    locked = (out / ".dsph-post.lock").exists()
    sent = proc.poll() is None
    if sent and group:
        os.killpg(proc.pid, getattr(signal, name))
    elif sent:
        proc.send_signal(getattr(signal, name))
    at = time.perf_counter() - t0
    said, err = proc.communicate(timeout=TIMEOUT)
    code = proc.returncode
    ended = "part(s) processed" in said  # the closing line (stdout): the batch was over
    result = {"k": k, "signal": name, "jobs": jobs, "event": event, "at": at, "code": code}
    result["said"] = [line for line in err.splitlines() if "interrupted" in line]
    manifest = out / "manifest.json"
    parts = json.loads(manifest.read_text())["parts"] if manifest.is_file() else []
    result["saved"] = sum(p["status"] == "done" for p in parts)
    problem = ""
    if name == "SIGKILL":
        result["outcome"] = "killed" if code == -signal.SIGKILL else f"exit {code}"
        if code != -signal.SIGKILL:
            problem = f"exit {code}: not killed in time: {err[-300:]}"
    elif not sent or code == 0:
        result["outcome"] = "finished first"
        if sent and locked:
            problem = f"exit 0 though the signal came while the batch held its lock: {err[-300:]}"
    elif code == CODES[name]:
        result["outcome"] = "interrupted"
        lines = [line for line in err.splitlines() if "interrupted" in line]
        if "Traceback" in err or len(lines) != 1:
            problem = f"exit {code} but said: {err[-500:]}"
    elif code == -getattr(signal, name):
        # the default action (exit 128 + n to a shell) before Python ran any of dsph-post,
        # or once the command was over (Python ending, its handlers put back)
        result["outcome"] = "killed by the signal " + ("as Python ended" if ended else "at start")
        if not ended and (err.strip() or said.strip()):
            problem = f"killed by {name} (exit {128 - code}) and said: {err[-500:]}"
    else:
        result["outcome"] = f"exit {code}"
        problem = f"exit {code}, expected {CODES[name]}: {err[-800:]}"
    if not problem and name != "SIGKILL":
        problem = folder_problem(out)
    if not problem:
        again = start(args, work)
        _, err = again.communicate(timeout=TIMEOUT)
        if again.returncode != 0:
            problem = f"the resume exited {again.returncode}: {err[-500:]}"
        else:
            mine, whole = comparable(out), comparable(ref)
            if mine.keys() != whole.keys():
                problem = f"the resumed folder's files differ: {sorted(mine.keys() ^ whole.keys())}"
            else:
                differ = [rel for rel in whole if mine[rel] != whole[rel]]
                if differ:
                    problem = f"the resumed folder differs from an uninterrupted run's in {differ}"
    result["problem"] = problem
    shutil.rmtree(out, ignore_errors=True)
    return result


def run_moments(root: Path, run2d: Path, moments: range, progress: bool = False) -> list[dict]:
    """Moment ``k`` of ``moments`` with configuration ``CONFIGS[k % 4]``; their results."""
    run = make_run(root / f"{CASE}_out", run2d)
    refs: dict[int, tuple[Path, float]] = {}
    results = []
    for k in moments:
        name, jobs = CONFIGS[k % len(CONFIGS)]
        if jobs not in refs:
            ref = root / f"whole_j{jobs}"
            refs[jobs] = (ref, uninterrupted(run, ref, jobs))
        ref, wall = refs[jobs]
        result = trial(run, root, k, name, jobs, wall, ref)
        results.append(result)
        if progress:
            print(
                f"moment {k}: {name} -j {jobs} {result['event']} +{result['at']:.2f} s: "
                f"{result['outcome']} {result['problem'][:400]}",
                file=sys.stderr,
                flush=True,
            )
    return results


@pytest.mark.slow
def test_a_signal_at_one_moment_of_each_kind_resumes_to_the_same_outputs(run2d, tmp_path):
    results = run_moments(tmp_path, run2d, range(len(CONFIGS)))
    assert [r["problem"] for r in results] == [""] * len(CONFIGS), results


@pytest.mark.slow
def test_a_signal_to_the_process_group_keeps_the_finished_parts(run2d, tmp_path):
    """Ctrl-C in a terminal, ``kill -TERM -PGID`` and a job scheduler's stop signal the
    batch's workers with it. After the first ``.vtp`` of a -j 2 batch, parts 0 and 1
    running: a SIGTERM to the group made the workers quit at once, and 0 of 3 parts were
    saved (exit 143, the folder consistent); the workers now leave the stop to the main
    process. Both running parts are kept: the signal raised again as the first was
    recorded had dropped the second (1 of 3 saved, SIGINT too)."""
    run = make_run(tmp_path / f"{CASE}_out", run2d)
    ref = tmp_path / "whole"
    wall = uninterrupted(run, ref, 2)
    for k, name in enumerate(["SIGINT", "SIGTERM"]):
        result = trial(run, tmp_path, k, name, 2, wall, ref, at=("first vtp", 0.0), group=True)
        assert result["outcome"] == "interrupted" and result["problem"] == "", result
        assert result["code"] == CODES[name]
        assert result["saved"] >= 2, result  # parts 0 and 1 ran
        assert (
            f"interrupted ({name}): {result['saved']} of {PARTS} parts saved" in (result["said"][0])
        )


@pytest.mark.slow
def test_a_sigterm_to_the_process_group_of_a_local_dask_cluster_keeps_the_finished_parts(
    run2d, tmp_path
):
    """The same with ``--scheduler local``: its worker processes died of the group's
    SIGTERM, and 0 of 3 parts were saved; they now leave the stop to the main process."""
    from importlib.util import find_spec

    if find_spec("distributed") is None:
        if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
            pytest.fail("dask.distributed is not installed (CI has it)")
        pytest.skip("dask.distributed is not installed")
    extra = ("--scheduler", "local")
    run = make_run(tmp_path / f"{CASE}_out", run2d)
    ref = tmp_path / "whole"
    wall = uninterrupted(run, ref, 2, extra)
    at = ("first vtp", 0.0)
    result = trial(run, tmp_path, 0, "SIGTERM", 2, wall, ref, at=at, group=True, extra=extra)
    assert result["outcome"] == "interrupted" and result["problem"] == "", result
    assert result["code"] == CODES["SIGTERM"]
    assert result["saved"] >= 2, result  # parts 0 and 1 ran


@pytest.mark.parametrize("name", ["SIGINT", "SIGTERM"])
def test_a_signal_during_the_final_writes_waits_for_them_in_any_thread(
    run2d, tmp_path, monkeypatch, name
):
    """Found by the moments below: a signal while the batch writes its summary went to
    another thread (the main thread's mask held it back, not the process's), its handler
    ran in the middle of ``summary.csv``, the ``.records/`` stayed and the CLI said
    "before any part was processed". Sent here to a helper thread that blocks nothing."""
    import threading

    from click.testing import CliRunner

    import dsph_post.batch.run as batch_run
    from dsph_post.cli import main

    run = make_run(tmp_path / f"{CASE}_out", run2d)
    out = tmp_path / "out"
    stop = threading.Event()
    helper = threading.Thread(target=stop.wait, daemon=True)
    helper.start()
    real = batch_run.write_series

    def write_series(*args, **kwargs):
        signal.pthread_kill(helper.ident, getattr(signal, name))
        time.sleep(0.2)  # the main thread's next bytecodes would run the handler
        return real(*args, **kwargs)

    monkeypatch.setattr(batch_run, "write_series", write_series)
    try:
        res = CliRunner().invoke(main, ["run", str(run), "-o", str(out), "--stages", STAGES])
    finally:
        stop.set()
    assert res.exit_code == CODES[name], res.output
    assert f"interrupted ({name}): {PARTS} of {PARTS} parts saved" in res.output
    assert "Traceback" not in res.output
    assert folder_problem(out) == ""
    assert len(pd.read_csv(out / "summary.csv")) == PARTS


@pytest.mark.slow
def test_a_first_part_killed_outright_resumes_to_the_same_outputs(run2d, tmp_path):
    """kill -9 while part 0 of a fresh serial batch computes: the resume is whole."""
    run = make_run(tmp_path / f"{CASE}_out", run2d)
    ref = tmp_path / "whole"
    wall = uninterrupted(run, ref, 1)
    result = trial(run, tmp_path, 0, "SIGKILL", 1, wall, ref, at=("computing", 0.0))
    assert result["outcome"] == "killed" and result["problem"] == "", result


@pytest.mark.slow
def test_a_second_signal_stops_the_running_parts_and_keeps_the_finished(run2d, tmp_path):
    """Ctrl-C twice (here SIGTERM, then SIGINT) on a -j 2 batch. The first signal lets the
    part running finish; the second broke off that wait and lost the part all the same,
    since the pool's shutdown still waited for it to end (8 s here). A user who signals
    again wants out: the running part is stopped at once, the finished parts are kept,
    the folder is consistent, the closing line says what the second signal did, and the
    same command resumes to an uninterrupted run's outputs."""
    run = make_run(tmp_path / f"{CASE}_out", run2d)
    ref = tmp_path / "whole"
    uninterrupted(run, ref, 2)
    out = tmp_path / "twice"
    args = command(run, out, 2)
    env = {**os.environ, "PYTHONPATH": str(ROOT), "DSPH_POST_TEST_PART_DELAY": "8"}
    proc = subprocess.Popen(args, stderr=subprocess.PIPE, text=True, env=env, cwd=tmp_path)
    while not _seen(out, "first vtp") and proc.poll() is None:  # parts 0, 1 done; 2 runs
        time.sleep(0.005)
    time.sleep(0.5)
    proc.send_signal(signal.SIGTERM)
    time.sleep(0.5)
    proc.send_signal(signal.SIGINT)
    second = time.perf_counter()
    _, err = proc.communicate(timeout=TIMEOUT)
    took = time.perf_counter() - second
    assert proc.returncode == CODES["SIGTERM"], err  # the signal that stopped the batch
    lines = [line for line in err.splitlines() if "interrupted" in line]
    assert len(lines) == 1 and "Traceback" not in err, err
    assert (
        f"interrupted (SIGTERM): 2 of {PARTS} parts saved; then SIGINT: the 1 part(s) "
        in (lines[0])
    )
    assert took < 5, f"{took:.1f} s after the second signal: the running part was waited for"
    assert folder_problem(out) == ""
    again = start(args, tmp_path)
    _, err = again.communicate(timeout=TIMEOUT)
    assert again.returncode == 0, err
    assert comparable(out) == comparable(ref)


@pytest.mark.parametrize("first, second", [("SIGINT", "SIGTERM"), ("SIGTERM", "SIGINT")])
def test_a_second_signal_keeps_the_part_being_written(run2d, tmp_path, monkeypatch, first, second):
    """A serial batch stopped while part 1 computes keeps part 0, which its writer thread
    is writing; a second signal during that wait broke it off and lost part 0 too. The
    writes take a moment: they are finished, and the closing line says the second signal
    was held."""
    import threading

    from click.testing import CliRunner

    import dsph_post.batch.executors as executors
    from dsph_post.cli import main

    run = make_run(tmp_path / f"{CASE}_out", run2d)
    out = tmp_path / "out"
    real_write, real_process = executors.write_beside, executors._part.process_part

    def write_beside(*args):
        time.sleep(1.5)  # part 0's writes, while part 1 computes
        return real_write(*args)

    def process_part(run_, entry, *args):
        if entry.number == 1:
            timer = threading.Timer(0.5, os.kill, (os.getpid(), getattr(signal, second)))
            timer.start()
            os.kill(os.getpid(), getattr(signal, first))
            time.sleep(5)
        return real_process(run_, entry, *args)

    monkeypatch.setattr(executors, "write_beside", write_beside)
    monkeypatch.setattr(executors._part, "process_part", process_part)
    res = CliRunner().invoke(main, ["run", str(run), "-o", str(out), "--stages", STAGES])
    assert res.exit_code == CODES[first], res.output
    assert f"interrupted ({first}): 1 of {PARTS} parts saved; then {second}: held until" in (
        res.output
    )
    assert "Traceback" not in res.output
    assert folder_problem(out) == ""
    assert list(pd.read_csv(out / "summary.csv")["part"]) == [0]


def test_the_moments_are_seeded_and_cover_every_event():
    drawn = [moment(k, 10.0) for k in range(40)]
    assert drawn == [moment(k, 10.0) for k in range(40)]
    assert {e for e, _ in drawn} == set(EVENTS)
    assert all(0 <= d <= 10.0 for _, d in drawn)


def report(moments: int = 48, first: int = 0) -> list[dict]:
    """Run the moments and print the table of docs/reliability.md."""
    import tempfile

    sys.path.insert(0, str(ROOT / "tests"))
    from conftest import data_dir

    run2d = data_dir() / "v5.0-CaseOpenFtMove_out"
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        results = run_moments(Path(tmp), run2d, range(first, first + moments), progress=True)
    took = time.perf_counter() - t0
    table = Counter((r["signal"], r["jobs"], r["event"], r["outcome"]) for r in results)
    print("| signal | --jobs | moment | outcome | trials |\n|---|---:|---|---|---:|")
    for (name, jobs, event, outcome), n in sorted(table.items()):
        print(f"| {name} | {jobs} | {event} | {outcome} | {n} |")
    bad = [r for r in results if r["problem"]]
    print(f"\n{len(results)} moments, {len(bad)} with a problem, {took:.0f} s")
    for r in bad:
        print(f"- moment {r['k']} ({r['signal']}, -j {r['jobs']}, {r['event']}): {r['problem']}")
    return results


if __name__ == "__main__":
    numbers = [int(a) for a in sys.argv[1:]]
    if any(r["problem"] for r in report(*numbers[:2])):
        sys.exit(1)
