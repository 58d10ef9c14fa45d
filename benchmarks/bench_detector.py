"""The discontinuity detectors' cost on real parts: ``step`` (the default) against ``paper``.

Issue 22's speed aim: the step method at most 1.5 times the paper method's time on the same
part (the 3D dam break, and a 2D tank part of about 22k particles). Each detector alone on
the part's sequences (neighbours and ``s_ij`` computed once before), both compiled and
warmed up first, the two calls interleaved ``REPEATS`` times; medians and their ratio, and
the load average beside them (the machine is shared: read the ratio, not the seconds).
"""

from __future__ import annotations

import logging
import os
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
#: (run, part) of the two parts of the aim.
PARTS = (("v5.4-CaseDambreak3D_dp0.02_out", "20"), ("v5.4-CaseSloshingMotion_dp0.002_out", "30"))
REPEATS = 7


def _sequences(run_dir: Path, part: str):
    from dsph_post.batch import process_part
    from dsph_post.frame import FLUID
    from dsph_post.io.discover import discover
    from dsph_post.settings import Settings
    from dsph_post.stages import plan

    run = discover(run_dir)
    logging.disable(logging.WARNING)
    try:
        ctx = process_part(run, run.select(part)[0], Settings(), plan(["sequences"]))
    finally:
        logging.disable(logging.NOTSET)
    nb = ctx.results["neighbours"]
    fluid = ctx.frame.ptype[nb.indices] == FLUID
    return ctx, ctx.results["sequences"], nb.offsets, nb.displacements, fluid


def main() -> None:
    from dsph_post.detector import step
    from dsph_post.wavelets import fdr

    data = Path(os.environ.get("DSPH_DATA", ROOT.parent / "shared" / "dualsphysics"))
    print("detector alone on a real part, median of", REPEATS, "interleaved calls")
    print("| part | fluid rows | median L | step s | paper s | step / paper | load (1 min) |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for name, part in PARTS:
        if not (data / name).is_dir():
            print(f"| {name} {part} | missing: {data / name} |")
            continue
        ctx, values, offsets, disp, fluid = _sequences(data / name, part)
        floor = step.FLOOR_FACTOR * step.physical_floor(ctx.constants)
        step.detect(values, offsets, disp, fluid, floor=floor)  # compile / warm up
        fdr.detect(values, offsets)
        ts, tp = [], []
        for _ in range(REPEATS):
            t0 = time.perf_counter()
            step.detect(values, offsets, disp, fluid, floor=floor)
            t1 = time.perf_counter()
            fdr.detect(values, offsets)
            tp.append(time.perf_counter() - t1)
            ts.append(t1 - t0)
        s, p = float(np.median(ts)), float(np.median(tp))
        load = os.getloadavg()[0]
        n = offsets.size - 1
        med = float(np.median(np.diff(offsets)))
        print(f"| {name} {part} | {n} | {med:.0f} | {s:.3f} | {p:.3f} | {s / p:.2f} | {load:.1f} |")


if __name__ == "__main__":
    main()
