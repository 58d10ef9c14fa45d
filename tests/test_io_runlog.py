"""Run logs: the real Run.out / Run.csv, v5.4-style files with thousands separators, garbage."""

from __future__ import annotations

import pytest

from dsph_post.errors import InputError
from dsph_post.io import bi4, runlog


def test_real_run_out(run2d):
    log = runlog.read_run_out(run2d / "Run.out")
    t = log.table
    assert list(t["part"]) == list(range(101))  # the log lists 0..100, data/ keeps 0..20
    assert t["time"].iloc[0] == 0.0 and t["np"].iloc[0] == 7701
    assert t["time"].iloc[1] == 0.010019 and t["total_steps"].iloc[1] == 110
    assert t["time"].iloc[100] == 1.000023 and t["total_steps"].iloc[100] == 15505
    # Run.csv agrees: PhysicalTime 1.000023, Steps 15505, PartFiles 101
    summary = runlog.read_run_csv(run2d / "Run.csv").values
    assert summary["PhysicalTime"] == t["time"].iloc[100]
    assert summary["Steps"] == t["total_steps"].iloc[100]
    assert summary["PartFiles"] == len(t)


def test_run_out_times_match_bi4_to_printed_precision(run2d):
    times = runlog.part_times(run2d / "Run.out")
    for k in (0, 1, 7, 20):
        raw = bi4.read(run2d / "data" / f"Part_{k:04d}.bi4")
        assert times[k] == pytest.approx(raw.time, abs=5e-7)  # Run.out prints %f


def test_part_times_of_a_directory(run3d):
    times = runlog.part_times(run3d)
    assert times[0] == 0.0 and times[1] == 0.010046
    assert list(times) == sorted(times)


V54_OUT = """\
Part_0000    1,234,567 particles successfully stored

PART       PartTime      TotalSteps    Steps    Time/Sec   Finish time
=========  ============  ============  =======  =========  ===================
Part_0001      0.010000         1,100    1,100   2,345.50  01-01-2024 10:00:00
  Particles out: 12  (total: 12)
Part_0002      0.020000        12,345   11,245      96.20  01-01-2024 10:00:05
"""


def test_thousands_separators_in_run_out(tmp_path):
    p = tmp_path / "Run.out"
    p.write_text(V54_OUT)
    t = runlog.read_run_out(p).table
    assert list(t["part"]) == [0, 1, 2]
    assert t["np"].iloc[0] == 1234567
    assert list(t["total_steps"]) == [0, 1100, 12345]
    assert t["steps"].iloc[2] == 11245
    assert t["run_seconds_per_second"].iloc[1] == 2345.5
    assert t["nout"].iloc[1] == 12 and t["nout_total"].iloc[1] == 12
    assert runlog.part_times(p) == {0: 0.0, 1: 0.01, 2: 0.02}


V54_PARTS = """\
Part;PartTime [s];TotalSteps;Steps;Np;Nout;RunTime [s];
0;0.000000;0;0;1,234,567;0;0.5;
1;0.010000;1,100;1,100;1,234,560;7;12.25;
2;0.020000;12,345;11,245;1,234,550;17;24.0;
"""


def test_runparts_csv_with_thousands_separators(tmp_path):
    p = tmp_path / "RunPARTs.csv"
    p.write_text(V54_PARTS)
    log = runlog.read_runparts_csv(p)
    t = log.table
    assert list(t["np"]) == [1234567, 1234560, 1234550]
    assert list(t["total_steps"]) == [0, 1100, 12345]
    assert list(t["nout"]) == [0, 7, 17]
    assert t["RunTime [s]"].iloc[2] == 24.0
    assert runlog.part_times(tmp_path) == {0: 0.0, 1: 0.01, 2: 0.02}  # RunPARTs.csv preferred


@pytest.mark.parametrize(
    "name, text, message",
    [
        ("Run.out", "hello\nworld\n", "no 'Part_XXXX"),
        ("Run.out", "", "no 'Part_XXXX"),
        ("Run.out", "Part_0001  0.02  10  10\nPart_0002  0.01  20  10\n", "go backwards"),
        ("Run.out", "Part_0001  0.02  10  10\nPart_0001  0.03  20  10\n", "listed twice"),
        ("RunPARTs.csv", "Part;PartTime\n0;0\n1;abc\n", "line 3: time is 'abc'"),
        ("RunPARTs.csv", "Part;PartTime\n0;0;5;6\n", "line 2 has 4 fields"),
        ("RunPARTs.csv", "Foo;Bar\n0;0\n", "no Part and PartTime"),
        ("RunPARTs.csv", "Part;PartTime\n", "no rows"),
        ("RunPARTs.csv", "Part;PartTime\n0.5;0\n", "not an integer"),
        ("Run.csv", "A;B\n1;2\n", "no per-part times"),
    ],
)
def test_garbage(tmp_path, name, text, message):
    p = tmp_path / name
    p.write_text(text)
    with pytest.raises(InputError, match=message) as err:
        runlog.part_times(p)
    assert name in str(err.value)


def test_binary_file_is_refused(tmp_path):
    p = tmp_path / "Run.out"
    p.write_bytes(b"#FileJBD \x00\x01\x02")
    with pytest.raises(InputError, match="binary"):
        runlog.read_run_out(p)


def test_missing_directory_log(tmp_path):
    with pytest.raises(InputError, match="no RunPARTs.csv or Run.out"):
        runlog.part_times(tmp_path)
