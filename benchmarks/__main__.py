"""Run every ``benchmarks/bench_*.py`` module's ``main()``, or the ones named on argv.

Usage: ``python -m benchmarks`` or ``python -m benchmarks read_vtk bench_other``. The reports
named in ``REPORTS`` run only when named (``python -m benchmarks paper_table``);
``python -m benchmarks validate_detector RUN [--parts ...]`` runs the detector's validation
harness (``benchmarks/validate_detector.py``) with its own arguments.
"""

from __future__ import annotations

import importlib
import sys
import time
from pathlib import Path

#: Long reports on the real runs: run only when named.
REPORTS = ("paper_table", "first_run", "fuzz_output")


def available() -> list[str]:
    here = Path(__file__).resolve().parent
    return sorted(p.stem for p in here.glob("bench_*.py"))


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["validate_detector"]:
        from .validate_detector import main as validate

        validate(argv[1:])
        return 0
    names = available()
    wanted = [a if a.startswith("bench_") or a in REPORTS else f"bench_{a}" for a in argv]
    wanted = wanted or names
    unknown = [w for w in wanted if w not in names and w not in REPORTS]
    if unknown:
        have = ", ".join(names + list(REPORTS))
        print(f"unknown benchmark(s): {', '.join(unknown)}; have: {have}")
        return 2
    for name in wanted:
        print(f"== {name}")
        start = time.perf_counter()
        importlib.import_module(f"benchmarks.{name}").main()
        print(f"== {name} done in {time.perf_counter() - start:.1f} s\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
