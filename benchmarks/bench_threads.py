"""Threads: the compiled kernels alone, then in a serial batch beside its writer thread.

1. Kernels alone: the neighbour search (``find_neighbours``, backend ``numba``) and the
   detector's compiled kernel (``detect_compiled`` over the lists) on part 0 of the
   sloshing scene at dp 0.004, 0.002, 0.001 and 0.0005 (5.9k to 340k particles), with
   numba's threads and with one (the kernels' serial paths), median of ``REPEATS``
   after :data:`WARM_UP` untimed calls; the ratio one / threads.
2. In a batch: a serial ``run_pipeline`` over the parts of a bi4 run of small parts (40
   parts at dp 0.004), of scene 6 (8 parts at dp 0.001) and, with the real data
   (``$DSPH_DATA`` or ``../shared/dualsphysics``), of the v5.4 sloshing tank's 101
   PartVTK parts, three ways, taking turns, median of 3 batches each: as shipped (the
   kernels serial while the writer thread writes the part before:
   ``_compiled.WRITER_BUSY``), with the threads used whatever the writer does (the rule
   before it), and on one thread throughout. ``os.sync()`` before each batch.

The kernels' first calls in a process are slower and vary (their large arrays are
fresh pages from the system, faulted in by both threads at once), so each is timed
after :data:`WARM_UP` untimed calls. ``DSPH_BENCH_QUICK=1``: the kernels up to
dp 0.001, the batches of 12 and 4 parts, no tank. Writes
``out/bench/threads.csv``.
"""

from __future__ import annotations

import csv
import functools
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks.bench_coherent import _data_dir
from benchmarks.timing import REPEATS, median_time
from dsph_post.batch import executors, run_pipeline
from dsph_post.batch import part as batch_part
from dsph_post.settings import Settings
from dsph_post.sph import _compiled
from dsph_post.sph.neighbours import find_neighbours
from dsph_post.synth.rundir import write_run
from dsph_post.synth.scenes import scene_sloshing
from dsph_post.wavelets.fdr import detect_compiled

#: Untimed calls before a kernel's timed ones: its first calls in a process fault in
#: fresh pages for their arrays until the allocator keeps freed memory (about 15 calls
#: of the 85k search), and a batch's parts are past that.
WARM_UP = 15


def _steady(fn) -> float:
    """Median seconds of ``REPEATS`` calls of ``fn`` after :data:`WARM_UP` untimed ones."""
    for _ in range(WARM_UP - 1):
        fn()
    seconds, _ = median_time(fn)
    return seconds


def kernels(quick: bool, numba, rows: list[dict]) -> None:
    threads = numba.config.NUMBA_NUM_THREADS
    for dp in (0.004, 0.002, 0.001) if quick else (0.004, 0.002, 0.001, 0.0005):
        scene = scene_sloshing(dp=dp, parts=1, seed=0)
        frame, h = scene.frames[0], scene.constants.h
        lists = find_neighbours(frame.pos, 2 * h, dim=2)
        values = np.random.default_rng(0).normal(size=lists.indices.size)
        pos, offsets, support = frame.pos, lists.offsets, 2 * h
        got = {}
        for n in (threads, 1):
            numba.set_num_threads(n)
            got[("search", n)] = _steady(functools.partial(find_neighbours, pos, support, dim=2))
            got[("detector", n)] = _steady(
                functools.partial(detect_compiled, values, offsets, parallel=n > 1)
            )
        numba.set_num_threads(threads)
        for what in ("search", "detector"):
            many, one = got[(what, threads)], got[(what, 1)]
            print(
                f"{what:8s} {frame.n:7d} particles: {threads} threads {many * 1e3:7.2f} ms, "
                f"one {one * 1e3:7.2f} ms, one / threads {one / many:.2f}"
            )
            rows.append(
                dict(
                    part="kernel",
                    what=what,
                    particles=frame.n,
                    variant=f"{threads} threads",
                    seconds=many,
                    ratio=one / many,
                )
            )


def _always(*args):
    """write_part on the writer thread without WRITER_BUSY (the rule before it)."""
    return batch_part.write_part(*args)


def batches(quick: bool, numba, rows: list[dict], tmp: Path) -> None:
    threads = numba.config.NUMBA_NUM_THREADS
    shipped = executors.write_beside
    runs = []
    for dp, parts in ((0.004, 12 if quick else 40), (0.001, 4 if quick else 8)):
        scene = scene_sloshing(dp=dp, parts=parts, seed=0)
        run = write_run(scene, tmp / f"run{dp}", formats=("bi4",))
        runs.append((f"{parts} synthetic parts of {scene.frames[0].n} particles", run, Settings()))
    data = _data_dir()
    tank = None if data is None else data / "v5.4-CaseSloshingMotion_dp0.004_out"
    if tank is not None and tank.is_dir() and not quick:
        settings = Settings()
        settings.input.source = "partvtk"
        runs.append(("the v5.4 tank's 101 PartVTK parts (4,928 fluid)", tank, settings))
    else:
        print("(the v5.4 tank's batch left out: quick, or no $DSPH_DATA)")
    variants = {
        "writer-aware (shipped)": (shipped, threads),
        "threads always": (_always, threads),
        "one thread": (shipped, 1),
    }
    for label, run, settings in runs:
        times: dict[str, list[float]] = {v: [] for v in variants}
        run_pipeline(run, tmp / "warm", settings, force=True)  # kernels loaded
        for repeat in range(3):
            order = list(variants)
            order = order[repeat % len(order) :] + order[: repeat % len(order)]
            for name in order:
                write, n = variants[name]
                executors.write_beside = write
                numba.set_num_threads(n)
                try:
                    os.sync()
                    start = time.perf_counter()
                    run_pipeline(run, tmp / "out", settings, force=True)
                    times[name].append(time.perf_counter() - start)
                finally:
                    executors.write_beside = shipped
                    numba.set_num_threads(threads)
        base = statistics.median(times["writer-aware (shipped)"])
        for name, ts in times.items():
            med = statistics.median(ts)
            print(
                f"serial batch, {label}, {name}: median {med:.2f} s "
                f"(of {', '.join(f'{t:.2f}' for t in ts)}), / shipped {med / base:.2f}"
            )
            rows.append(
                dict(
                    part="batch",
                    what=label,
                    particles="",
                    variant=name,
                    seconds=med,
                    ratio=med / base,
                )
            )


def main() -> None:
    import numba

    quick = os.environ.get("DSPH_BENCH_QUICK") == "1"
    print(
        f"load average {os.getloadavg()}; numba threads {numba.config.NUMBA_NUM_THREADS}; "
        f"repeats {REPEATS}"
    )
    _compiled.forksafe_layer()
    rows: list[dict] = []
    kernels(quick, numba, rows)
    with tempfile.TemporaryDirectory() as tmp:
        batches(quick, numba, rows, Path(tmp))
    out = Path("out/bench")
    out.mkdir(parents=True, exist_ok=True)
    with (out / "threads.csv").open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    print(f"load average {os.getloadavg()} at the end; wrote {out / 'threads.csv'}")


if __name__ == "__main__":
    main()
