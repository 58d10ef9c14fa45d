"""SPH operators on scene 6 at the paper's size (~83,000 fluid particles).

Times, measured in the same run on the same points, as medians over repetitions:

* the neighbour query: ``find_neighbours`` (the stage's query, sorted CSR lists with pair
  displacements) and, for scale, a bare ``cKDTree.query_ball_point`` of every fluid
  particle within 2h;
* ``vorticity`` (uncorrected and corrected), ``acceleration`` of every fluid particle, and
  ``segment_acceleration`` of a quarter of them (segment 1 = the closer half of each
  neighbourhood), each as a ratio to the neighbour query. The aim for the vorticity is at
  most 0.25 x the query.

Set ``DSPH_BENCH_QUICK=1`` for a smaller scene (dp = 0.002).
"""

from __future__ import annotations

import os
import statistics
import time

import numpy as np
from scipy.spatial import cKDTree

from dsph_post.sph.kernels import kernel_of_case
from dsph_post.sph.neighbours import find_neighbours
from dsph_post.sph.operators import acceleration, segment_acceleration, vorticity
from dsph_post.synth.scenes import scene_sloshing

REPEATS = 5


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
    fr, c = scene.frames[0], scene.constants
    fluid = np.flatnonzero(fr.fluid)
    support = 2.0 * c.h
    kernel = kernel_of_case(c)
    print(
        f"scene 6 (sloshing) dp={dp}: {fr.n} particles, {fluid.size} fluid, "
        f"h={c.h:.6g} m, kernel {kernel.name} {kernel.dim}D"
    )
    xz = np.ascontiguousarray(fr.pos[:, [0, 2]])

    def query():
        return find_neighbours(fr.pos, support, fluid, dim=c.dim, periodic=c.periodic, idp=fr.idp)

    t_query, nb = _median_time(query)
    t_ball, _ = _median_time(lambda: cKDTree(xz).query_ball_point(xz[fluid], support))
    print(f"{nb.indices.size} neighbour entries, median {np.median(nb.counts):.0f} a particle")
    print(f"find_neighbours                      median {t_query:7.3f} s")
    print(f"bare cKDTree.query_ball_point        median {t_ball:7.3f} s")

    boundary = ~fr.fluid
    common = (fr.vel, fr.press, fr.mass, fr.rho, boundary, kernel)
    rng = np.random.default_rng(0)
    disc_first = np.where(rng.random(nb.n_centres) < 0.25, nb.counts // 2, 0)
    cases = {
        "vorticity": lambda: vorticity(nb, fr.vel, fr.mass, fr.rho, kernel, c.h),
        "vorticity corrected": lambda: vorticity(
            nb, fr.vel, fr.mass, fr.rho, kernel, c.h, corrected=True
        ),
        "acceleration (all fluid)": lambda: acceleration(
            nb, *common, c.h, c.cs0, c.visco, c.visco_bound_factor, c.gravity
        ),
        f"segment_acceleration ({np.count_nonzero(disc_first)} rows)": lambda: segment_acceleration(
            nb, disc_first, *common, c.cs0, c.visco, c.visco_bound_factor, c.gravity
        ),
    }
    for name, fn in cases.items():
        t, _ = _median_time(fn)
        print(
            f"{name:36s} median {t:7.3f} s  = {t / t_query:5.2f} x find_neighbours, "
            f"{t / t_ball:5.2f} x query_ball_point"
        )
    print("aim: vorticity <= 0.25 x the neighbour query")


if __name__ == "__main__":
    main()
