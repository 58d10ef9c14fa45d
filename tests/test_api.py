"""The notebook API (dsph_post/api.py): one-call opening, and results equal to the batch's.

``dp.analyse`` of a part must equal the same part of ``dp.run`` bit for bit: every stage
array against the part's .vtp, every statistic against the manifest's summary row. Checked
on sample_data/ and on the real v5.0 and v5.4 runs. The bi4 read count (each part parsed
once per run without ``movement``) is counted here too.
"""

from __future__ import annotations

import json
import math
import shutil
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

import dsph_post as dp
from dsph_post.batch.records import json_safe as _json_safe
from dsph_post.cli import main
from dsph_post.io import bi4

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "sample_data" / "CaseSloshing_out"
#: Stages up to coherent (everything but movement, which also reads the next part).
NO_MOVEMENT = ["discontinuities", "coherent"]


def _rows_equal(analysed: dict, stored: dict) -> None:
    """The summary row of ``dp.analyse`` equals the manifest's, bit for bit (not seconds)."""
    mine = json.loads(json.dumps(_json_safe(analysed)))
    keys = {k for k in set(mine) | set(stored) if not k.startswith("seconds_")}
    assert keys, "no statistics compared"
    for key in sorted(keys):
        assert mine.get(key) == stored.get(key), key


def _same_as_batch(res: dp.Analysis, out: Path) -> None:
    folder = dp.open_output(out)
    record = folder.record(res.part.number)
    _rows_equal(res.row, record["summary"])
    stored = folder.arrays(res.part.number)
    assert res.arrays, "no stage arrays compared"
    for name, values in res.arrays.items():
        got = stored[name]
        want = values.astype(np.uint8) if values.dtype == bool else values
        assert got.dtype == want.dtype, name
        np.testing.assert_array_equal(got, want, err_msg=name)
    np.testing.assert_array_equal(stored["Idp"], res.part.idp)
    np.testing.assert_array_equal(stored["Pos"], res.part.pos.astype(stored["Pos"].dtype))


def test_open_run_describes_the_run_like_info():
    run = dp.open_run(SAMPLE)
    assert run.parts == list(range(10))
    assert run.times[0] == 0.0 and np.all(np.diff(run.times) > 0)
    assert run.series[0] == "data/Part*.bi4"
    assert run.constants.dp == 0.004
    text = CliRunner().invoke(main, ["info", str(SAMPLE)], catch_exceptions=False).output
    assert repr(run) + "\n" == text
    assert "parts       10: 0000 .. 0009" in repr(run)


def test_read_gives_a_frame_with_its_constants_and_a_dataframe():
    part = dp.read(SAMPLE / "data" / "Part_0003.bi4")
    assert part.number == 3 and part.constants.h > 0
    assert np.all(np.diff(part.idp) > 0)
    df = part.to_pandas()
    assert df.index.name == "Idp"
    np.testing.assert_array_equal(df.index.to_numpy(), part.idp)
    np.testing.assert_array_equal(df["Pos.z"].to_numpy(), part.pos[:, 2])
    np.testing.assert_array_equal(df["Rhop"].to_numpy(), part.rho)
    assert df.attrs["constants"] is part.constants and df.attrs["part"] == 3
    # a folder needs the part number
    with pytest.raises(dp.SettingsError, match="holds 10 parts"):
        dp.read(SAMPLE)
    assert dp.read(SAMPLE, part=3).time == part.time


def test_options_are_the_settings_sections_with_their_messages():
    part = dp.open_run(SAMPLE).frame(0)
    with pytest.raises(dp.SettingsError, match=r"unknown key coherent\.cc"):
        dp.analyse(part, stages=["coherent"], coherent={"cc": 1.0})
    with pytest.raises(dp.SettingsError, match=r"unknown section \[coherentt\]"):
        dp.analyse(part, stages=["coherent"], coherentt={"c": 1.0})
    with pytest.raises(dp.SettingsError, match="discontinuities.q must be a number"):
        dp.analyse(part, stages=["discontinuities"], discontinuities={"q": "x"})
    with pytest.raises(dp.SettingsError, match=r"\[input\] is a section of the batch"):
        dp.analyse(part, stages=["neighbours"], input={"source": "bi4"})
    with pytest.raises(dp.SettingsError, match="unknown stage or array 'nope'"):
        dp.analyse(part, stages=["nope"])


def test_analyse_equals_the_batch_on_sample_data(tmp_path: Path):
    """Every stage (movement too: a run's part gets the run's timeline), one option changed."""
    options = {"discontinuities": {"q": 0.05}}
    out = tmp_path / "out"
    dp.run(SAMPLE, out, parts="4", **options)
    res = dp.analyse(dp.open_run(SAMPLE), part=4, **options)
    assert res.stages[-1] == "movement" and math.isfinite(res.stats["movement_dt"])
    _same_as_batch(res, out)
    table = dp.open_output(out).table(4, "flagged")
    assert len(table) == res.stats["n_disc"]
    summary = dp.open_output(out).summary()
    assert list(summary["part"]) == [4] and summary["status"][0] == "done"
    df = res.to_pandas(inputs=True)
    assert df.index.name == "Idp" and "disc_count" in df and "Rhop" in df


def test_a_lone_part_leaves_movement_uncomputed_with_a_note():
    res = dp.analyse(SAMPLE / "data" / "Part_0003.bi4", stages=["movement"])
    assert any("movement not computed" in n for n in res.notes)
    assert not math.isfinite(res.stats.get("movement_dt", math.nan))


@pytest.mark.parametrize(
    ("folder", "part", "stages"),
    [
        ("v5.0-CaseOpenFtMove_out", 3, None),
        ("v5.4-CaseSloshingMotion_dp0.004_out", 10, NO_MOVEMENT),
    ],
)
def test_analyse_equals_the_batch_on_real_runs(dsph_data, tmp_path, folder, part, stages):
    out = tmp_path / "out"
    dp.run(dsph_data / folder, out, parts=str(part), stages=stages)
    res = dp.analyse(dp.open_run(dsph_data / folder), stages=stages, part=part)
    _same_as_batch(res, out)


def _count_bi4_reads(monkeypatch) -> Counter:
    counts: Counter = Counter()
    real = bi4.read_jbd

    def counting(path, code=None):
        counts[Path(path).name] += 1
        return real(path, code)

    monkeypatch.setattr(bi4, "read_jbd", counting)
    return counts


def test_each_bi4_part_is_read_once_per_run(monkeypatch, tmp_path: Path):
    run = tmp_path / "CaseSloshing_out"
    shutil.copytree(SAMPLE / "data", run / "data")
    shutil.copy(SAMPLE / "CaseSloshing.xml", run)
    counts = _count_bi4_reads(monkeypatch)
    result = dp.run(run, tmp_path / "out", stages=NO_MOVEMENT)
    assert result.counts()["done"] == 10
    parts = {k: v for k, v in counts.items() if k.startswith("Part_0")}
    assert parts == {f"Part_{k:04d}.bi4": 1 for k in range(10)}
    # Discovery alone parses no part; movement reads each next part once more.
    counts.clear()
    dp.open_run(run)
    assert not counts
    dp.run(run, tmp_path / "out2", parts="3")
    assert counts["Part_0003.bi4"] == 1 and counts["Part_0004.bi4"] == 1


def test_open_output_names_what_is_wrong(tmp_path: Path):
    with pytest.raises(dp.InputError, match="not a directory"):
        dp.open_output(tmp_path / "none")
    with pytest.raises(dp.InputError, match="no manifest.json"):
        dp.open_output(tmp_path)
    (tmp_path / "manifest.json").write_text("{", encoding="utf-8")
    with pytest.raises(dp.InputError, match=r"manifest\.json: unreadable manifest"):
        dp.open_output(tmp_path)
    (tmp_path / "manifest.json").write_text('{"case": "C", "dim": 2, "arrays": {}}')
    with pytest.raises(dp.InputError, match="manifest has no 'parts'"):
        dp.open_output(tmp_path)


def test_a_failed_part_is_listed_apart_and_the_series_still_opens(tmp_path: Path):
    run = tmp_path / "CaseSloshing_out"
    shutil.copytree(SAMPLE / "data", run / "data")
    shutil.copy(SAMPLE / "CaseSloshing.xml", run)
    path = run / "data" / "Part_0002.bi4"
    path.write_bytes(path.read_bytes()[:-100])  # particles cut short: found when read
    result = dp.run(run, tmp_path / "out", parts="1-2", stages=["neighbours"])
    assert result.counts() == {"done": 1, "skipped": 0, "failed": 1}
    folder = dp.open_output(tmp_path / "out")
    assert folder.numbers == [1] and [r["part"] for r in folder.failed] == [2]
    assert folder.check_series() is folder
    with pytest.raises(dp.InputError, match="part 2 is not a finished part.*it failed"):
        folder.arrays(2)
    assert list(folder.summary()["status"]) == ["done", "failed"]
