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
``run`` is the whole serial batch (``dp.run`` into a fresh folder, outputs written: the
median of 3) over its parts, ``run_j2`` the same batch with ``--jobs 2``.

Three readings, each a column (none is the others' substitute):

- ``solver_steps`` (the figure of every earlier table, and the one the issue's aims are
  judged on): a row's median seconds a part over the solver's wall seconds a step. For the
  ``_cpu`` rows that divides this process's CPU seconds, mostly one core's (the stages
  run serial below 200,000 rows), by a step the solver took on all its threads.
- ``core_steps`` (``_cpu`` rows only): the CPU seconds over the solver's step times its
  threads (``RunMode="... OpenMP(Threads:2)"`` in ``Run.out``): core-seconds against
  core-seconds, as if the analysis shared the cores as well as the solver. Smaller than
  ``solver_steps`` by the solver's thread count; it meets no aim that ``solver_steps``
  misses, since no run here splits one part over the cores.
- ``run_j2``'s ``solver_steps``: the wall seconds a part of a ``--jobs 2`` batch (two
  parts at once, the whole machine, as the solver used it), over the solver's step: the
  throughput of the batch, its worker start-up included (a fixed cost, large beside 4
  parts).

The load average is printed beside each run, since the machine is shared.
Writes ``out/bench/solver_steps.csv``.

``python -m benchmarks solver_steps``.

The workers' CPU seconds against the serial batch: ``python -m benchmarks workers``
(``benchmarks/bench_workers.py``).
"""

from __future__ import annotations

import csv
import os
import re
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


def solver_step(run_dir: Path) -> tuple[float, int, float, int]:
    """``(seconds a step, steps, runtime, threads)`` from the run's ``Run.out``.

    ``threads``: the solver's CPU threads, from ``RunMode="... OpenMP(Threads:N)"``; a
    ``Run.out`` without it (a GPU run, another version) stops with the file named.
    """
    from dsph_post.io.runlog import run_out_values

    path = run_dir / "Run.out"
    values = run_out_values(path.read_text(errors="replace"))
    steps = int(values["Steps of simulation"])
    runtime = float(values["Simulation Runtime"])
    found = re.search(r"Threads:(\d+)", str(values.get("RunMode", "")))
    if not found:
        raise SystemExit(f"{path}: no RunMode with OpenMP(Threads:N): the solver's threads")
    return runtime / steps, steps, runtime, int(found.group(1))


def _parts(spec: str) -> list[int]:
    lo, hi = (int(x) for x in spec.split("-"))
    return list(range(lo, hi + 1))


def measure(label: str, folder: str, parts: str) -> list[dict]:
    """One run's rows: each stage's median seconds a part and its solver steps."""
    import dsph_post as dp

    run_dir = DATA / folder
    step, steps, runtime, threads = solver_step(run_dir)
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
    for name, jobs in (("run", 1), ("run_j2", 2)):
        batch = []
        for _ in range(3):
            with tempfile.TemporaryDirectory() as tmp:
                t = time.perf_counter()
                dp.run(run_dir, Path(tmp) / "out", parts=parts, run={"jobs": jobs})
                batch.append((time.perf_counter() - t) / len(numbers))
        seconds[name] = batch
    load = os.getloadavg()[0]
    frame = frames[numbers[0]]
    print(
        f"{label}: parts {numbers}, {frame.n} particles, solver {steps} steps in "
        f"{runtime:.1f} s = {1e3 * step:.1f} ms a step on {threads} threads (Run.out); "
        f"load average {load:.1f}"
    )
    head = f"  {'stage':16s} {'ms a part':>10s} {'min ms':>8s} {'solver steps':>13s}"
    print(head + f" {'core steps':>11s}")
    rows = []
    for name, values in seconds.items():
        med = statistics.median(values)
        core = med / (step * threads) if name.endswith("_cpu") else float("nan")
        print(
            f"  {name:16s} {1e3 * med:10.1f} {1e3 * min(values):8.1f} {med / step:13.2f}"
            f" {core:11.2f}"
        )
        rows.append(
            {
                "case": label,
                "stage": name,
                "median_s": med,
                "min_s": min(values),
                "solver_step_s": step,
                "solver_threads": threads,
                "solver_steps": med / step,
                "core_steps": core,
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
