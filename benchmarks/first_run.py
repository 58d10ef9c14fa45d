"""The first run's compile: each numba kernel's compile CPU seconds on a fresh cache.

``python -m benchmarks first_run`` runs ``dsph-post run RUN -o <tmp>`` (``RUN``:
``$DSPH_BENCH_FIRST_RUN``, default the README demo, ``sample_data/CaseSloshing_out``) in a
child process whose ``NUMBA_CACHE_DIR`` is a fresh temporary folder, so every kernel is
compiled as on a fresh clone. A listener on numba's ``numba:compile`` event (the CLI's
``compiling kernels, first run only`` lines use it) times each top-level compile by the CPU
seconds of the compiling thread (``time.thread_time``: a compile runs in the calling
thread, so other jobs on the machine inflate its wall time, not this), and prints one line
a kernel, their sum, the child's CPU and wall seconds, and the load average before and
after. The figure the issue's aim (60 s) is judged by is the wall time of an idle machine,
about the compile CPU plus the run's own seconds.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

CHILD = r"""
import sys, threading, time
from numba.core import event

local = threading.local()
rows = []


class Timer(event.Listener):
    def on_start(self, ev):
        depth = getattr(local, "depth", 0)
        if depth == 0:
            local.cpu, local.wall = time.thread_time(), time.perf_counter()
        local.depth = depth + 1

    def on_end(self, ev):
        local.depth -= 1
        if local.depth == 0:
            f = getattr(ev.data.get("dispatcher"), "py_func", None)
            name = f"{getattr(f, '__module__', '?')}.{getattr(f, '__name__', '?')}"
            rows.append((name, time.thread_time() - local.cpu, time.perf_counter() - local.wall))


event.register("numba:compile", Timer())
from dsph_post.cli import main

cpu, wall = time.process_time(), time.perf_counter()
try:
    main(sys.argv[1:], standalone_mode=False)
finally:
    for name, c, w in rows:
        print(f"  {name:55s} CPU {c:6.1f} s  wall {w:6.1f} s")
    total = sum(c for _, c, _ in rows)
    print(f"  {len(rows)} kernels, compile CPU {total:.1f} s; the run: CPU "
          f"{time.process_time() - cpu:.1f} s, wall {time.perf_counter() - wall:.1f} s")
"""


def main() -> None:
    run = os.environ.get("DSPH_BENCH_FIRST_RUN", str(ROOT / "sample_data" / "CaseSloshing_out"))
    with tempfile.TemporaryDirectory() as tmp:
        env = dict(os.environ, NUMBA_CACHE_DIR=str(Path(tmp) / "numba"))
        print(f"{run}: fresh numba cache; load average {os.getloadavg()[0]:.1f}")
        subprocess.run(
            [sys.executable, "-c", CHILD, "run", run, "-o", str(Path(tmp) / "out")],
            env=env,
            check=True,
            stderr=subprocess.DEVNULL,
        )
        print(f"  load average after {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
