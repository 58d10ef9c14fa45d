"""Writing one part's .vtp at the paper's size: LZ4 (the default) against zlib and none.

One part of scene 6 (sloshing, dp = 0.001, ~85,500 particles) with every input and stage
array, written by :func:`dsph_post.io.vtp.write_vtp` with each compressor in the same run;
medians of the write time, the file size, and the read-back time with vtk's XML reader.
"""

from __future__ import annotations

import os
import statistics
import tempfile
import time
from pathlib import Path

from dsph_post.io.vtp import read_vtp, write_vtp
from dsph_post.settings import Settings
from dsph_post.stages import PartContext, plan, run_stages
from dsph_post.synth.scenes import scene_sloshing

REPEATS = 5


def main() -> None:
    dp = 0.002 if os.environ.get("DSPH_BENCH_QUICK") else 0.001
    scene = scene_sloshing(dp=dp, parts=1, seed=0)
    ctx = run_stages(PartContext(scene.frames[0], scene.constants, Settings()), plan(None))
    arrays = {**ctx.frame.arrays(), **ctx.arrays}
    print(f"one part: {ctx.frame.n} particles, {len(arrays)} point arrays")
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "part.vtp"
        for comp in ("lz4", "zlib", "none"):
            writes, reads = [], []
            for _ in range(REPEATS):
                start = time.perf_counter()
                write_vtp(path, ctx.frame.pos, arrays, compressor=comp)
                writes.append(time.perf_counter() - start)
                start = time.perf_counter()
                read_vtp(path)
                reads.append(time.perf_counter() - start)
            results[comp] = (
                statistics.median(writes),
                statistics.median(reads),
                path.stat().st_size,
            )
    base = results["zlib"]
    for comp, (w, r, size) in results.items():
        print(
            f"{comp:5s} write median {w * 1e3:7.1f} ms ({base[0] / w:4.1f}x zlib)  "
            f"read {r * 1e3:6.1f} ms  size {size / 1e6:5.2f} MB ({size / base[2]:.2f} of zlib)"
        )


if __name__ == "__main__":
    main()
