"""The folder after an input part is deleted (stale results), and what the sweep may remove."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pandas as pd
import pytest
from click.testing import CliRunner

from dsph_post.batch.folder import GONE_NOTE
from dsph_post.cli import main

CASE = "CaseOpenFtMove"
STAGES = "discontinuities"  # fast; the folder's rules are the same for every stage


def invoke(*args):
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


@pytest.fixture()
def run3(run2d: Path, tmp_path: Path) -> Path:
    dst = tmp_path / f"{CASE}_out"
    (dst / "data").mkdir(parents=True)
    shutil.copy(run2d / f"{CASE}.xml", dst)
    shutil.copy(run2d / "Run.out", dst)
    for k in range(3):
        shutil.copy(run2d / "data" / f"Part_{k:04d}.bi4", dst / "data")
    return dst


def test_a_deleted_input_keeps_its_results_marked_and_force_removes_them(run3, tmp_path):
    out = tmp_path / "out"
    assert invoke("run", run3, "-o", out, "--stages", STAGES).exit_code == 0
    (run3 / "data" / "Part_0002.bi4").unlink()
    res = invoke("run", run3, "-o", out, "--stages", STAGES)
    assert res.exit_code == 0, res.output
    assert "1 part(s) kept from an earlier run whose input is gone: 0002" in res.output
    summary = pd.read_csv(out / "summary.csv")
    assert list(summary["part"]) == [0, 1, 2]
    assert summary.set_index("part").loc[2, "note"] == GONE_NOTE
    assert summary.set_index("part")["note"].isna()[[0, 1]].all()  # only that one is marked
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["inputs_gone"] == [2]
    assert (out / "vtp" / f"{CASE}_0002.vtp").is_file()
    # said again on every run, not only the first
    again = invoke("run", run3, "-o", out, "--stages", STAGES)
    assert "whose input is gone: 0002" in again.output
    # --force: the folder describes the input as it is now, and says what it removed
    res = invoke("run", run3, "-o", out, "--stages", STAGES, "--force")
    assert res.exit_code == 0, res.output
    assert "removed the results of 1 part(s) whose input is gone: 0002" in res.output
    assert list(pd.read_csv(out / "summary.csv")["part"]) == [0, 1]
    assert not (out / "vtp" / f"{CASE}_0002.vtp").exists()
    assert not list((out / "parts").glob(f"{CASE}_0002*"))
    assert "inputs_gone" not in json.loads((out / "manifest.json").read_text())
    assert f"{CASE}_0002" not in (out / f"{CASE}.pvd").read_text()


def test_the_sweep_removes_only_files_dsph_post_wrote(run3, tmp_path):
    out = tmp_path / "out"
    assert invoke("run", run3, "-o", out, "--stages", STAGES, "--parts", "0-1").exit_code == 0
    mine = {
        out / "vtp" / "notes.txt": "mine",
        out / "parts" / "my_table.csv": "a,b\n1,2\n",
        out / "vtp" / "Other_0001.vtp": "another case's file",
        # a live write of a process on another host: not this batch's to remove
        out / "vtp" / f".{CASE}_0001.vtp.~123@elsewhere~abc.tmp": "x",
        out / ".records" / "notes.txt": "mine",
    }
    for path, text in mine.items():
        path.parent.mkdir(exist_ok=True)
        path.write_text(text)
    # a part the tool wrote but no record lists (a batch killed before recording it)
    orphan = out / "vtp" / f"{CASE}_0007.vtp"
    orphan.write_text("orphan")
    res = invoke("run", run3, "-o", out, "--stages", STAGES, "--parts", "2")
    assert res.exit_code == 0, res.output
    assert not orphan.exists()
    for path, text in mine.items():
        assert path.read_text() == text, path
    assert "3 file(s) in vtp/ or parts/ not written by dsph-post left as they are" in res.output
    assert "vtp/notes.txt" in res.output and "parts/my_table.csv" in res.output
    # --force with other settings replaces the results, and still leaves these alone
    settings = tmp_path / "s.toml"
    settings.write_text("[discontinuities]\nlevel = 0.05\n")
    res = invoke("run", run3, "-o", out, "--stages", STAGES, "--settings", settings, "--force")
    assert res.exit_code == 0, res.output
    for path, text in mine.items():
        assert path.read_text() == text, path
    assert sorted(p.name for p in (out / "vtp").glob(f"{CASE}_*.vtp")) == [
        f"{CASE}_{k:04d}.vtp" for k in range(3)
    ]


def test_published_track_sums_an_interrupted_batch_left_are_swept(run3, tmp_path):
    """Found by tests/test_signal_moments.py (a SIGTERM to a -j 2 batch after its first
    .vtp): the sums published for a part still running stayed in parts/, so the resumed
    folder held a file an uninterrupted run's does not, and every run named it as a
    user's file. The sweep now removes them (a batch killed outright leaves them too)."""
    from dsph_post.batch.folder import PUBLISHED_NAME
    from dsph_post.batch.track_order import TrackOrder

    out = tmp_path / "out"
    assert invoke("run", run3, "-o", out, "--stages", STAGES).exit_code == 0
    order = TrackOrder(out, {}, [0, 1])
    published = order.before(1)  # not the next part: its sums are to be published
    assert PUBLISHED_NAME.fullmatch(published.path.name), published.path.name
    left = out / "parts" / published.path.name
    left.write_bytes(b"PK")
    res = invoke("run", run3, "-o", out, "--stages", STAGES)
    assert res.exit_code == 0, res.output
    assert not left.exists()
    assert "not written by dsph-post" not in res.output


def test_only_user_files_in_vtp_is_not_a_folder_of_outputs(run3, tmp_path):
    out = tmp_path / "out"
    (out / "vtp").mkdir(parents=True)
    (out / "vtp" / "notes.txt").write_text("mine")
    res = invoke("run", run3, "-o", out, "--stages", STAGES, "--parts", "0")
    assert res.exit_code == 0, res.output
    assert (out / "vtp" / "notes.txt").read_text() == "mine"


def _cut(path: Path, keep: float = 0.5) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])


def test_damaged_outputs_are_found_recomputed_and_named(run3, tmp_path):
    from dsph_post.batch.intact import vtp_problem

    out = tmp_path / "out"
    assert invoke("run", run3, "-o", out, "--stages", STAGES).exit_code == 0
    fresh = {p.name: p.read_bytes() for p in (out / "vtp").iterdir()}
    assert all(vtp_problem(out / "vtp" / name) == "" for name in fresh)
    vtp = out / "vtp" / f"{CASE}_0001.vtp"
    _cut(vtp)
    table = next((out / "parts").glob(f"{CASE}_0002_*.csv"))
    _cut(table, 0.7)
    sidecar = out / "parts" / f"{CASE}_0000_track.npz"
    data = bytearray(sidecar.read_bytes())
    data[len(data) // 2] ^= 0xFF  # same size, a bit flipped: the zip's CRC sees it
    sidecar.write_bytes(bytes(data))
    _cut(out / "summary.csv")
    (out / f"{CASE}.pvd").write_text("<?xml")
    res = invoke("run", run3, "-o", out, "--stages", STAGES)
    assert res.exit_code == 0, res.output
    assert "Traceback" not in res.output and "allow_pickle" not in res.output
    assert f"part 0001 recomputed: its output vtp/{CASE}_0001.vtp: cut short" in res.output
    assert f"part 0002 recomputed: its output parts/{table.name}:" in res.output
    assert f"part 0000 recomputed: its output parts/{sidecar.name}: not a readable" in res.output
    assert "summary.csv did not match the manifest (damaged?): written again" in res.output
    assert f"{CASE}.pvd did not match the manifest (damaged?): written again" in res.output
    assert "3 part(s) processed, 0 unchanged" in res.output
    assert {p.name: p.read_bytes() for p in (out / "vtp").iterdir()} == fresh
    assert list(pd.read_csv(out / "summary.csv")["part"]) == [0, 1, 2]
    # the next run finds nothing to repair
    res = invoke("run", run3, "-o", out, "--stages", STAGES)
    assert "0 part(s) processed, 3 unchanged" in res.output
    assert "(damaged?)" not in res.output and "recomputed" not in res.output


def _flip_in_compressed_data(vtp: Path) -> None:
    """One bit flipped in the middle of the appended (LZ4-compressed) data, same size."""
    from dsph_post.batch.intact import vtp_problem

    data = bytearray(vtp.read_bytes())
    start = data.index(b'<AppendedData encoding="raw">') + 40
    data[(start + len(data)) // 2] ^= 0x10
    vtp.write_bytes(bytes(data))
    assert vtp_problem(vtp) == "", "the flip keeps the layout (what the CRC is for)"


def test_a_bit_flipped_in_a_vtp_compressed_data_is_found_and_recomputed(run3, tmp_path):
    """Issue 27, defect 9's limit: LZ4 blocks carry no checksum; the record's CRC-32 does."""
    out = tmp_path / "out"
    assert invoke("run", run3, "-o", out, "--stages", STAGES).exit_code == 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert all(len(p["vtp_crc32"]) == 8 for p in manifest["parts"])
    fresh = {p.name: p.read_bytes() for p in (out / "vtp").iterdir()}
    vtp = out / "vtp" / f"{CASE}_0001.vtp"
    _flip_in_compressed_data(vtp)
    res = invoke("run", run3, "-o", out, "--stages", STAGES)
    assert res.exit_code == 0, res.output
    assert f"part 0001 recomputed: its output vtp/{CASE}_0001.vtp: its bytes changed" in res.output
    assert "1 part(s) processed, 2 unchanged" in res.output
    assert {p.name: p.read_bytes() for p in (out / "vtp").iterdir()} == fresh
    # a part not selected with such a flip is dropped, said
    _flip_in_compressed_data(out / "vtp" / f"{CASE}_0002.vtp")
    res = invoke("run", run3, "-o", out, "--stages", STAGES, "--parts", "0")
    assert res.exit_code == 0, res.output
    assert "part 0002 dropped: its output vtp/" in res.output
    res = invoke("run", run3, "-o", out, "--stages", STAGES)
    assert "1 part(s) processed, 2 unchanged" in res.output
    assert {p.name: p.read_bytes() for p in (out / "vtp").iterdir()} == fresh


def test_the_vtp_crc_follows_the_track_arrays_rewrite(run3, tmp_path):
    """A --parts run before the others: the later ones rewrite its track arrays, and CRC."""
    from dsph_post.batch.intact import file_crc32

    out = tmp_path / "out"
    for parts in ("2", "0", "1"):  # part 2's track sums change as 0 and 1 join
        assert invoke("run", run3, "-o", out, "--stages", STAGES, "--parts", parts).exit_code == 0
    manifest = json.loads((out / "manifest.json").read_text())
    for p in manifest["parts"]:
        assert p["vtp_crc32"] == file_crc32(out / p["vtp"]), p["part"]
    res = invoke("run", run3, "-o", out, "--stages", STAGES)
    assert "0 part(s) processed, 3 unchanged" in res.output, res.output


def test_a_damaged_output_of_a_part_not_selected_is_dropped_and_said(run3, tmp_path):
    out = tmp_path / "out"
    assert invoke("run", run3, "-o", out, "--stages", STAGES).exit_code == 0
    _cut(out / "parts" / f"{CASE}_0002_track.npz")
    res = invoke("run", run3, "-o", out, "--stages", STAGES, "--parts", "0")
    assert res.exit_code == 0, res.output
    assert "part 0002 dropped: its output parts/" in res.output
    assert list(pd.read_csv(out / "summary.csv")["part"]) == [0, 1]
    assert not (out / "vtp" / f"{CASE}_0002.vtp").exists()
    res = invoke("run", run3, "-o", out, "--stages", STAGES)
    assert "1 part(s) processed, 2 unchanged" in res.output


def test_a_damaged_record_is_named_and_its_part_computed_again(run3, tmp_path, caplog):
    from dsph_post.batch.records import RECORDS

    out = tmp_path / "out"
    assert invoke("run", run3, "-o", out, "--stages", STAGES, "--parts", "0").exit_code == 0
    (out / RECORDS).mkdir()
    (out / RECORDS / "0001.json").write_text('{"part": 1, "sta')
    res = invoke("run", run3, "-o", out, "--stages", STAGES)
    assert res.exit_code == 0, res.output
    assert "0001.json: a damaged part record, not used" in res.output + caplog.text
    assert "2 part(s) processed, 1 unchanged" in res.output
    assert not (out / RECORDS).exists()


def test_a_signal_lost_in_a_finaliser_still_stops_the_batch(run3, tmp_path, monkeypatch):
    """Python drops an exception raised in ``__del__`` (with a traceback): the batch stops
    at the next part all the same, with the line and exit code of an interrupt."""
    import gc
    import os
    import signal

    import dsph_post.batch.part as part
    from dsph_post.cli import EXIT_SIGINT

    real = part.process_part
    calls = []

    class Finaliser:
        def __del__(self):
            os.kill(os.getpid(), signal.SIGINT)  # its handler runs here, inside __del__
            for _ in range(1000):  # the handler runs between these bytecodes
                pass

    def process_part(*args, **kwargs):
        calls.append(1)
        if len(calls) == 1:
            Finaliser()
            gc.collect()
        return real(*args, **kwargs)

    monkeypatch.setattr(part, "process_part", process_part)
    out = tmp_path / "out"
    res = CliRunner().invoke(main, ["run", str(run3), "-o", str(out), "--stages", STAGES])
    assert res.exit_code == EXIT_SIGINT, res.output
    assert "interrupted (SIGINT): 1 of 3 parts saved; the same command resumes" in res.output
    assert "Traceback" not in res.output
    assert list(pd.read_csv(out / "summary.csv")["part"]) == [0]
    monkeypatch.setattr(part, "process_part", real)
    res = invoke("run", run3, "-o", out, "--stages", STAGES)
    assert res.exit_code == 0 and "2 part(s) processed, 1 unchanged" in res.output


def test_the_periodic_warning_says_the_period_is_ignored_when_it_is(run3, tmp_path):
    """(Not the folder's: a run's warning, item 14.) ``periodic = false`` is said as such."""
    out = tmp_path / "out"
    res = invoke("run", run3, "-o", out, "--stages", STAGES, "--parts", "0")
    assert "neighbours found across it" in res.output
    settings = tmp_path / "s.toml"
    settings.write_text("[neighbours]\nperiodic = false\n")
    res = invoke(
        "run",
        run3,
        "-o",
        tmp_path / "o2",
        "--stages",
        STAGES,
        "--parts",
        "0",
        "--settings",
        settings,
    )
    assert res.exit_code == 0, res.output
    assert "neighbours found across it" not in res.output
    assert "ignored ([neighbours] periodic = false)" in res.output


@pytest.mark.parametrize(("signame", "code"), [("SIGINT", 130), ("SIGTERM", 143)])
def test_a_signal_before_the_batch_starts_gives_one_line_and_its_code(
    run3, tmp_path, monkeypatch, signame, code
):
    """Before ``run`` installs its handlers (reading the settings): not click's 'Aborted!'."""
    import os
    import signal
    import time

    import dsph_post.settings as settings_module

    def load_settings(path=None):
        os.kill(os.getpid(), getattr(signal, signame))
        time.sleep(1)  # the handler runs before this ends
        raise AssertionError("the signal did not stop the command")

    monkeypatch.setattr(settings_module, "load_settings", load_settings)
    before = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    res = CliRunner().invoke(main, ["run", str(run3), "-o", str(tmp_path / "out")])
    assert res.exit_code == code, res.output
    assert res.output.strip() == f"dsph-post: interrupted ({signame})"
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before


def test_a_folder_made_with_a_removed_key_is_this_batch_s():
    """A manifest that still has ``discontinuities.backend`` (removed, it changed no output)
    differs from this batch by nothing; a key that changed is still named."""
    from dsph_post.batch.folder import differences
    from dsph_post.settings import Settings

    settings = Settings()
    stages = ["neighbours", "sequences", "discontinuities"]
    new = {"version": "v", "input": "i", "source_series": "s", "stages": stages}
    new["settings_fingerprint"] = settings.fingerprint(stages)
    old_settings = settings.to_dict()
    old_settings["discontinuities"]["backend"] = "fast"
    old = dict(new, settings=old_settings, settings_fingerprint="0123456789abcdef")
    assert differences(old, new, settings) == []
    old_settings["discontinuities"]["q"] = 0.05
    assert differences(old, new, settings) == ["discontinuities.q 0.05 -> 0.025"]
