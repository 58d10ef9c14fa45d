"""Discovery of a run's parts (``io/discover.py``): what a file name alone can cost."""

from __future__ import annotations

import json
import subprocess
import sys
import time
import tracemalloc
from pathlib import Path

import pytest

from dsph_post.errors import InputError
from dsph_post.io.discover import discover

#: Enough for a folder of three tiny parts, far too little for a set of 1e8 part numbers.
MEMORY_LIMIT = 1 << 30

TINY_VTK = (
    b"# vtk DataFile Version 3.0\nPartFluid\nBINARY\nDATASET POLYDATA\nPOINTS 0 float\n"
    b"POINT_DATA 0\n"
)


def _tiny_run(folder: Path, numbers: list[int]) -> Path:
    folder.mkdir()
    for n in numbers:
        (folder / f"PartFluid_{n:04d}.vtk").write_bytes(TINY_VTK)
    return folder


DISCOVER_LIMITED = """
import json, resource, sys, time
resource.setrlimit(resource.RLIMIT_AS, ({limit}, {limit}))
from dsph_post.io.discover import discover
import dsph_post.io.bi4, dsph_post.io.partcsv, dsph_post.io.partvtk  # imports not timed
start = time.perf_counter()
rd = discover(sys.argv[1])
print(json.dumps({{"seconds": time.perf_counter() - start, "warnings": rd.warnings,
                  "gaps": len(rd.gaps), "parts": [p.number for p in rd.parts]}}))
"""


def test_a_large_part_number_costs_no_memory(tmp_path: Path):
    """Issue 27, defect 2, in process: the gaps of ``Part_3000000`` beside 0 and 1.

    The old code built the set of all 3 million numbers (about 200 MB, measured here as the
    peak of Python's allocations); the gaps are now two numbers, whatever their distance.
    """
    run = _tiny_run(tmp_path / "run", [0, 1, 3_000_000])
    discover(run)  # imports and caches outside the measurement
    tracemalloc.start()
    try:
        rd = discover(run)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 2_000_000, f"discovery allocated {peak / 1e6:.0f} MB"
    assert len(rd.gaps) == 2_999_998 and rd.gaps[0] == 2 and rd.gaps[-1] == 2_999_999
    assert "2999998 part(s) missing from the numbering: 2-2999999" in rd.warnings


@pytest.mark.slow
@pytest.mark.parametrize("big", [123_456_789, 2**31 - 1])
def test_a_huge_part_number_costs_neither_time_nor_memory(tmp_path: Path, big: int):
    """Issue 27, defect 2: the gaps were found by building the whole range of numbers.

    ``Part_30000000.bi4`` made ``info`` take 20 s and 3 GB; ``Part_123456789.bi4`` ran past
    200 s. Discovery runs here in a process limited to 1 GB of address space.
    """
    run = _tiny_run(tmp_path / "run", [0, 1, big])
    proc = subprocess.run(
        [sys.executable, "-c", DISCOVER_LIMITED.format(limit=MEMORY_LIMIT), str(run)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    out = json.loads(proc.stdout)
    assert out["seconds"] < 2.0
    assert out["parts"] == [0, 1, big]
    assert out["gaps"] == big - 2
    assert f"{big - 2} part(s) missing from the numbering: 2-{big - 1}" in out["warnings"]


@pytest.mark.parametrize("big", [2**31, 3_000_000_000, 10**20 - 1])
def test_a_part_number_beyond_int32_is_left_out_with_a_warning(tmp_path: Path, big: int):
    """A ``.vtp`` holds its part number as Int32: ``PartFluid_3000000000.vtk`` crashed
    ``run`` with numpy's OverflowError, ``Part_99999999999999999999.bi4`` ``info`` (a
    ``len()`` over 2^63) before; DualSPHysics numbers its parts with a C int."""
    from dsph_post.errors import InputError

    run = _tiny_run(tmp_path / "run", [0, 1, big])
    rd = discover(run)
    assert [p.number for p in rd.parts] == [0, 1]
    assert any(
        f"PartFluid_{big}.vtk: the file name's part number {big} is beyond 2147483647" in w
        for w in rd.warnings
    ), rd.warnings
    with pytest.raises(InputError, match="is beyond 2147483647"):
        discover(run / f"PartFluid_{big}.vtk")


def test_gaps_are_the_missing_numbers_as_a_sequence(tmp_path: Path):
    rd = discover(_tiny_run(tmp_path / "run", [3, 5, 6, 10]))
    assert rd.gaps == [4, 7, 8, 9]
    assert list(rd.gaps) == [4, 7, 8, 9] and len(rd.gaps) == 4
    assert 8 in rd.gaps and 5 not in rd.gaps and 11 not in rd.gaps
    assert rd.gaps[0] == 4 and rd.gaps[-1] == 9 and rd.gaps[2] == 8
    assert "4 part(s) missing from the numbering: 4, 7-9" in rd.warnings


def test_number_ranges_against_a_list():
    from dsph_post.io.discover import NumberRanges

    numbers = [2, 3, 4, 9, 11, 12]
    ranges = NumberRanges([(2, 4), (9, 9), (11, 12)])
    assert list(ranges) == numbers and ranges == numbers and len(ranges) == len(numbers)
    assert [ranges[i] for i in range(-6, 6)] == numbers + numbers
    assert ranges != [2, 3, 4, 9, 11] and ranges != numbers[::-1]
    with pytest.raises(IndexError):
        ranges[6]
    assert not NumberRanges([]) and NumberRanges([]) == []
    huge = NumberRanges([(0, 10**15)])
    start = time.perf_counter()
    assert len(huge) == 10**15 + 1 and huge[-1] == 10**15 and 10**14 in huge
    assert time.perf_counter() - start < 0.1


class ToyFormat:
    """A part format discovery has never heard of: ``Toy_NNNN.toy``, one particle per line."""

    name = "toy"
    suffixes = (".toy",)
    rank = 3
    example = "Toy_XXXX.toy"
    no_particles = "toy files without particles"
    stores_constants = False

    def sniff(self, head: bytes) -> bool:
        return head.startswith(b"TOY")

    def holds_particles(self, path: Path) -> bool:
        return path.read_bytes().count(b"\n") > 1

    def peek(self, path: Path):
        from dsph_post.io.formats import PartPeek

        return PartPeek(time=float(path.read_text().split()[1]), part=None, n=None)

    def count(self, path: Path) -> int:
        return path.read_bytes().count(b"\n") - 1

    def read(self, path: Path):
        import numpy as np

        from dsph_post.frame import RawPart

        rows = np.loadtxt(path, skiprows=1, ndmin=2)
        arrays = {
            "idp": rows[:, 0].astype(np.uint32),
            "pos": rows[:, 1:4],
            "vel": np.zeros((len(rows), 3)),
            "rho": np.full(len(rows), 1000.0),
            "press": np.zeros(len(rows)),
            "mass": np.full(len(rows), 0.01),
            "type": np.full(len(rows), 3, dtype=np.uint8),  # fluid
        }
        return RawPart(path, arrays, time=self.peek(path).time, fmt=self.name)


def test_discovery_reads_a_format_it_has_no_code_for(tmp_path: Path, monkeypatch):
    """Issue 25, item 5: discovery iterates the format objects; a new one needs no branch."""
    import dsph_post.io as io
    import dsph_post.io.discover as discovering

    formats = io.part_formats() + (ToyFormat(),)
    monkeypatch.setattr(io, "part_formats", lambda: formats)
    monkeypatch.setattr(discovering, "part_formats", lambda: formats)
    run = tmp_path / "toys"
    run.mkdir()
    for n, t in ((0, 0.0), (1, 0.5), (3, 1.5)):
        (run / f"Toy_{n:04d}.toy").write_text(f"TOY {t}\n0 0 0 0\n1 0.1 0 0\n")
    (run / "Empty_0000.toy").write_text("TOY 0\n")
    rd = discover(run)
    assert rd.fmt == "toy" and [p.number for p in rd.parts] == [0, 1, 3]
    assert [p.time for p in rd.parts] == [0.0, 0.5, 1.5]
    assert rd.time_sources() == "file (3)"
    assert [(s.label, s.note) for s in rd.not_parts] == [
        ("toys/Empty*.toy", "toy files without particles")
    ]
    assert "1 part(s) missing from the numbering: 2" in rd.warnings
    frame = rd.load(rd.parts[2])
    assert frame.n == 2 and frame.time == 1.5 and frame.pos[1, 0] == 0.1
    empty = tmp_path / "nothing"
    empty.mkdir()
    with pytest.raises(InputError, match=r"\(Part_XXXX\.bi4, \*_XXXX\.vtk, \*_XXXX\.csv, Toy_XXXX"):
        discover(empty)
