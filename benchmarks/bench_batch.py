"""A whole batch at the paper's size: ``dsph-post run`` with one job against two.

Writes scene 6 (sloshing, dp = 0.001, ~85,500 particles) as a bi4 run directory with 6
parts, then times :func:`dsph_post.pipeline.run_pipeline` over all of them (reading,
the three stages, the .vtp / CSV / manifest outputs) with ``jobs = 1`` and ``jobs = 2`` in
the same run; medians over repetitions, ``--force`` so every part is recomputed.
"""

from __future__ import annotations

import os
import statistics
import tempfile
import time
from pathlib import Path

from dsph_post.pipeline import run_pipeline
from dsph_post.settings import Settings
from dsph_post.synth.rundir import write_run
from dsph_post.synth.scenes import scene_sloshing

PARTS = 6
REPEATS = 3


def main() -> None:
    dp = 0.002 if os.environ.get("DSPH_BENCH_QUICK") else 0.001
    with tempfile.TemporaryDirectory() as tmp:
        run = write_run(
            scene_sloshing(dp=dp, parts=PARTS, seed=0), Path(tmp) / "Case_out", formats=("bi4",)
        )
        medians = {}
        for jobs in (1, 2):
            settings = Settings()
            settings.run.jobs = jobs
            times = []
            for _ in range(REPEATS):
                start = time.perf_counter()
                result = run_pipeline(run, Path(tmp) / f"out{jobs}", settings, force=True)
                times.append(time.perf_counter() - start)
                assert result.counts()["done"] == PARTS
            medians[jobs] = statistics.median(times)
            n = result.outcomes[0].row["n_particles"]
            print(
                f"jobs={jobs}: {PARTS} parts of {n} particles, median {medians[jobs]:.2f} s "
                f"({medians[jobs] / PARTS:.2f} s a part)"
            )
    print(f"ratio jobs=1 / jobs=2: {medians[1] / medians[2]:.2f}x on {os.cpu_count()} cores")


if __name__ == "__main__":
    main()
