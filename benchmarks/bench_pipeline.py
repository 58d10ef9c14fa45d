"""Scene 6 at the paper's size (~83,000 fluid): the stages, and ``dsph-post run`` around them.

``python -m benchmarks.bench_pipeline overhead`` runs only comparison 3.

Three comparisons, each measured in the same run on the same points:

1. The three stages together against a bare ``scipy.spatial.cKDTree`` neighbour query of the
   same points: ``query_ball_point`` of every fluid particle within 2h (unsorted lists, the
   obvious "find my neighbours" call) and ``query_pairs`` (the cheapest pair enumeration).
2. The fast detector against the reference backend (a per-particle loop with one
   ``pywt.dwt`` per sequence) on the same sequences, with the error between them: the
   number of particles whose flags, breaks or thresholds differ (expected 0).

3. The whole ``dsph-post run`` (``run_pipeline``, all stages, 3 parts of a bi4 run directory
   written by :func:`dsph_post.synth.rundir.write_run`, each run into a fresh folder) per
   part against reading the part (``RunDir.load``) and ``run_stages`` alone (aim: reading
   and writing add at most 50%), then one profiled run: the share of each output step
   (``.vtp``, sidecars, per-part tables, tracks, series and summary, manifest, hashes;
   a part's files are written on a second thread while the next part computes, so their
   time overlaps the stages').

Medians over repetitions; the machine is a noisy shared 2-core box, so ratios matter.
Set ``DSPH_BENCH_QUICK=1`` for a smaller scene (dp = 0.002).
"""

from __future__ import annotations

import cProfile
import os
import pstats
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from dsph_post.batch import part as batch_part
from dsph_post.batch import run_pipeline
from dsph_post.io.discover import discover
from dsph_post.settings import Settings
from dsph_post.stages import PartContext, plan, run_stages
from dsph_post.synth.rundir import write_run
from dsph_post.synth.scenes import scene_sloshing
from dsph_post.timeline import RunTimeline
from dsph_post.wavelets.fdr import detect, detect_reference

from .timing import median_time


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    if "overhead" not in argv:
        stages_against_bare()
    pipeline_overhead()


def stages_against_bare() -> None:
    """Comparisons 1 and 2 of the module docstring."""
    dp = 0.002 if os.environ.get("DSPH_BENCH_QUICK") else 0.001
    scene = scene_sloshing(dp=dp, parts=1, seed=0)
    frame, const = scene.frames[0], scene.constants
    settings = Settings()
    fluid = np.flatnonzero(frame.fluid)
    xz = np.ascontiguousarray(frame.pos[:, [0, 2]])
    support = 2.0 * const.h
    print(
        f"scene 6 (sloshing) dp={dp}: {frame.n} particles, {fluid.size} fluid, "
        f"h={const.h:.6g} m, periodic={bool(const.periodic)}"
    )

    def bare_ball() -> list:
        return cKDTree(xz).query_ball_point(xz[fluid], support)

    def bare_pairs() -> np.ndarray:
        return cKDTree(xz).query_pairs(support, output_type="ndarray")

    stages = plan(["discontinuities"])

    def three_stages() -> PartContext:
        ctx = PartContext(frame=frame, constants=const, settings=settings)
        return run_stages(ctx, stages)

    t_ball, lists = median_time(bare_ball)
    t_pairs, _ = median_time(bare_pairs)
    t_all, ctx = median_time(three_stages)
    n_neigh = int(sum(len(x) for x in lists)) - fluid.size  # query_ball_point includes i
    assert n_neigh == ctx.results["neighbours"].indices.size, "same neighbourhoods"
    per_stage = {name: ctx.seconds[name] for name in ctx.seconds}
    print(f"bare cKDTree.query_ball_point (fluid, 2h)  median {t_ball:7.3f} s")
    print(f"bare cKDTree.query_pairs (all, 2h)         median {t_pairs:7.3f} s")
    print(
        f"neighbours+sequences+discontinuities      median {t_all:7.3f} s  ("
        + ", ".join(f"{k} {v:.3f}" for k, v in per_stage.items())
        + " s, last run)"
    )
    print(f"ratio three stages / query_ball_point: {t_all / t_ball:.2f}x (aim <= 2)")
    print(f"ratio three stages / query_pairs:      {t_all / t_pairs:.2f}x")

    values = ctx.results["sequences"]
    offsets = ctx.results["neighbours"].offsets
    t_fast, fast = median_time(lambda: detect(values, offsets))
    start = time.perf_counter()
    ref = detect_reference(values, offsets)
    t_ref = time.perf_counter() - start
    mismatch = np.zeros(fast.n, bool)
    for name in ("disc_count", "disc_first", "disc_status", "seq_len"):
        mismatch |= getattr(fast, name) != getattr(ref, name)
    thr_f, thr_r = fast.disc_threshold, ref.disc_threshold
    mismatch |= ~((thr_f == thr_r) | (np.isnan(thr_f) & np.isnan(thr_r)))
    breaks_equal = np.array_equal(fast.breaks, ref.breaks) and np.array_equal(
        fast.break_offsets, ref.break_offsets
    )
    print(f"detector fast      median {t_fast:7.3f} s  ({fast.n} sequences)")
    print(f"detector reference once   {t_ref:7.3f} s")
    print(
        f"ratio reference / fast: {t_ref / t_fast:.0f}x (aim >= 30); particles differing: "
        f"{int(mismatch.sum())}, breaks identical: {breaks_equal}; "
        f"flagged {100 * fast.fraction_flagged():.1f}%"
    )


#: Where the time of ``run_pipeline`` outside the stages goes: label -> profiled functions
#: (``file:function``) whose cumulative times are summed.
OUTPUT_STEPS = {
    "read (part + next part's positions)": ("discover.py:load", "timeline.py:positions"),
    "part outputs (_write_part_outputs)": ("part.py:_write_part_outputs",),
    "  of which the .vtp (write_vtp)": ("part.py:_write_part_outputs/vtp.py:write_vtp",),
    "  of which the track sidecar": ("tracks.py:write_sidecar",),
    "tracks (tracks.csv + .vtp arrays)": ("tracks.py:rebuild_tracks",),
    "series + summary.csv": ("folder.py:write_series",),
    "manifest saves and part records": ("records.py:save_manifest", "records.py:write"),
    "input hashes": ("part.py:file_digest",),
    "discover the run": ("discover.py:discover",),
}


def _cumulative(stats: pstats.Stats, key: str) -> float:
    """Cumulative seconds of ``file:function``; ``caller/callee`` counts the calls from it."""
    if "/" in key:
        caller, callee = key.split("/")
        cf, cn = caller.split(":")
        fname, func = callee.split(":")
        return sum(
            sub[3]
            for (f, _, name), v in stats.stats.items()
            if f.endswith(fname) and name == func
            for (pf, _, pn), sub in v[4].items()
            if pf.endswith(cf) and pn == cn
        )
    fname, func = key.split(":")
    return sum(
        v[3] for (f, _, name), v in stats.stats.items() if f.endswith(fname) and name == func
    )


def pipeline_overhead(repeats: int = 5) -> None:
    """Comparison 3: the whole batch per part against read + run_stages alone."""
    dp = 0.002 if os.environ.get("DSPH_BENCH_QUICK") else 0.001
    print(f"load average {os.getloadavg()}")
    scene = scene_sloshing(dp=dp, parts=3, seed=0)
    n_parts = len(scene.frames)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        run = write_run(scene, root / "run", formats=("bi4",))
        run_pipeline(run, root / "warm", parts="0")  # imports, compiled kernels loaded
        print(
            f"scene 6 (sloshing) dp={dp}: bi4 run of {n_parts} parts, "
            f"{scene.frames[0].n} particles each, all stages"
        )
        rundir = discover(run)
        stages, settings = plan(None), Settings()

        def alone() -> tuple[float, float]:
            os.sync()  # as before each whole batch: the last batch's write-back not in this
            read = work = 0.0
            for entry in rundir.select(None):
                start = time.perf_counter()
                frame = rundir.load(entry)
                read += time.perf_counter() - start
                ctx = PartContext(frame, rundir.constants, settings, RunTimeline(rundir, entry))
                start = time.perf_counter()
                run_stages(ctx, stages)
                work += time.perf_counter() - start
            return read, work

        def whole(k: int) -> float:
            # the last batch's files to disk first: their write-back, due any time, would
            # otherwise stall this batch's writes (28-60 % between runs without this)
            os.sync()
            start = time.perf_counter()
            result = run_pipeline(run, root / f"out{k}")
            assert result.counts()["done"] == n_parts
            return time.perf_counter() - start

        t_read, t_stages, t_whole = [], [], []
        for k in range(repeats):  # interleaved, so a change of load hits both
            read, work = alone()
            t_read.append(read)
            t_stages.append(work)
            t_whole.append(whole(k))
        read, work, full = (statistics.median(t) / n_parts for t in (t_read, t_stages, t_whole))
        print(f"read alone (RunDir.load)      median {read:7.3f} s a part")
        print(f"run_stages alone              median {work:7.3f} s a part")
        print(f"dsph-post run (run_pipeline)  median {full:7.3f} s a part")
        print(
            f"overhead of the batch over the stages: {100 * (full / work - 1):.0f}% "
            f"(aim <= 50%); of which reading {100 * read / work:.0f}%"
        )

        # each part's files are written on a second thread (executors.run_serial), which
        # a profiler enabled in this thread does not see: it gets its own
        prof, writer = cProfile.Profile(), cProfile.Profile()
        write_part = batch_part.write_part

        def profiled(*args):
            writer.enable()
            try:
                return write_part(*args)
            finally:
                writer.disable()

        batch_part.write_part = profiled
        prof.enable()
        try:
            whole(repeats)
        finally:
            prof.disable()
            batch_part.write_part = write_part
        stats = pstats.Stats(prof)
        total = _cumulative(stats, "run.py:run_pipeline")
        in_stages = _cumulative(stats, "__init__.py:run_stages")
        stats.add(writer)
        print(f"one profiled run: {total:.2f} s, stages {in_stages:.2f} s (profiling inflates)")
        print("  (part outputs: on the writer thread, beside the next part's stages)")
        for label, keys in OUTPUT_STEPS.items():
            t = sum(_cumulative(stats, key) for key in keys)
            print(f"  {label:38s} {t:6.2f} s  {100 * t / in_stages:5.1f}% of the stages")
    print(f"load average {os.getloadavg()}")


if __name__ == "__main__":
    main()
