"""Every number a user sets is checked where it is read, naming the key and where it was set.

Issue 27, defect 7: a 400-digit integer gave an OverflowError traceback; ``hist_max = inf``
a ValueError traceback after computing; ``alpha = nan`` was refused only at run time,
naming neither key nor file; ``split_height = nan|inf`` and ``c = inf`` were accepted.
Defect 3: ``[movement] bins`` was unbounded (1e9 was OOM-killed at 22.5 GB; 1e6 wrote
150 MB of CSV a part). The API: ``run.frame("1")`` and ``dp.run(parts=3)`` gave confusing
errors, ``dp.run(out="")`` wrote into the current directory.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

import dsph_post as dp
from dsph_post.errors import SettingsError
from dsph_post.settings import load_settings
from dsph_post.sph.neighbours import default_memory_limit

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "sample_data" / "CaseSloshing_out"
HUGE = "1" + "0" * 400


def refused(tmp_path: Path, text: str) -> str:
    """The message of the SettingsError ``text`` as a settings file gives."""
    path = tmp_path / "my settings.toml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(SettingsError) as info:
        load_settings(path)
    msg = str(info.value)
    assert msg.startswith(f"{path}: "), msg
    return msg


@pytest.mark.parametrize(
    ("text", "key", "why"),
    [
        (f"[movement]\nhist_max = {HUGE}", "movement.hist_max", "beyond the range of a float"),
        (f"[movement]\nbins = {HUGE}", "movement.bins", "beyond the range of a 64-bit integer"),
        (f"[coherent]\nmax_iter = -{HUGE}", "coherent.max_iter", "64-bit integer"),
        ("[movement]\nhist_max = inf", "movement.hist_max", "must be a finite number, got inf"),
        ("[movement]\nalpha = nan", "movement.alpha", "must be a finite number, got nan"),
        ("[movement]\nsplit_height = nan", "movement.split_height", "finite number, got nan"),
        ("[movement]\nsplit_height = -inf", "movement.split_height", "finite number, got -inf"),
        ("[coherent]\nc = inf", "coherent.c", "must be a finite number, got inf"),
        ("[discontinuities]\nq = nan", "discontinuities.q", "finite number, got nan"),
        ("[neighbours]\nmemory_limit_gib = inf", "neighbours.memory_limit_gib", "finite"),
        ("[movement]\nbins = 1000000", "movement.bins", "in [1, 10000], got 1000000"),
        ("[movement]\nbins = 0", "movement.bins", "in [1, 10000], got 0"),
        ("[movement]\nalpha = 1e300", "movement.alpha", "<= 1000, got 1e+300"),
        ("[coherent]\nmax_iter = 1000000000", "coherent.max_iter", "in [1, 10000]"),
        ("[run]\njobs = 100000000", "run.jobs", "in [1, 1024]"),
        (
            "[neighbours]\nchunk_entries = 9007199254740993",
            "neighbours.chunk_entries",
            "in [0, 9.0072e+15]",
        ),
        ('[input]\ncase = "a\\u0000b"', "input.case", "NUL"),
        ("[movement]\nbins = 4.5", "movement.bins", "whole number, got 4.5"),
        ("[movement]\nalpha = [1, 2]", "movement.alpha", "a number, got an array"),
        ("[movement]\nhist_max = 5e-324", "movement.hist_max", ">= 1e-30, got 5e-324"),
        ("[discontinuities]\nq = 5e-324", "discontinuities.q", "in [1e-12, 1), got 5e-324"),
        (f'[output]\ncompressor = "{"x" * 5000}"', "output.compressor", "got 'xxxx"),
    ],
)
def test_a_number_no_computation_can_use_is_refused_naming_key_and_file(
    tmp_path: Path, text: str, key: str, why: str
):
    msg = refused(tmp_path, text)
    assert key in msg and why in msg, msg
    assert len(msg) < 300, msg  # a 400-digit number is not printed whole


def test_a_budget_beyond_the_machine_is_refused(tmp_path: Path):
    gib = 2 * default_memory_limit() / 2**30
    msg = refused(tmp_path, f"[neighbours]\nmemory_limit_gib = {gib * 1.5}")
    assert "neighbours.memory_limit_gib" in msg and "this machine's" in msg
    assert load_settings_text(tmp_path, f"[neighbours]\nmemory_limit_gib = {gib / 4}")


def load_settings_text(tmp_path: Path, text: str):
    path = tmp_path / "ok.toml"
    path.write_text(text, encoding="utf-8")
    return load_settings(path)


def test_the_bounds_themselves_are_accepted(tmp_path: Path):
    s = load_settings_text(
        tmp_path,
        "[movement]\nbins = 10000\nalpha = 1000.0\nhist_max = 1e-30\nsplit_height = -1e9\n"
        "[coherent]\nmax_iter = 10000\nc = 1e-300\n[run]\njobs = 1024\n",
    )
    assert s.movement.bins == 10_000 and s.coherent.max_iter == 10_000 and s.run.jobs == 1024


def test_the_api_names_the_key_and_the_call():
    part = dp.open_run(SAMPLE).frame(0)
    with pytest.raises(SettingsError, match=r"^dsph_post: movement\.alpha must be a finite"):
        dp.analyse(part, stages=["movement"], movement={"alpha": float("nan")})
    with pytest.raises(SettingsError, match=r"^dsph_post: movement\.bins must be in \[1, 10000\]"):
        dp.analyse(part, stages=["movement"], movement={"bins": 10**9})


def test_a_part_number_given_as_text_says_so():
    run = dp.open_run(SAMPLE)
    with pytest.raises(SettingsError, match=r"must be a part number \(an int such as 3\), got '1'"):
        run.frame("1")
    with pytest.raises(SettingsError, match="got 1.0"):
        run.frame(1.0)
    assert run.frame(1).number == 1


def test_run_takes_one_part_number_and_refuses_an_empty_out(tmp_path: Path):
    with pytest.raises(SettingsError, match=r"parts must be a selection such as"):
        dp.run(SAMPLE, tmp_path / "o", parts=[3], stages="neighbours")
    # found re-testing: parts=-1 ran parts 0-1 (str(-1) is the selection "-1")
    with pytest.raises(SettingsError, match=r"parts=-1 is not a part number"):
        dp.run(SAMPLE, tmp_path / "o", parts=-1, stages="neighbours")
    here = os.getcwd()
    os.chdir(tmp_path)
    try:
        with pytest.raises(SettingsError, match="out is empty"):
            dp.run(SAMPLE, "", parts="3", stages="neighbours")
    finally:
        os.chdir(here)
    assert list(tmp_path.iterdir()) == []
    result = dp.run(SAMPLE, tmp_path / "o", parts=3, stages="neighbours")
    assert [o.part for o in result.outcomes] == [3]


def test_a_utf8_bom_and_crlf_line_ends_are_a_valid_settings_file(tmp_path: Path):
    path = tmp_path / "windows.toml"
    path.write_bytes(b"\xef\xbb\xbf[movement]\r\nbins = 20\r\n")
    assert load_settings(path).movement.bins == 20
