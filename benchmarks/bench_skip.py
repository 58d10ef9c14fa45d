"""What skipping saves (issue 12 item 6), each measured in one run on scene 6.

Scene 6 (sloshing, dp = 0.001, ~85,500 particles a part, 2 parts) as a bi4 run directory
(:func:`dsph_post.synth.rundir.write_run`), then, medians of repeated runs:

1. ``dsph-post run --stages discontinuities`` (``run_pipeline(requests=...)``) against all
   stages, into fresh output folders: the flags alone never build the kernel sums, the
   vorticity, the coherent split or the accelerations.
2. A re-run of the finished all-stages folder against its first run: every part is
   ``skipped`` (inputs hashed, no part parsed, no part output rewritten; the run-level
   files, tracks.csv, summary.csv, the .pvd and the manifest, are written again).
3. The neighbours, sequences and flags of one part as the 2D run it is, against the same
   part declared 3D (``data2d = False``; y is constant, so the lists and the flags are
   identical, which is checked): what the third coordinate costs. The calls take turns
   (medians of 5), as do the runs of 1.

Set ``DSPH_BENCH_QUICK=1`` for a smaller scene (dp = 0.002).
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from dsph_post.batch import run_pipeline
from dsph_post.settings import Settings
from dsph_post.stages import PartContext, plan, run_stages
from dsph_post.synth.rundir import write_run
from dsph_post.synth.scenes import scene_sloshing

#: Repeats of each pipeline run (each into a fresh folder).
RUNS = 3


def _interleaved(calls: dict, repeats: int) -> dict:
    """Median seconds of each named call, the calls taking turns (a change of load hits
    all), after one untimed warm-up round; and each call's last result."""
    times: dict = {name: [] for name in calls}
    last = {name: fn(-1) for name, fn in calls.items()}
    for k in range(repeats):
        for name, fn in calls.items():
            start = time.perf_counter()
            last[name] = fn(k)
            times[name].append(time.perf_counter() - start)
    return {name: (statistics.median(t), last[name]) for name, t in times.items()}


def main() -> None:
    dp = 0.002 if os.environ.get("DSPH_BENCH_QUICK") else 0.001
    print(f"load average {os.getloadavg()}")
    scene = scene_sloshing(dp=dp, parts=2, seed=0)
    frame, const = scene.frames[0], scene.constants
    n_parts = len(scene.frames)
    print(f"scene 6 (sloshing) dp={dp}: {n_parts} parts of {frame.n} particles")
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        run = write_run(scene, root / "run", formats=("bi4",))
        run_pipeline(run, root / "warm", parts="0")  # imports, compiled kernels loaded

        def batch(requests, tag):
            def go(k):
                out = root / f"{tag}{k}"
                shutil.rmtree(out, ignore_errors=True)
                result = run_pipeline(run, out, requests=requests)
                assert result.counts()["done"] == n_parts
                return out

            return go

        got = _interleaved(
            {"flags": batch(["discontinuities"], "flags"), "all": batch(None, "all")}, RUNS
        )
        (t_flags, _), (t_all, done) = got["flags"], got["all"]
        print(f"1. flags only (--stages discontinuities) {t_flags / n_parts:7.3f} s a part")
        print(f"   all stages                            {t_all / n_parts:7.3f} s a part")
        print(f"   ratio all / flags only: {t_all / t_flags:.2f}x")

        def rerun(k):
            result = run_pipeline(run, done)
            assert result.counts()["skipped"] == n_parts
            return result

        t_again, _ = _interleaved({"rerun": rerun}, RUNS)["rerun"]
        print(f"2. first run (all stages) {t_all:7.3f} s; re-run of the finished folder")
        print(f"   {t_again:7.3f} s ({n_parts} parts skipped, no part parsed or rewritten)")
        print(f"   ratio first run / re-run: {t_all / t_again:.0f}x")

        as_3d = dataclasses.replace(const, data2d=False)
        stages = plan(["discontinuities"])

        def flags(constants):
            return lambda k: run_stages(PartContext(frame, constants, Settings()), stages)

        got = _interleaved({"2d": flags(const), "3d": flags(as_3d)}, 5)
        (t_2d, ctx_2d), (t_3d, ctx_3d) = got["2d"], got["3d"]
        same = all(
            np.array_equal(ctx_2d.arrays[k], ctx_3d.arrays[k], equal_nan=True)
            for k in ("seq_len", "disc_count", "disc_first", "disc_sigma", "disc_status")
        )
        n2, n3 = ctx_2d.seconds["neighbours"], ctx_3d.seconds["neighbours"]
        print(f"3. one part's flags as 2D {t_2d:7.3f} s (neighbours {n2:.3f} s, last run)")
        print(f"   the same part as 3D    {t_3d:7.3f} s (neighbours {n3:.3f} s, last run)")
        print(f"   ratio 3D / 2D: {t_3d / t_2d:.2f}x; lists and flags identical: {same}")
    print(f"load average {os.getloadavg()}")


if __name__ == "__main__":
    main()
