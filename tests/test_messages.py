"""Messages that said the wrong thing, or nothing (issue 27, defects 13 and 15).

Before: ``-o ''`` wrote the whole result into the current directory (exit 0); an
out-of-memory error printed ``dsph-post: error: `` and nothing else; a full disk named no
file; ``--case DIR`` said "case file not found"; ``synth`` said "use overwrite" for
``--overwrite``; the unknown-stage list repeated names; with ``vtp = false``, ``plot
coherent`` said the part was not in the output, and ``plot movement`` said "run the
movement stage" after it ran with its tables off.
"""

from __future__ import annotations

import errno
import os
from pathlib import Path

import pytest
from click.testing import CliRunner

from dsph_post.cli import EXIT_BAD_INPUT, main
from dsph_post.errors import SettingsError
from dsph_post.io.atomic import atomic_path
from dsph_post.stages import plan

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "sample_data" / "CaseSloshing_out"


def invoke(*args):
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


def test_an_empty_out_is_refused_and_writes_nothing(tmp_path: Path):
    here = os.getcwd()
    os.chdir(tmp_path)
    try:
        res = invoke("run", SAMPLE, "-o", "", "--parts", "0", "--stages", "neighbours")
    finally:
        os.chdir(here)
    assert res.exit_code == EXIT_BAD_INPUT, res.output
    assert "-o/--out is empty" in res.output
    assert list(tmp_path.iterdir()) == []


def test_out_of_memory_says_so_and_what_to_do(monkeypatch, tmp_path: Path):
    import dsph_post.batch as pipeline

    def no_memory(*args, **kwargs):
        raise MemoryError()

    monkeypatch.setattr(pipeline, "run_pipeline", no_memory)
    res = invoke("run", SAMPLE, "-o", tmp_path / "o")
    assert res.exit_code == EXIT_BAD_INPUT
    assert "error: out of memory: lower [neighbours] memory_limit_gib" in res.output


def test_a_full_disk_names_the_file_being_written(tmp_path: Path):
    target = tmp_path / "vtp" / "Case_0003.vtp"
    with pytest.raises(OSError) as info, atomic_path(target) as tmp:
        raise OSError(errno.ENOSPC, "No space left on device")  # as a write() raises it
    assert info.value.errno == errno.ENOSPC and info.value.filename == str(target)
    assert not tmp.exists()
    with pytest.raises(OSError) as info, atomic_path(target) as tmp:
        raise OSError(errno.ENOSPC, "No space left on device", str(tmp))
    assert info.value.filename == str(target)  # not the temporary's name
    assert list(target.parent.iterdir()) == []


def test_a_case_folder_is_named_a_folder(tmp_path: Path):
    res = invoke("info", SAMPLE, "--case", SAMPLE)
    assert res.exit_code == EXIT_BAD_INPUT
    assert "a folder, not a case file: give the case XML or Part_Head.ibi4" in res.output
    assert "(it holds CaseSloshing.xml)" in res.output or "CaseSloshing" in res.output


def test_synth_names_its_own_option(tmp_path: Path):
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "note").write_text("mine")
    res = invoke("synth", "rotation", "-o", tmp_path / "x", "--dp", "0.05", "--parts", "1")
    assert res.exit_code == EXIT_BAD_INPUT
    assert "--overwrite" in res.output


def test_the_unknown_stage_list_names_each_once():
    with pytest.raises(SettingsError) as info:
        plan(["nope"])
    known = str(info.value).split("known: ")[1].rstrip(")").split(", ")
    assert len(known) == len(set(known)) and "coherent" in known and "disc_count" in known


@pytest.mark.slow
def test_plots_say_which_output_was_switched_off(tmp_path: Path):
    settings = tmp_path / "off.toml"
    settings.write_text("[output]\nvtp = false\nflagged_csv = false\n")
    out = tmp_path / "o"
    res = invoke("run", SAMPLE, "-o", out, "--parts", "0-1", "--settings", settings)
    assert res.exit_code == 0, res.output
    coherent = invoke("plot", "coherent", out, "--part", "1")
    assert coherent.exit_code == EXIT_BAD_INPUT
    assert "part 1 has no .vtp ([output] vtp = false)" in coherent.output
    movement = invoke("plot", "movement", out)
    assert movement.exit_code == EXIT_BAD_INPUT
    assert "the movement stage ran but what the plot reads was not written" in movement.output
    assert "flagged_csv = false, vtp = false" in movement.output
