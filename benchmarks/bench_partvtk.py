"""Against DualSPHysics's PartVTK: read + neighbours + vorticity + acceleration of a 2D part.

The part is ``dsph-post synth sloshing --dp 0.002`` (the official resolution of the tank,
about 22,000 particles), written as a bi4 run in a temporary directory and read back with
:func:`dsph_post.io.read_frame` (float32 positions, as the solver writes them); PartVTK
computes ``Vor`` and ``Ace`` for such a 22,062-particle part in about 24 ms on a 2-core
machine like this one, its C++ reading the bi4 included (issue 12). Timed here in one
process, medians of ``REPEATS`` after one warm-up call: reading the bi4, the neighbour
search of each backend (``numba``, ``kdtree``) and a bare ``cKDTree.query_ball_point`` of
the same points, then the uncorrected vorticity and the eqn-1 acceleration over the lists,
and the whole read + neighbours + vorticity + acceleration as one call. The first call of
the compiled search (numba's compile, or its load from the on-disk cache when an earlier
process compiled it) is timed apart and reported separately. The load average is printed:
on a shared machine the wall times grow with it; the CPU time of this process
(``time.process_time``) of the whole is printed beside it, and numba's thread count (the
compiled search runs its parallel kernels when it is above 1; ``NUMBA_NUM_THREADS=1``
for the serial ones).

Writes ``out/bench/partvtk.csv`` (one row a timed step).
"""

from __future__ import annotations

import csv
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from dsph_post.io import read_frame
from dsph_post.sph.kernels import kernel_of_case
from dsph_post.sph.neighbours import BACKENDS
from dsph_post.sph.operators import acceleration, vorticity
from dsph_post.synth.rundir import write_run
from dsph_post.synth.scenes import scene_sloshing

from .timing import median_time

REPEATS = int(os.environ.get("DSPH_BENCH_REPEATS", "7"))
PARTVTK_SECONDS = 0.024
OUT = Path("out/bench")


def _cpu_time(fn, repeats: int) -> float:
    """Median CPU seconds of this process (``time.process_time``) of ``repeats`` calls."""
    fn()
    times = []
    for _ in range(repeats):
        start = time.process_time()
        fn()
        times.append(time.process_time() - start)
    return statistics.median(times)


def _threads() -> str:
    """numba's threads of this process and its threading layer (once its threads started)."""
    import numba

    try:
        layer = numba.threading_layer()
    except ValueError:  # no parallel kernel ran: the serial ones were used
        layer = "not started"
    return f"{numba.get_num_threads()} threads, threading layer {layer}"


def main() -> None:
    scene = scene_sloshing(dp=0.002, parts=1, seed=0)
    c = scene.constants
    with tempfile.TemporaryDirectory() as tmp:
        run = write_run(scene, Path(tmp) / "sloshing_out", formats=("bi4",))
        bi4 = run / "data" / "Part_0000.bi4"
        t_read, fr = median_time(lambda: read_frame(bi4, c), REPEATS)
        _main(fr, c, bi4, t_read)


def _main(fr, c, bi4, t_read) -> None:
    fluid = np.flatnonzero(fr.fluid)
    support = 2.0 * c.h
    kernel = kernel_of_case(c)
    print(f"synth sloshing --dp 0.002: {fr.n} particles, {fluid.size} fluid, {kernel.name}")
    print(
        f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores (timings scale with it)"
    )

    def search(backend):
        return BACKENDS[backend](fr.pos, support, fluid, dim=c.dim, periodic=c.periodic, idp=fr.idp)

    start = time.perf_counter()
    search("numba")
    first = time.perf_counter() - start
    print(f"numba search: {_threads()} (serial when 1; docs/performance.md, Threads)")
    rows = [("numba first call (compile or cache load)", first), ("read the bi4", t_read)]
    t_numba, nb = median_time(lambda: search("numba"), REPEATS)
    t_kdtree, _ = median_time(lambda: search("kdtree"), REPEATS)
    xz = np.ascontiguousarray(fr.pos[:, [0, 2]])
    t_ball, _ = median_time(lambda: cKDTree(xz).query_ball_point(xz[fluid], support), REPEATS)

    def vor(nb, backend="fast"):
        return vorticity(nb, fr.vel, fr.mass, fr.rho, kernel, c.h, backend=backend)

    def ace(nb, fr=fr, backend="fast"):
        return acceleration(
            nb, fr.vel, fr.press, fr.mass, fr.rho, ~fr.fluid, kernel, c.h, c.cs0, c.visco,
            c.visco_bound_factor, c.gravity, backend=backend,
        )  # fmt: skip

    def whole():
        part = read_frame(bi4, c)
        lists = BACKENDS["numba"](
            part.pos, support, np.flatnonzero(part.fluid), dim=c.dim, periodic=c.periodic,
            idp=part.idp,
        )  # fmt: skip
        vorticity(lists, part.vel, part.mass, part.rho, kernel, c.h)
        ace(lists, part)

    t_vor, _ = median_time(lambda: vor(nb), REPEATS)
    t_vor_np, _ = median_time(lambda: vor(nb, "numpy"), REPEATS)
    t_ace, _ = median_time(lambda: ace(nb), REPEATS)
    t_ace_np, _ = median_time(lambda: ace(nb, backend="numpy"), REPEATS)
    t_whole, _ = median_time(whole, REPEATS)
    cpu_whole = _cpu_time(whole, REPEATS)
    total = t_numba + t_vor + t_ace
    rows += [
        ("neighbours numba", t_numba),
        ("neighbours kdtree", t_kdtree),
        ("bare cKDTree.query_ball_point", t_ball),
        ("vorticity", t_vor),
        ("vorticity numpy", t_vor_np),
        ("acceleration", t_ace),
        ("acceleration numpy", t_ace_np),
        ("neighbours + vorticity + acceleration (fast)", total),
        ("neighbours + vorticity + acceleration (kdtree, numpy)", t_kdtree + t_vor_np + t_ace_np),
        ("read + neighbours + vorticity + acceleration", t_whole),
        ("the same, CPU time of this process", cpu_whole),
        ("PartVTK Vor + Ace incl. reading (issue 12)", PARTVTK_SECONDS),
    ]
    for name, t in rows:
        print(f"{name:46s} {1e3 * t:9.1f} ms")
    print(
        f"ratio to PartVTK: {t_whole / PARTVTK_SECONDS:.2f} with reading, "
        f"{total / PARTVTK_SECONDS:.2f} without (aim: below 1)"
    )
    OUT.mkdir(parents=True, exist_ok=True)
    with open(OUT / "partvtk.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["step", "seconds", "particles", "fluid", "repeats"])
        for name, t in rows:
            w.writerow([name, f"{t:.6f}", fr.n, fluid.size, REPEATS])


if __name__ == "__main__":
    main()
