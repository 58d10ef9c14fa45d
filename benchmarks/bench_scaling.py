"""Scaling of the whole default pipeline: time per particle and peak memory against N.

Each size runs in its own process (so its peak RSS is its own): the 2D sloshing tank at
dp = 0.002, 0.001, 0.0005, 0.00025 (about 22k, 85k, 340k, 1.35M particles) and a jittered
3D cube of fluid with DualSPHysics's ``h = sqrt(3) dp`` (about 160 neighbours each). Every
stage of the default pipeline runs (``plan(None)`` through ``run_stages``, the second part
of the scene as the next part for movement) with ``[neighbours] memory_limit_gib =
BUDGET_GIB`` (lists over it are built in blocks), against a bare
``cKDTree.query_ball_point`` of the same fluid points within 2h in the same process (tree
built, then queried in blocks of ``QUERY_BLOCK`` centres so that its Python lists stay
small). The compiled search alone is timed too. Medians of ``REPEATS`` below
``REPEAT_MAX`` particles, one run above.

Writes ``out/bench/scaling.csv``. ``python -m benchmarks.bench_scaling 2d 0.001`` runs one
size (JSON on stdout); ``DSPH_BENCH_SIZES="2d:0.002 3d:40"`` chooses the sizes;
``DSPH_BENCH_QUICK=1`` runs the two smallest.
"""

from __future__ import annotations

import csv
import dataclasses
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
REPEAT_MAX = 400_000
QUERY_BLOCK = 65_536
BUDGET_GIB = 10.0
OUT = Path("out/bench")
SIZES = [("2d", 0.002), ("2d", 0.001), ("2d", 0.0005), ("2d", 0.00025), ("3d", 100)]


def _rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _median(fn, repeats: int) -> float:
    if repeats > 1:
        fn()  # warm-up (compiled kernels loaded, caches filled)
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def cube_scene(n_side: int, seed: int = 0):
    """Two parts of a jittered ``n_side^3`` cube of fluid, h = sqrt(3) dp (coefh 1).

    Velocity: three-dimensional Taylor-Green cells (``u0`` 0.05 m/s) plus 1% noise;
    pressure hydrostatic plus 1% noise; the second part is the first moved by ``v dt``.
    """
    from dsph_post.synth.scenes import _inverse_eos, _make_frame, gencase_constants

    dp = 1.0 / n_side
    rng = np.random.default_rng(seed)
    g = (np.arange(n_side) + 0.5) * dp
    pos = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    pos += rng.uniform(-0.05, 0.05, pos.shape) * dp
    n = pos.shape[0]
    c = gencase_constants("Cube3D", dp, hswl=1.0, casenfluid=n, time_out=0.01)
    c = dataclasses.replace(
        c,
        h=float(np.sqrt(3.0) * dp),
        massfluid=c.rho0 * dp**3,
        massbound=c.rho0 * dp**3,
        data2d=False,
        domain_min=(-dp, -dp, -dp),
        domain_max=(1 + dp, 1 + dp, 1 + dp),
    )
    k = 2 * np.pi
    x, y, z = pos.T
    vel = 0.05 * np.stack(
        [
            np.sin(k * x) * np.cos(k * y) * np.cos(k * z),
            -np.cos(k * x) * np.sin(k * y) * np.cos(k * z),
            0 * z,
        ],
        axis=1,
    )
    vel += 0.0005 * rng.standard_normal(vel.shape)
    press = c.rho0 * 9.81 * (1.0 - z) * (1 + 0.01 * rng.standard_normal(n))
    rho = _inverse_eos(c, press)
    idp = np.arange(n)
    frames = [
        _make_frame(c, idp, pos + vel * t, vel, rho, t, part) for part, t in enumerate((0.0, 0.01))
    ]
    return frames, c


def one(kind: str, size: float) -> dict:
    """Time and memory of one size (run in a child process)."""
    from scipy.spatial import cKDTree

    from dsph_post.settings import Settings
    from dsph_post.sph.neighbours import BACKENDS
    from dsph_post.stages import PartContext, plan, run_stages
    from dsph_post.stages.neighbours import NeighbourBlocks
    from dsph_post.timeline import FramesTimeline

    start_rss = _rss_mib()
    if kind == "2d":
        from dsph_post.synth.scenes import scene_sloshing

        scene = scene_sloshing(dp=size, parts=2, seed=0)
        frames, c = scene.frames, scene.constants
    else:
        frames, c = cube_scene(int(size))
    fr = frames[0]
    centres = np.flatnonzero(fr.fluid)
    support = 2 * c.h
    n = fr.n
    repeats = REPEATS if n <= REPEAT_MAX else 1
    cols = [0, 2] if c.dim == 2 else [0, 1, 2]
    pts = np.ascontiguousarray(fr.pos[:, cols], dtype=np.float64)
    row = {
        "kind": kind,
        "size": size,
        "particles": n,
        "centres": int(centres.size),
        "load_start": os.getloadavg()[0],
        "scene_rss_mib": _rss_mib() - start_rss,
    }

    def bare_query():
        tree = cKDTree(pts)
        for lo in range(0, centres.size, QUERY_BLOCK):
            tree.query_ball_point(pts[centres[lo : lo + QUERY_BLOCK]], support)

    # DSPH_BENCH_NO_BALL=1 skips the bare query (minutes at a million 3D particles)
    no_ball = os.environ.get("DSPH_BENCH_NO_BALL")
    row["ball_s"] = float("nan") if no_ball else _median(bare_query, repeats)
    if c.dim == 2 or n <= REPEAT_MAX:  # the whole lists: 80 B an entry
        row["search_s"] = _median(
            lambda: BACKENDS["numba"](fr.pos, support, centres, dim=c.dim, idp=fr.idp), repeats
        )
    settings = Settings().update({"neighbours": {"memory_limit_gib": BUDGET_GIB}})
    before = _rss_mib()
    seconds: dict[str, list[float]] = {}
    totals = []
    for _ in range(repeats + (repeats > 1)):
        ctx = PartContext(fr, c, settings, timeline=FramesTimeline(frames))
        t = time.perf_counter()
        cpu = time.process_time()
        run_stages(ctx, plan(None))
        totals.append(time.perf_counter() - t)
        seconds.setdefault("pipeline_cpu", []).append(time.process_time() - cpu)
        for name, s in ctx.seconds.items():
            seconds.setdefault(name, []).append(s)
        neigh = ctx.results["neighbours"]
        row["blocks"] = neigh.n_blocks if isinstance(neigh, NeighbourBlocks) else 1
        row["entries"] = int(np.sum(neigh.counts))
        row["n_disc"] = ctx.stats["n_disc"]
        row["n_selected"] = ctx.stats["n_selected"]
        del ctx, neigh
    skip = 1 if repeats > 1 else 0
    row["pipeline_s"] = statistics.median(totals[skip:])
    for name, s in seconds.items():
        row[f"{name}_s"] = statistics.median(s[skip:])
    row["pipeline_rss_growth_mib"] = _rss_mib() - before
    row["peak_rss_mib"] = _rss_mib()
    row["load_end"] = os.getloadavg()[0]
    return row


def _sizes() -> list[tuple[str, float]]:
    given = os.environ.get("DSPH_BENCH_SIZES")
    if given:
        return [(k, float(v)) for k, v in (s.split(":") for s in given.split())]
    return SIZES[:2] if os.environ.get("DSPH_BENCH_QUICK") else SIZES


def main() -> None:
    rows = []
    for kind, size in _sizes():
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
        print(
            f"{kind} {row['particles']:>9d} particles, {row['entries'] / row['centres']:.0f} "
            f"neighbours, {row['blocks']} block(s): pipeline {row['pipeline_s']:.2f} s "
            f"({row['pipeline_s'] * us:.1f} us/particle), bare query {row['ball_s'] * us:.1f} "
            f"us/particle, ratio {row['pipeline_s'] / row['ball_s']:.2f}; peak "
            f"{row['peak_rss_mib']:.0f} MiB; load {row['load_start']:.1f}-{row['load_end']:.1f}"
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
