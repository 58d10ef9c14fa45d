"""Odd files in a run directory, and one message per failure (issue 13).

A folder or FIFO named like a part was skipped without a word (a FIFO opened would block
the batch); a damaged part's message was printed twice, as a failure and as a warning.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest
from test_output_folder import CASE, invoke

from dsph_post.errors import InputError
from dsph_post.io.discover import discover


@pytest.fixture()
def odd_run(run2d: Path, tmp_path: Path) -> Path:
    dst = tmp_path / f"{CASE}_out"
    (dst / "data").mkdir(parents=True)
    shutil.copy(run2d / f"{CASE}.xml", dst)
    for k in range(3):
        shutil.copy(run2d / "data" / f"Part_{k:04d}.bi4", dst / "data")
    part = dst / "data" / "Part_0001.bi4"
    part.write_bytes(part.read_bytes()[:5000])
    (dst / "data" / "Part_0005.bi4").mkdir()
    os.mkfifo(dst / "data" / "Part_0006.bi4")
    return dst


def test_non_regular_files_named_like_parts_are_named(odd_run: Path):
    run = discover(odd_run)
    assert [p.number for p in run.parts] == [0, 1, 2]
    data = odd_run / "data"
    assert f"{data / 'Part_0005.bi4'}: named like a part but a folder, left out" in run.warnings
    fifo = f"{data / 'Part_0006.bi4'}: named like a part but a FIFO (named pipe), left out"
    assert fifo in run.warnings
    with pytest.raises(InputError, match="a FIFO"):
        discover(data / "Part_0006.bi4")


def test_a_failed_part_is_reported_once(odd_run: Path, tmp_path: Path):
    res = invoke("run", odd_run, "-o", tmp_path / "out", "--stages", "discontinuities")
    assert res.exit_code == 1, res.output
    lines = [line for line in res.output.splitlines() if "Part_0001.bi4" in line]
    assert len(lines) == 1, res.output
    assert lines[0].startswith("dsph-post: part 0001 failed: ")
    assert "truncated" in lines[0]
    # a damaged part that is not selected is not a failure: discovery reads only its header
    # values (one read per part, issue 11), so damage in its particle data shows only when
    # it is processed; damage discovery does see is a warning, never a second message
    res = invoke("run", odd_run, "-o", tmp_path / "other", "--parts", "0", "--stages", "neighbours")
    assert res.exit_code == 0, res.output
    lines = [line for line in res.output.splitlines() if "Part_0001.bi4" in line]
    assert len(lines) <= 1 and all(x.startswith("dsph-post: warning: ") for x in lines), res.output
