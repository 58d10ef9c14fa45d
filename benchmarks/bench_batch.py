"""A whole batch at the paper's size: ``dsph-post run`` with one job against two (issue 12 item 4).

Writes scene 6 (sloshing, dp = 0.001, ~85,500 particles) as a bi4 run directory with 8
parts, then times :func:`dsph_post.batch.run_pipeline` over all of them (reading, every
stage, the .vtp / CSV / manifest / tracks outputs) with ``jobs = 1`` and ``jobs = 2``, in
the same process, alternating (1, 2, 1, 2, ...) so both see the same machine load;
``force`` so every part is recomputed. Printed per job count: the median wall time, the
part's median seconds in the stages (a worker slowed by the other shows here), the
start-up of each process (its first part's seconds minus the median part, mostly loading
the compiled kernels from numba's cache), the main process's tail after the last part
(series, summary, tracks: serial whatever the job count), the peak RSS of each process
that computed parts (``RunResult.peak_rss_mib``, from the workers' own ``ru_maxrss``) and
how many ``.vtp`` files were written a second time for their track arrays (by a pool task,
``batch.track_order.TrackOrder``; by the main process, ``tracks.rebuild_tracks``).
Then the ratio of the medians and the load average, and, with dask installed, one batch on
``--scheduler local`` (two worker processes).

``DSPH_BENCH_QUICK=1``: dp = 0.002; ``DSPH_BENCH_START=forkserver`` (or ``spawn``): the
workers' start method instead of the platform's default.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import dsph_post
from dsph_post.batch import run_pipeline
from dsph_post.batch.track_order import TrackOrder
from dsph_post.io import vtp
from dsph_post.settings import Settings
from dsph_post.synth.rundir import write_run
from dsph_post.synth.scenes import scene_sloshing

PARTS = 8
REPEATS = 3


def cpu_seconds() -> tuple[float, float]:
    """CPU seconds (user + system) of this process and of its ended children."""
    me = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime, kids.ru_utime + kids.ru_stime


def idle_estimate(run: dict, jobs: int) -> float:
    """The batch's wall time on ``jobs`` idle cores, from its CPU seconds.

    The main process's CPU time counted as serial (pessimistic: its manifest writes
    overlap the workers), the workers' shared evenly (8 equal parts over 1 or 2 workers).
    """
    return run["main_cpu"] + run["workers_cpu"] / jobs


def batch(run: Path, out: Path, jobs: int, scheduler: str = "") -> dict:
    """One batch; its wall time, per-part times, start-up, tail, peak RSS, .vtp rewrites."""
    settings = Settings()
    settings.run.jobs = jobs
    settings.run.scheduler = scheduler
    last = [0.0]
    # the .vtp files that got their track arrays in a second write: by a pool task once
    # the parts before them were done, or by rebuild_tracks in this process at the end
    later: list[int] = []
    rebuilt: list[Path] = []
    collected, read = TrackOrder.collected, vtp.read_vtp

    def counted(order: TrackOrder) -> list:
        jobs = collected(order)
        later.extend(n for n, _, _ in jobs)
        return jobs

    TrackOrder.collected = counted
    # (a .vtp is read back only to be rewritten; a forked worker's reads go to its own copy)
    vtp.read_vtp = lambda path: rebuilt.append(path) or read(path)
    os.sync()  # the last batch's files written back first, not during this one
    cpu = cpu_seconds()
    start = time.perf_counter()
    try:
        result = run_pipeline(
            run,
            out,
            settings,
            force=True,
            on_part=lambda o: last.__setitem__(0, time.perf_counter()),
        )
    finally:
        TrackOrder.collected, vtp.read_vtp = collected, read
    end = time.perf_counter()
    main_cpu, workers_cpu = (b - a for a, b in zip(cpu, cpu_seconds(), strict=True))
    assert result.counts()["done"] == PARTS, result.counts()
    rows = [o.row for o in result.outcomes]
    work = [sum(v for k, v in r.items() if k.startswith("seconds_")) for r in rows]
    part = statistics.median(work)
    # each process's first part (by part number: a worker takes them in order)
    manifest = json.loads((out / "manifest.json").read_text())
    first: dict[int, float] = {}
    for rec in sorted(manifest["parts"], key=lambda r: r["part"]):
        pid = rec["worker"]["pid"]
        if pid not in first:
            first[pid] = sum(v for k, v in rec["summary"].items() if k.startswith("seconds_"))
    return {
        "wall": end - start,
        "part": part,
        "startup": [t - part for t in first.values()],
        "tail": end - last[0],
        "rss": sorted(result.peak_rss_mib.values()),
        "main_cpu": main_cpu,
        "workers_cpu": workers_cpu,
        "n": rows[0]["n_particles"],
        "later": len(later),
        "rebuilt": len(rebuilt),
    }


def report(jobs: int, runs: list[dict]) -> float:
    wall = statistics.median(r["wall"] for r in runs)
    part = statistics.median(r["part"] for r in runs)
    tail = statistics.median(r["tail"] for r in runs)
    startup = statistics.median(t for r in runs for t in r["startup"])
    cpu = statistics.median(r["main_cpu"] + r["workers_cpu"] for r in runs)
    main_cpu = statistics.median(r["main_cpu"] for r in runs)
    rss = ", ".join(f"{m:.0f}" for m in runs[-1]["rss"])
    later = "/".join(str(r["later"]) for r in runs)
    rebuilt = "/".join(str(r["rebuilt"]) for r in runs)
    walls = ", ".join(f"{r['wall']:.1f}" for r in runs)
    print(
        f"jobs={jobs}: {PARTS} parts of {runs[0]['n']} particles, wall median {wall:.2f} s "
        f"(of {walls}); a part {part:.2f} s in the "
        f"stages; start-up per process {startup:.2f} s; main-process tail {tail:.2f} s; "
        f"peak RSS per process {rss} MiB; CPU {cpu:.2f} s (main process {main_cpu:.2f} s); "
        f".vtp given its track arrays by a pool task {later}, rewritten by the main "
        f"process {rebuilt} (of {PARTS})"
    )
    return wall


def main() -> None:
    dp = 0.002 if os.environ.get("DSPH_BENCH_QUICK") else 0.001
    method = os.environ.get("DSPH_BENCH_START")
    if method:
        multiprocessing.set_start_method(method, force=True)
    print(f"start method {multiprocessing.get_start_method()}; load average {os.getloadavg()}")
    with tempfile.TemporaryDirectory() as tmp:
        run = write_run(
            scene_sloshing(dp=dp, parts=PARTS, seed=0), Path(tmp) / "Case_out", formats=("bi4",)
        )
        batch(run, Path(tmp) / "warm", 1)  # numba's cache loaded, files in the page cache
        runs: dict[int, list[dict]] = {1: [], 2: []}
        for _ in range(REPEATS):
            for jobs in (1, 2):
                runs[jobs].append(batch(run, Path(tmp) / f"out{jobs}", jobs))
        medians = {jobs: report(jobs, r) for jobs, r in runs.items()}
        load = os.getloadavg()
        print(
            f"ratio jobs=1 / jobs=2: {medians[1] / medians[2]:.2f}x on {os.cpu_count()} cores "
            f"(load average {load[0]:.2f}, {load[1]:.2f}, {load[2]:.2f} at the end)"
        )
        idle = {j: statistics.median(idle_estimate(r, j) for r in runs[j]) for j in runs}
        if multiprocessing.get_start_method() == "forkserver":  # workers: the server's children
            print("on idle cores: not estimated (the workers are not this process's children)")
        else:
            print(
                f"on idle cores, from the CPU seconds: jobs=1 {idle[1]:.2f} s, jobs=2 "
                f"{idle[2]:.2f} s, ratio {idle[1] / idle[2]:.2f}x (main process serial, "
                "workers' CPU shared by 2)"
            )
        # the command itself, a fresh process each: imports and kernel loading included
        cli = {}
        root = str(Path(dsph_post.__file__).resolve().parents[1])
        env = {
            **os.environ,
            "PYTHONPATH": os.pathsep.join([root, os.environ.get("PYTHONPATH", "")]),
        }
        for jobs in (1, 2):
            start = time.perf_counter()
            subprocess.run(
                [
                    sys.executable,
                    "-c",
                    "from dsph_post.cli import main; main()",
                    "run",
                    str(run),
                    "-o",
                    str(Path(tmp) / f"cli{jobs}"),
                    "-j",
                    str(jobs),
                ],
                check=True,
                capture_output=True,
                env=env,
            )
            cli[jobs] = time.perf_counter() - start
        print(
            f"dsph-post run -j 1 / -j 2 (one each, fresh processes): {cli[1]:.2f} s / "
            f"{cli[2]:.2f} s = {cli[1] / cli[2]:.2f}x (load average {os.getloadavg()[0]:.2f})"
        )
        try:
            import distributed  # noqa: F401
        except ImportError:
            print("dask.distributed not installed: --scheduler local not measured")
            return
        local = batch(run, Path(tmp) / "dask", 2, scheduler="local")
        print(
            f"--scheduler local (2 workers, one batch, cluster start included): wall "
            f"{local['wall']:.2f} s, ratio to jobs=1 {medians[1] / local['wall']:.2f}x; a part "
            f"{local['part']:.2f} s; CPU {local['main_cpu'] + local['workers_cpu']:.2f} s, on idle "
            f"cores {idle_estimate(local, 2):.2f} s; peak RSS per worker "
            f"{', '.join(f'{m:.0f}' for m in local['rss'])} MiB"
        )


if __name__ == "__main__":
    main()
