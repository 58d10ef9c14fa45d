"""Scaling of the neighbour search: time per particle and peak memory against N.

Each size runs in its own process (so its peak RSS is its own): the 2D sloshing tank at
dp = 0.002, 0.001, 0.0005, 0.00025 (about 22k, 85k, 340k, 1.36M particles) and a jittered
3D lattice, searched with the compiled backend (``numba``) and, in the same process, a
bare ``cKDTree.query_ball_point`` of the same points within 2h. The kd-tree backend is
timed up to ``KDTREE_MAX`` particles. Medians of ``REPEATS``.

Writes ``out/bench/scaling.csv``. ``DSPH_BENCH_QUICK=1`` runs the two smallest sizes.
"""

from __future__ import annotations

import csv
import json
import os
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPEATS = 3
KDTREE_MAX = 400_000
OUT = Path("out/bench")
SIZES = [("2d", 0.002), ("2d", 0.001), ("2d", 0.0005), ("2d", 0.00025), ("3d", 40), ("3d", 60)]


def _median(fn):
    fn()
    times = []
    for _ in range(REPEATS):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def one(kind: str, size: float) -> dict:
    """Time and memory of one size (run in a child process)."""
    from scipy.spatial import cKDTree

    from dsph_post.sph.neighbours import BACKENDS

    if kind == "2d":
        from dsph_post.synth.scenes import scene_sloshing

        scene = scene_sloshing(dp=size, parts=1, seed=0)
        fr, c = scene.frames[0], scene.constants
        pos, idp, centres, dim, support = fr.pos, fr.idp, np.flatnonzero(fr.fluid), 2, 2 * c.h
    else:  # n^3 jittered cubic lattice, h = sqrt(3) dp (DualSPHysics coefh = 1)
        n_side = int(size)
        dp = 1.0 / n_side
        g = np.arange(n_side) * dp
        pos = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
        pos = pos + np.random.default_rng(0).uniform(-0.05, 0.05, pos.shape) * dp
        idp, centres, dim, support = None, None, 3, 2 * np.sqrt(3.0) * dp
    n = pos.shape[0]
    n_c = n if centres is None else centres.size
    cols = [0, 2] if dim == 2 else [0, 1, 2]
    pts = np.ascontiguousarray(pos[:, cols])
    centre_pts = pts if centres is None else pts[centres]
    row = {"kind": kind, "particles": n, "centres": n_c}
    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t_ball = _median(lambda: cKDTree(pts).query_ball_point(centre_pts, support))
    row["ball_s"] = t_ball
    row["ball_peak_mib"] = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - base) / 1024
    search = BACKENDS["numba"]
    nb = search(pos, support, centres, dim=dim, idp=idp)
    row["entries"] = int(nb.indices.size)
    del nb
    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    row["numba_s"] = _median(lambda: search(pos, support, centres, dim=dim, idp=idp))
    row["numba_peak_mib"] = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - base) / 1024
    if n <= KDTREE_MAX:
        row["kdtree_s"] = _median(
            lambda: BACKENDS["kdtree"](pos, support, centres, dim=dim, idp=idp)
        )
    row["total_peak_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return row


def main() -> None:
    sizes = SIZES[:2] if os.environ.get("DSPH_BENCH_QUICK") else SIZES
    rows = []
    for kind, size in sizes:
        out = subprocess.run(
            [sys.executable, "-m", "benchmarks.bench_scaling", kind, str(size)],
            capture_output=True,
            text=True,
        )
        if out.returncode != 0:
            print(f"{kind} {size}: failed\n{out.stderr[-2000:]}")
            continue
        row = json.loads(out.stdout.strip().splitlines()[-1])
        rows.append(row)
        us = 1e6 / row["centres"]
        kd = f"{row['kdtree_s'] * us:6.2f}" if "kdtree_s" in row else "     -"
        print(
            f"{kind} {row['particles']:>9d} particles: numba {row['numba_s'] * us:6.2f} us/centre, "
            f"kdtree {kd}, bare query {row['ball_s'] * us:6.2f}; ratio numba/query "
            f"{row['numba_s'] / row['ball_s']:.2f}; {row['entries'] / row['centres']:.0f} "
            f"neighbours; peak {row['total_peak_mib']:.0f} MiB"
        )
    OUT.mkdir(parents=True, exist_ok=True)
    keys = sorted({k for r in rows for k in r})
    with open(OUT / "scaling.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)


if __name__ == "__main__":
    if len(sys.argv) == 3:
        print(json.dumps(one(sys.argv[1], float(sys.argv[2]))))
    else:
        main()
