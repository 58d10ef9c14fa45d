"""Scene 6, every stage: against the bare neighbour query and against the reference backends.

Issue 12's first "Show" line, measured in one run on one part of scene 6 (the paper's
sloshing tank at dp = 0.001, about 85,500 particles, bi4, with a next part so that
``movement`` runs):

- all seven stages (default settings, compiled backends), median of repeats, against a
  bare ``cKDTree.query_ball_point`` of the fluid within 2h in the same run (aim: at most 1);
- the same part through each stage's slow reference (aim: at least 30 times slower):
  the brute-force neighbour search (``reference_neighbours``, O(N^2): timed on a random
  sample of centres and scaled by the number of fluid particles, since its cost is the
  same for every centre), the per-particle detector loop (``detect_reference``), the
  vorticity loop (``vorticity_reference``), the recursive kd tree and transform
  (``build_tree_reference``, ``forward_reference``) and both acceleration loops on the
  particles ``movement`` selects, and the numpy gathers of the sequences (eqn 3), each
  timed whole once. ``kernel`` has no slower reference: its fast time counts.

``DSPH_BENCH_QUICK=1``: dp = 0.002. Output: a table, and ``out/bench/scene6.csv``.
"""

from __future__ import annotations

import csv
import os
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from benchmarks.timing import median_time
from dsph_post.batch import process_part
from dsph_post.io.discover import discover
from dsph_post.settings import Settings
from dsph_post.sph.neighbours import reference_neighbours
from dsph_post.sph.operators import (
    acceleration_reference,
    segment_acceleration_reference,
    vorticity_reference,
)
from dsph_post.sph.sequences import sequences
from dsph_post.stages import plan
from dsph_post.stages.movement import momentum_inputs
from dsph_post.stages.vorticity import scalar_vorticity
from dsph_post.synth.rundir import write_run
from dsph_post.synth.scenes import scene_sloshing
from dsph_post.wavelets.fdr import detect_reference
from dsph_post.wavelets.lifting import build_tree_reference, forward_reference

SAMPLE = 400  # centres of the brute-force search's timed sample


def _once(fn) -> tuple[float, object]:
    start = time.perf_counter()
    out = fn()
    return time.perf_counter() - start, out


def references(ctx, settings: Settings) -> dict[str, float]:
    """Seconds of each stage's slow reference on the part of ``ctx`` (see the docstring)."""
    frame, const = ctx.frame, ctx.constants
    neigh, kernel = ctx.results["neighbours"], ctx.results["kernel"]
    where = dict(dim=const.dim, periodic=const.periodic, idp=frame.idp)
    sample = np.random.default_rng(0).choice(neigh.centres, SAMPLE, replace=False)
    t_sample, _ = _once(lambda: reference_neighbours(frame.pos, 2 * const.h, sample, **where))
    out = {"neighbours": t_sample * neigh.n_centres / SAMPLE}
    out["kernel"] = ctx.seconds["kernel"]
    out["sequences"], _ = _once(
        lambda: sequences(neigh, frame.mass, frame.press, frame.rho, backend="numpy")
    )
    out["discontinuities"], _ = _once(
        lambda: detect_reference(ctx.results["sequences"], neigh.offsets)
    )
    out["vorticity"], _ = _once(
        lambda: vorticity_reference(neigh, frame.vel, frame.mass, frame.rho, kernel, const.h)
    )
    coherent = ctx.results["coherent"]
    fluid_pos = frame.pos[neigh.centres][:, [0, 2] if const.dim == 2 else [0, 1, 2]]
    volume = frame.mass[neigh.centres] / frame.rho[neigh.centres]

    def transform():
        root = build_tree_reference(fluid_pos, volume / np.mean(volume))
        return forward_reference(root, scalar_vorticity(ctx.results["vorticity"], const.dim))

    out["coherent"], _ = _once(transform)
    disc = ctx.results["discontinuities"]
    rows = np.flatnonzero((disc.disc_count >= 1) & (coherent.coherent == 1))
    common = momentum_inputs(ctx)  # the stage's own arguments, default options
    t_full, _ = _once(lambda: acceleration_reference(neigh, h=const.h, **common))
    t_seg, _ = _once(
        lambda: segment_acceleration_reference(neigh, disc.disc_first, rows=rows, **common)
    )
    out["movement"] = t_full + t_seg
    return out


def main() -> None:
    dp = 0.002 if os.environ.get("DSPH_BENCH_QUICK") else 0.001
    settings = Settings()
    stages = plan(None)
    with tempfile.TemporaryDirectory() as tmp:
        run_dir = write_run(
            scene_sloshing(dp=dp, parts=2, seed=0), Path(tmp) / "Case_out", formats=("bi4",)
        )
        run = discover(run_dir)
        entry = run.parts[0]
        frame = run.load(entry)
        const = run.constants
        fluid = np.flatnonzero(frame.fluid)
        xz = np.ascontiguousarray(frame.pos[:, [0, 2]])
        t_query, _ = median_time(lambda: cKDTree(xz).query_ball_point(xz[fluid], 2.0 * const.h))
        t_all, ctx = median_time(lambda: process_part(run, entry, settings, stages, frame=frame))
        print(
            f"scene 6 dp={dp}: {frame.n} particles, {fluid.size} fluid; load average "
            f"{os.getloadavg()[0]:.1f}"
        )
        ref = references(ctx, settings)
    fast = {s.name: ctx.seconds[s.name] for s in stages}
    rows = []
    print(f"{'stage':16s} {'fast s':>9s} {'reference s':>12s} {'ratio':>8s}")
    for name in fast:
        ratio = ref[name] / fast[name] if fast[name] > 0 else float("nan")
        rows.append({"stage": name, "fast_s": fast[name], "reference_s": ref[name]})
        print(f"{name:16s} {fast[name]:9.3f} {ref[name]:12.3f} {ratio:8.1f}")
    total_ref = sum(ref.values())
    print(f"all stages, median of the whole: {t_all:.3f} s a part")
    print(f"bare cKDTree.query_ball_point (fluid, 2h): {t_query:.3f} s")
    print(f"ratio all stages / bare query: {t_all / t_query:.2f} (aim <= 1)")
    print(
        f"ratio references / all stages: {total_ref / t_all:.0f} (aim >= 30; the search's "
        f"reference estimated from {SAMPLE} centres)"
    )
    rows.append({"stage": "all", "fast_s": t_all, "reference_s": total_ref})
    rows.append({"stage": "bare_query", "fast_s": t_query, "reference_s": float("nan")})
    out = Path("out/bench")
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "scene6.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=["stage", "fast_s", "reference_s"])
        writer.writeheader()
        writer.writerows(rows)


if __name__ == "__main__":
    main()
