"""Neighbours + sequences + discontinuities on scene 6 at the paper's size (~83,000 fluid).

Two comparisons, each measured in the same run on the same points:

1. The three stages together against a bare ``scipy.spatial.cKDTree`` neighbour query of the
   same points: ``query_ball_point`` of every fluid particle within 2h (unsorted lists, the
   obvious "find my neighbours" call) and ``query_pairs`` (the cheapest pair enumeration).
2. The fast detector against the reference backend (a per-particle loop with one
   ``pywt.dwt`` per sequence) on the same sequences, with the error between them: the
   number of particles whose flags, breaks or thresholds differ (expected 0).

Medians over repetitions; the machine is a noisy shared 2-core box, so ratios matter.
Set ``DSPH_BENCH_QUICK=1`` for a smaller scene (dp = 0.002).
"""

from __future__ import annotations

import os
import time

import numpy as np
from scipy.spatial import cKDTree

from dsph_post.settings import Settings
from dsph_post.stages import PartContext, plan, run_stages
from dsph_post.synth.scenes import scene_sloshing
from dsph_post.wavelets.fdr import detect, detect_reference

from .timing import median_time


def main() -> None:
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


if __name__ == "__main__":
    main()
