"""The workers' CPU seconds against the serial batch's on the same parts (issue 24 item 5).

``python -m benchmarks workers``: each run of ``RUNS`` (the shared dp 0.002 tank, bi4 parts
0-70, 8 parts; the shared 3D dam break, parts 0-30, 4 parts; the README demo
``sample_data/CaseSloshing_out``, 10 parts) is analysed by ``dsph-post run`` serial, with
``-j 2`` and with ``--scheduler local -j 2``, each time a fresh process into a fresh folder,
the three modes alternated ``DSPH_BENCH_REPEATS`` times (default 3) so that they see the
same load; one untimed serial run of each first (the kernels compiled or loaded, the files
in the page cache). Each command runs under a wrapper that writes, at its exit,
``resource.getrusage`` of itself (``RUSAGE_SELF``: the main process) and of its waited-for
children (``RUSAGE_CHILDREN``: the ``-j`` workers, or dask's nannies and their workers),
user + system. Printed per run and mode: the medians of the wall time, of the CPU seconds
(main + workers) and of each share, the CPU over the serial batch's (the issue's aim: at
most 1.15), and the load average before and after. ``DSPH_BENCH_WORKERS_RUNS`` picks runs
by label (comma-separated: ``tank``, ``dambreak3d``, ``sample``); ``DSPH_BENCH_WORKERS_MODES``
modes (``serial,j2,local``).

Every mode's first folder is compared with the serial one's, file by file (``summary.csv``
without its ``seconds_*`` columns, ``manifest.json`` without its ``seconds_*`` and ``worker`` keys
and its ``run`` settings, ``--jobs`` and ``--scheduler``): a mode that wrote other bytes is
named.
"""

from __future__ import annotations

import csv
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DATA = Path(os.environ.get("DSPH_DATA", ROOT.parent / "shared" / "dualsphysics"))
REPEATS = int(os.environ.get("DSPH_BENCH_REPEATS", "3"))
#: (label, run directory, parts or "" for all)
RUNS = [
    ("tank", DATA / "v5.4-CaseSloshingMotion_dp0.002_out", "0-70"),
    ("dambreak3d", DATA / "v5.4-CaseDambreak3D_dp0.02_out", "0-30"),
    ("sample", ROOT / "sample_data" / "CaseSloshing_out", ""),
]
MODES = {"serial": [], "j2": ["-j", "2"], "local": ["--scheduler", "local", "-j", "2"]}

#: Runs the CLI; at exit writes the process's and its children's CPU seconds to argv[1].
WRAPPER = r"""
import atexit, json, resource, sys

where = sys.argv.pop(1)


def _usage():
    me = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    with open(where, "w") as fh:
        json.dump({"main": me.ru_utime + me.ru_stime,
                   "workers": kids.ru_utime + kids.ru_stime}, fh)


atexit.register(_usage)
from dsph_post.cli import main

main(sys.argv[1:])
"""


def once(run: Path, parts: str, extra: list[str], out: Path) -> dict:
    """One ``dsph-post run`` into ``out``: its wall time and CPU seconds (main, workers)."""
    usage = out.with_suffix(".usage.json")
    cmd = [sys.executable, "-c", WRAPPER, str(usage), "run", str(run), "-o", str(out)]
    cmd += ["--parts", parts] if parts else []
    start = time.perf_counter()
    subprocess.run(cmd + extra, check=True, capture_output=True)
    wall = time.perf_counter() - start
    cpu = json.loads(usage.read_text())
    return {"wall": wall, **cpu, "cpu": cpu["main"] + cpu["workers"]}


def _timing_free(path: Path) -> bytes:
    """A file's bytes, without the columns and keys that hold timings and PIDs."""
    if path.name == "summary.csv":
        with open(path, newline="") as fh:
            rows = list(csv.reader(fh))
        keep = [i for i, name in enumerate(rows[0]) if not name.startswith("seconds_")]
        return "\n".join(",".join(r[i] for i in keep) for r in rows).encode()
    if path.name == "manifest.json":

        def strip(value):
            if isinstance(value, dict):
                return {
                    k: strip(v)
                    for k, v in value.items()
                    if k != "worker" and not k.startswith("seconds_")
                }
            if isinstance(value, list):
                return [strip(v) for v in value]
            return value

        manifest = strip(json.loads(path.read_text()))
        manifest["settings"].pop("run", None)  # --jobs and --scheduler themselves
        return json.dumps(manifest, sort_keys=True).encode()
    return path.read_bytes()


def differ(a: Path, b: Path) -> list[str]:
    """The files of folder ``b`` whose bytes (timings aside) are not folder ``a``'s."""
    names = {p.relative_to(a) for p in a.rglob("*") if p.is_file()}
    names |= {p.relative_to(b) for p in b.rglob("*") if p.is_file()}
    bad = []
    for name in sorted(names):
        if not (a / name).is_file() or not (b / name).is_file():
            bad.append(f"{name} (in one only)")
        elif _timing_free(a / name) != _timing_free(b / name):
            bad.append(str(name))
    return bad


def main() -> None:
    labels = os.environ.get("DSPH_BENCH_WORKERS_RUNS", "")
    runs = [r for r in RUNS if not labels or r[0] in labels.split(",")]
    names = os.environ.get("DSPH_BENCH_WORKERS_MODES", ",".join(MODES)).split(",")
    for label, run, parts in runs:
        with tempfile.TemporaryDirectory() as tmp:
            tmp = Path(tmp)
            load = os.getloadavg()
            once(run, parts, [], tmp / "warm")  # compiled or loaded, files in the page cache
            results: dict[str, list[dict]] = {m: [] for m in names}
            for i in range(REPEATS):
                for mode in names:
                    results[mode].append(once(run, parts, MODES[mode], tmp / f"{mode}{i}"))
            after = os.getloadavg()
            print(
                f"{label}: {run.name} parts {parts or 'all'}; {REPEATS} repeats; load average "
                f"{load[0]:.1f} before, {after[0]:.1f} after"
            )
            serial = statistics.median(r["cpu"] for r in results[names[0]])
            for mode in names:
                rs = results[mode]
                med = {k: statistics.median(r[k] for r in rs) for k in ("wall", "cpu", "main")}
                workers = statistics.median(r["workers"] for r in rs)
                cpus = ", ".join(f"{r['cpu']:.1f}" for r in rs)
                bad = differ(tmp / f"{names[0]}0", tmp / f"{mode}0")
                print(
                    f"  {mode:7s} wall {med['wall']:6.1f} s  CPU {med['cpu']:6.1f} s (of {cpus}; "
                    f"main {med['main']:.1f}, workers {workers:.1f})  CPU / {names[0]} "
                    f"{med['cpu'] / serial:.2f}" + (f"  DIFFERENT: {', '.join(bad)}" if bad else "")
                )


if __name__ == "__main__":
    main()
