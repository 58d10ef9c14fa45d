"""The discontinuity detectors' cost on real parts: ``step`` (the default) against ``paper``.

Issue 22's speed aim: the step method at most 1.5 times the paper method's time on the same
part (the 3D dam break, and a 2D tank part of about 22k particles). Each detector alone on
the part's sequences (neighbours and ``s_ij`` computed once before), both compiled and
warmed up first, serial (one thread, as in a serial batch beside its writer or a worker)
and threaded (numba's threads), the four calls interleaved ``REPEATS`` times; medians of the
wall time and of the CPU time (``time.process_time``: all threads), their ratios, and the
load average beside them (the machine is shared: read the ratios, not the seconds).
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
    print(
        "| part | fluid rows | median L | threads | step s (CPU s) | paper s (CPU s) "
        "| step / paper wall (CPU) | load (1 min) |"
    )
    print("|---|---:|---:|---|---:|---:|---:|---:|")
    for name, part in PARTS:
        if not (data / name).is_dir():
            print(f"| {name} {part} | missing: {data / name} |")
            continue
        ctx, values, offsets, disp, fluid = _sequences(data / name, part)
        floor = step.FLOOR_FACTOR * step.physical_floor(ctx.constants)

        def run_step(parallel, values=values, offsets=offsets, disp=disp, fluid=fluid, floor=floor):
            return step.detect(values, offsets, disp, fluid, floor=floor, parallel=parallel)

        calls = {
            ("serial", "step"): lambda: run_step(False),
            ("serial", "paper"): lambda values=values, offsets=offsets: fdr.detect_compiled(
                values, offsets, parallel=False
            ),
            ("threaded", "step"): lambda: run_step(True),
            ("threaded", "paper"): lambda values=values, offsets=offsets: fdr.detect_compiled(
                values, offsets, parallel=True
            ),
        }
        wall = {key: [] for key in calls}
        cpu = {key: [] for key in calls}
        for fn in calls.values():  # compile / warm up
            fn()
        for _ in range(REPEATS):
            for key, fn in calls.items():
                t0, c0 = time.perf_counter(), time.process_time()
                fn()
                cpu[key].append(time.process_time() - c0)
                wall[key].append(time.perf_counter() - t0)
        load = os.getloadavg()[0]
        n = offsets.size - 1
        med = float(np.median(np.diff(offsets)))
        for mode in ("serial", "threaded"):
            ws, wp = (float(np.median(wall[mode, m])) for m in ("step", "paper"))
            cs, cp = (float(np.median(cpu[mode, m])) for m in ("step", "paper"))
            print(
                f"| {name} {part} | {n} | {med:.0f} | {mode} | {ws:.3f} ({cs:.3f}) "
                f"| {wp:.3f} ({cp:.3f}) | {ws / wp:.2f} ({cs / cp:.2f}) | {load:.1f} |"
            )


if __name__ == "__main__":
    main()
