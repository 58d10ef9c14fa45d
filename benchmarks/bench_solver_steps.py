"""The analysis of a part in solver steps: each stage's seconds over the solver's seconds a step.

On two shared DualSPHysics runs (``$DSPH_DATA`` or ``../shared/dualsphysics``): the 3D dam
break at dp 0.02 (bi4 parts 0-30, 17,446 particles, about 150 neighbours) and the 2D
sloshing tank at dp 0.002 (parts 0-30, 22,062 particles). The solver's seconds a step come
from the run's own ``Run.out`` (``Simulation Runtime`` over ``Steps of simulation``), the
same machine kind, so the ratio is the figure (issue 24's aims: the dam-break part at most
5 steps, its search alone at most 1; the tank part at most 3).

For each run, every part is analysed once untimed (compiled kernels loaded), then
``DSPH_BENCH_REPEATS`` times (default 5) with every stage (``dp.analyse``, as the batch);
each stage's median over the parts and repeats, ``read`` the part's reading, ``stages`` the
sum of the stages, ``stages_cpu`` the CPU seconds of this process (all its threads) over
them, which a loaded machine inflates less than the wall time, and ``<stage>_cpu`` each
stage's (the stage runner's clock switched to ``time.process_time``, a second pass).
``run`` is the whole batch (``dp.run`` into a fresh folder, outputs written: the median
of 3) over its parts.
The load average is printed beside each run, since the machine is shared.
Writes ``out/bench/solver_steps.csv``.

``python -m benchmarks solver_steps``.

The workers' CPU seconds against the serial batch: ``python -m benchmarks workers``
(``benchmarks/bench_workers.py``).
"""

from __future__ import annotations

import csv
import os
import statistics
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DATA = Path(os.environ.get("DSPH_DATA", ROOT.parent / "shared" / "dualsphysics"))
REPEATS = int(os.environ.get("DSPH_BENCH_REPEATS", "5"))
#: (label, run directory under DATA, parts)
CASES = [
    ("dambreak3d", "v5.4-CaseDambreak3D_dp0.02_out", "0-30"),
    ("tank_dp0.002", "v5.4-CaseSloshingMotion_dp0.002_out", "0-30"),
]
OUT = Path("out/bench")


def solver_step(run_dir: Path) -> tuple[float, int, float]:
    """``(seconds a step, steps, runtime)`` from the run's ``Run.out`` summary."""
    from dsph_post.io.runlog import run_out_values

    values = run_out_values((run_dir / "Run.out").read_text(errors="replace"))
    steps = int(values["Steps of simulation"])
    runtime = float(values["Simulation Runtime"])
    return runtime / steps, steps, runtime


def _parts(spec: str) -> list[int]:
    lo, hi = (int(x) for x in spec.split("-"))
    return list(range(lo, hi + 1))


def measure(label: str, folder: str, parts: str) -> list[dict]:
    """One run's rows: each stage's median seconds a part and its solver steps."""
    import dsph_post as dp

    run_dir = DATA / folder
    step, steps, runtime = solver_step(run_dir)
    run = dp.open_run(run_dir)
    numbers = [n for n in run.parts if n in set(_parts(parts))]
    frames = {n: run.frame(n) for n in numbers}
    for n in numbers:  # untimed: the compiled kernels loaded, the caches filled
        dp.analyse(frames[n])
    seconds: dict[str, list[float]] = {}
    cpu = []
    for _ in range(REPEATS):
        for n in numbers:
            c = time.process_time()
            res = dp.analyse(frames[n])
            cpu.append(time.process_time() - c)
            for name, s in res.seconds.items():
                seconds.setdefault(name, []).append(s)
            stages = sum(s for name, s in res.seconds.items() if name != "read")
            seconds.setdefault("stages", []).append(stages)
    seconds["stages_cpu"] = cpu
    # each stage's CPU seconds: the stage runner's clock switched to process_time
    import types

    import dsph_post.stages as stages_mod

    stages_mod.time = types.SimpleNamespace(perf_counter=time.process_time)
    try:
        for _ in range(REPEATS):
            for n in numbers:
                for name, s in dp.analyse(frames[n]).seconds.items():
                    if name != "read":
                        seconds.setdefault(f"{name}_cpu", []).append(s)
    finally:
        stages_mod.time = time
    read = []
    for entry in run.rundir.parts:
        if entry.number in frames:
            t = time.perf_counter()
            run.rundir.load(entry)
            read.append(time.perf_counter() - t)
    seconds["read"] = read
    batch = []
    for _ in range(3):
        with tempfile.TemporaryDirectory() as tmp:
            t = time.perf_counter()
            dp.run(run_dir, Path(tmp) / "out", parts=parts)
            batch.append((time.perf_counter() - t) / len(numbers))
    seconds["run"] = batch
    load = os.getloadavg()[0]
    frame = frames[numbers[0]]
    print(
        f"{label}: parts {numbers}, {frame.n} particles, solver {steps} steps in "
        f"{runtime:.1f} s = {1e3 * step:.1f} ms a step (Run.out); load average {load:.1f}"
    )
    print(f"  {'stage':16s} {'ms a part':>10s} {'min ms':>8s} {'solver steps':>13s}")
    rows = []
    for name, values in seconds.items():
        med = statistics.median(values)
        print(f"  {name:16s} {1e3 * med:10.1f} {1e3 * min(values):8.1f} {med / step:13.2f}")
        rows.append(
            {
                "case": label,
                "stage": name,
                "median_s": med,
                "min_s": min(values),
                "solver_step_s": step,
                "solver_steps": med / step,
                "load": load,
            }
        )
    return rows


def main() -> None:
    rows = []
    for case in CASES:
        rows += measure(*case)
    OUT.mkdir(parents=True, exist_ok=True)
    with open(OUT / "solver_steps.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


if __name__ == "__main__":
    main()
