"""The ``coherent`` computation on scene 6 at the paper's size (~83,000 fluid particles).

Measured in the same run on the same points:

1. The whole scattered computation (kd tree, forward lifting transform, iterative
   threshold, inverse transform of the kept coefficients: :func:`coherent_vorticity`)
   against a bare ``scipy.spatial.cKDTree.query_ball_point`` of every fluid particle
   within 2h (the same reference as ``bench_pipeline``). Aim: at most 1x the query.
2. Its parts, and the grid transform (the paper's) for comparison.
3. The fast backends against the references (recursive tree and transform; the threshold
   with a loop over coefficients), with the largest difference between them.

The vorticity is the scene's exact vortex vorticity plus white noise of 0.5 1/s, so the
threshold has noise to find. Medians over repetitions; the machine is a noisy shared
2-core box, so ratios matter. ``DSPH_BENCH_QUICK=1``: a smaller scene (dp = 0.002).
"""

from __future__ import annotations

import os
import statistics
import sys
import time

import numpy as np
from scipy.spatial import cKDTree

from dsph_post.synth.scenes import scene_sloshing
from dsph_post.wavelets.lifting import (
    build_tree,
    build_tree_reference,
    forward,
    forward_reference,
    inverse,
    per_particle,
)
from dsph_post.wavelets.threshold import (
    coherent_vorticity,
    iterative_threshold,
    iterative_threshold_reference,
)

REPEATS = 5
NOISE = 0.5


def _median_time(fn, repeats: int = REPEATS) -> tuple[float, object]:
    out = fn()  # warm-up
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times), out


def main() -> None:
    dp = 0.002 if os.environ.get("DSPH_BENCH_QUICK") else 0.001
    scene = scene_sloshing(dp=dp, parts=1, seed=0)
    frame, const = scene.frames[0], scene.constants
    fluid = np.flatnonzero(frame.fluid)
    xz_all = np.ascontiguousarray(frame.pos[:, [0, 2]])
    xz = xz_all[fluid]
    vol = frame.mass[fluid] / frame.rho[fluid]
    rng = np.random.default_rng(0)
    vort = scene.truth[0]["vorticity"][fluid].astype(np.float64)
    vort = vort + rng.normal(0.0, NOISE, fluid.size)
    support = 2.0 * const.h
    print(f"scene 6 (sloshing) dp={dp}: {frame.n} particles, {fluid.size} fluid, h={const.h:.6g} m")

    t_ball, _ = _median_time(lambda: cKDTree(xz_all).query_ball_point(xz, support))
    t_all, res = _median_time(lambda: coherent_vorticity(xz, vol, vort, 2))
    w = vol / vol.mean()
    t_tree, tree = _median_time(lambda: build_tree(xz, w))
    t_fwd, (s, d) = _median_time(lambda: forward(tree, vort))
    t_thr, thr = _median_time(lambda: iterative_threshold(d))
    kept = np.where(thr.coherent, d, 0.0)
    t_inv, _ = _median_time(lambda: inverse(tree, s, kept))
    t_grid, gres = _median_time(
        lambda: coherent_vorticity(xz, vol, vort, 2, transform="grid", dp=dp), repeats=3
    )
    print(f"bare cKDTree.query_ball_point (fluid, 2h)  median {t_ball:7.3f} s")
    print(
        f"coherent_vorticity, scattered             median {t_all:7.3f} s  (tree {t_tree:.3f}, "
        f"forward {t_fwd:.3f}, threshold {t_thr:.3f}, inverse {t_inv:.3f} s)"
    )
    print(f"ratio scattered coherent / query_ball_point: {t_all / t_ball:.2f}x (aim <= 1)")
    print(
        f"  {res.iterations} iterations, converged {res.converged}, high cut "
        f"{res.high_cut:.3g}, low cut {res.low_cut:.3g}, {res.n_coherent} coherent particles "
        f"({100 * res.n_coherent / fluid.size:.2f}%), noise sigma {res.noise_sigma:.3f} "
        f"(added {NOISE})"
    )
    print(
        f"coherent_vorticity, grid                  median {t_grid:7.3f} s  "
        f"({t_grid / t_ball:.2f}x the query; grid {gres.options['grid_shape']}, captured "
        f"{100 * gres.captured_fraction:.1f}%, {gres.iterations} iterations)"
    )

    sys.setrecursionlimit(max(sys.getrecursionlimit(), 10000))
    start = time.perf_counter()
    root = build_tree_reference(xz, w)
    ref = forward_reference(root, vort)
    t_ref_tr = time.perf_counter() - start
    ref_coeff = np.array([ref[i][0] for i in range(fluid.size)])
    diff = float(np.max(np.abs(per_particle(tree, s, d) - ref_coeff)))
    print(
        f"tree + forward reference once {t_ref_tr:7.3f} s: {t_ref_tr / (t_tree + t_fwd):.0f}x "
        f"the fast backend; largest coefficient difference {diff:.2g}"
    )
    start = time.perf_counter()
    thr_ref = iterative_threshold_reference(d)
    t_ref_thr = time.perf_counter() - start
    same = np.array_equal(thr_ref.coherent, thr.coherent) and thr_ref.iterations == thr.iterations
    print(
        f"threshold reference once      {t_ref_thr:7.3f} s: {t_ref_thr / t_thr:.0f}x the fast "
        f"backend; same iterations and coherent set: {same}"
    )


if __name__ == "__main__":
    main()
