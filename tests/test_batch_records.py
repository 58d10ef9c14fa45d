"""A part's record, written once per part, and a batch killed outright (issue 27 defect 4).

A fresh batch killed with ``kill -9`` during its second part left part 0's files without
a manifest, and the same command then exited 2 ("holds dsph-post outputs but no
manifest.json"). The manifest is now written when the batch starts and each part's record
as the part is done: the same command keeps part 0 and computes the others.
"""

from __future__ import annotations

import json
import shutil
import signal
import time
from pathlib import Path

import pytest
from test_output_folder import CASE, assert_consistent, invoke, slow_settings, start

from dsph_post.batch.records import RECORDS, PartRecord, RecordLog, load_state, parts_saved

PARTS = 3


@pytest.fixture()
def run3(run2d: Path, tmp_path: Path) -> Path:
    dst = tmp_path / f"{CASE}_out"
    (dst / "data").mkdir(parents=True)
    shutil.copy(run2d / f"{CASE}.xml", dst)
    for k in range(PARTS):
        shutil.copy(run2d / "data" / f"Part_{k:04d}.bi4", dst / "data")
    return dst


@pytest.mark.slow
def test_a_batch_killed_outright_resumes_with_the_same_command(
    run3: Path, tmp_path: Path, monkeypatch
):
    out = tmp_path / "out"
    args = ["run", run3, "-o", out, *slow_settings(monkeypatch)]
    proc = start(args, tmp_path)
    first = out / RECORDS / "0000.json"
    try:
        end = time.monotonic() + 120
        while not first.is_file():
            assert proc.poll() is None, proc.stderr.read()
            assert time.monotonic() < end, "part 0 was not recorded in time"
            time.sleep(0.01)
        proc.send_signal(signal.SIGKILL)  # during part 1 (about 1 s a part)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -signal.SIGKILL
    assert parts_saved(out) == [0]  # the manifest of the start, and part 0's record
    assert json.loads((out / "manifest.json").read_text())["parts"] == []
    res = invoke(*args)
    assert res.exit_code == 0, res.output
    assert f"{PARTS - 1} part(s) processed, 1 unchanged, 0 failed" in res.output
    assert_consistent(out, list(range(PARTS)))
    assert not (out / RECORDS).exists()


def test_records_left_by_a_killed_batch_are_read_with_its_manifest(tmp_path: Path):
    """load_state: the manifest's parts, replaced or added to by the record files (a file
    that is not a record, half-written or foreign, is left out)."""
    out = tmp_path
    (out / "manifest.json").write_text(
        json.dumps(
            {
                "version": "x",
                "parts": [{"part": 0, "status": "done", "time": 0.0, "summary": {}, "outputs": {}}],
            }
        )
    )
    log = RecordLog(out)
    one = PartRecord(part=1, time=0.1, status="done", inputs={}, worker={}, vtp="vtp/a.vtp")
    again = PartRecord(part=0, time=0.0, status="failed", inputs={}, worker={}, error="bad")
    log.write(one)
    log.write(again)
    (out / RECORDS / "0007.json").write_text('{"part": 7, "stat')  # cut by a kill
    (out / RECORDS / "notes.txt").write_text("x")
    state = load_state(out)
    assert [(p["part"], p["status"]) for p in state["parts"]] == [(0, "failed"), (1, "done")]
    assert PartRecord.from_dict(state["parts"][1]) == one
    assert parts_saved(out) == [1]
    log.clear()  # its own files only: a user's note in the folder stays, and the folder
    assert [p.name for p in (out / RECORDS).iterdir()] == ["notes.txt"]
    assert load_state(out)["parts"] == [
        {"part": 0, "status": "done", "time": 0.0, "summary": {}, "outputs": {}}
    ]
