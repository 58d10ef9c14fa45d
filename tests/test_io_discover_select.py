"""``--parts`` is matched against the parts that exist, never expanded (issue 13, memory).

``--parts 0-100000000`` on a 21-part run built a set of 10^8 numbers (6 GB) before.
"""

from __future__ import annotations

import time
import tracemalloc
from pathlib import Path

import pytest

from dsph_post.errors import InputError
from dsph_post.io.discover import PartEntry, RunDir


def run_of(numbers) -> RunDir:
    parts = [PartEntry(n, 0.1 * n, Path(f"data/Part_{n:04d}.bi4"), "file") for n in numbers]
    return RunDir(Path("run"), "Case", None, None, None, [], parts, [], [])


def chosen(run: RunDir, spec: str) -> list[int]:
    return [p.number for p in run.select(spec)]


@pytest.mark.parametrize(
    "spec", ["0-100000000", "5-", "-100000000000000000000", "0,3-99999999999,7"]
)
def test_a_huge_range_costs_no_memory(spec):
    run = run_of(range(21))
    tracemalloc.start()
    start = time.perf_counter()
    try:
        got = chosen(run, spec)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert time.perf_counter() - start < 1.0
    assert peak < 1_000_000, f"{peak} bytes for --parts {spec}"
    assert got and set(got) <= set(range(21))


def test_selection_and_the_absent_parts_warning():
    run = run_of([0, 1, 2, 3, 5, 8, 9, 10, 20])
    assert chosen(run, "0-100000000") == [0, 1, 2, 3, 5, 8, 9, 10, 20]
    assert run.warnings == [
        "--parts 0-100000000: 99999992 part(s) not in the run: 4, 6-7, 11-19, 21-100000000"
    ]
    run.warnings.clear()
    assert chosen(run, "2-6,9,11,5-") == [2, 3, 5, 8, 9, 10, 20]
    # open ranges and an absent single part: only named parts and closed ranges are warned
    assert run.warnings == ["--parts 2-6,9,11,5-: 3 part(s) not in the run: 4, 6, 11"]
    run.warnings.clear()
    assert chosen(run, "-3") == [0, 1, 2, 3]
    assert chosen(run, "9-") == [9, 10, 20]
    assert chosen(run, " 3 , 8 - 9 ") == [3, 8, 9]
    assert chosen(run, None) == chosen(run, "") == [0, 1, 2, 3, 5, 8, 9, 10, 20]
    assert run.warnings == []
    with pytest.raises(InputError, match="reversed range"):
        run.select("7-2")
    with pytest.raises(InputError, match="no part matches --parts 30-40"):
        run.select("30-40")
    with pytest.raises(InputError, match="cannot read"):
        run.select("1-2-3")
