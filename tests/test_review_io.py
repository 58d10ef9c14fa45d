"""Adversarial review of the input side and the batch (run directories in odd shapes, bad
constants, manifest skip/resume). Each finding of the review is a test here; all were fixed."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from dsph_post.cli import EXIT_BAD_INPUT, EXIT_PARTS_FAILED, main
from dsph_post.io import bi4, casexml, partvtk, read_frame
from dsph_post.io.discover import discover
from dsph_post.io.vtp import read_vtp

CASE = "CaseOpenFtMove"


def invoke(*args):
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=True)


def assert_clean_error(result, code: int, *needles: str) -> None:
    """Exit ``code``, no traceback, an error line that holds every needle."""
    assert result.exception is None or isinstance(result.exception, SystemExit), repr(
        result.exception
    )
    assert result.exit_code == code, result.output
    assert "Traceback" not in result.output
    errors = [ln for ln in result.output.splitlines() if "error" in ln]
    assert errors, result.output
    for needle in needles:
        assert any(needle in ln for ln in errors), (needle, result.output)


def pvd_entries(out: Path) -> list[tuple[str, str]]:
    text = (out / f"{CASE}.pvd").read_text()
    return re.findall(r'timestep="([^"]*)".*?file="([^"]*)"', text)


def copy_run(run2d: Path, dst: Path, parts=range(3), vtk: bool = False, bi: bool = True) -> Path:
    dst.mkdir(parents=True)
    shutil.copy(run2d / f"{CASE}.xml", dst)
    shutil.copy(run2d / "Run.out", dst)
    if bi:
        (dst / "data").mkdir()
        shutil.copy(run2d / "data" / "Part_Head.ibi4", dst / "data")
    if vtk:
        (dst / "particles").mkdir()
    for k in parts:
        if bi:
            shutil.copy(run2d / "data" / f"Part_{k:04d}.bi4", dst / "data")
        if vtk:
            shutil.copy(run2d / "particles" / f"PartFluid_{k:04d}.vtk", dst / "particles")
    for p in dst.rglob("*"):
        p.chmod(0o755 if p.is_dir() else 0o644)
    return dst


def edit_constant(xml: Path, tag: str, value: str) -> None:
    text = xml.read_text()
    new = re.sub(rf'(<{tag} value=")[^"]*(")', rf"\g<1>{value}\g<2>", text)
    assert new != text
    xml.write_text(new)


# --------------------------------------------------------------------------------------
# What works (verified)
# --------------------------------------------------------------------------------------


def test_gaps_directory_parts_and_symlinks(run2d: Path, tmp_path: Path):
    run = copy_run(run2d, tmp_path / "run", parts=[0, 1, 3])
    (run / "data" / "Part_0002.bi4").mkdir()  # a part "file" that is a directory
    (run / "data" / "Part_0004.bi4").symlink_to(run2d / "data" / "Part_0004.bi4")
    rd = discover(run)
    assert [p.number for p in rd.parts] == [0, 1, 3, 4]
    assert rd.gaps == [2]
    assert any("missing from the numbering: 2" in w for w in rd.warnings)


def test_output_inside_a_data_folder_or_onto_a_file_is_refused(run2d: Path, tmp_path: Path):
    run = copy_run(run2d, tmp_path / "run", parts=[0])
    assert_clean_error(invoke("run", run, "-o", run / "data"), EXIT_BAD_INPUT, "holds input files")
    (tmp_path / "afile").write_text("x")
    assert_clean_error(invoke("run", run, "-o", tmp_path / "afile"), EXIT_BAD_INPUT, "afile")


def test_corrupt_part_fails_alone_and_inputs_stay_untouched(run2d: Path, tmp_path: Path):
    run = copy_run(run2d, tmp_path / "run", parts=range(3))
    bad = run / "data" / "Part_0001.bi4"
    bad.write_bytes(bad.read_bytes()[:100_000])
    before = {p: p.read_bytes() for p in run.rglob("*") if p.is_file()}
    res = invoke("run", run, "-o", tmp_path / "out")
    assert res.exit_code == EXIT_PARTS_FAILED, res.output
    assert "Part_0001.bi4" in res.output and "truncated" in res.output
    assert [f for _, f in pvd_entries(tmp_path / "out")] == [
        f"vtp/{CASE}_0000.vtp",
        f"vtp/{CASE}_0002.vtp",
    ]
    assert {p: p.read_bytes() for p in run.rglob("*") if p.is_file()} == before


def test_vtp_has_every_array_and_the_bi4_time(run2d: Path, tmp_path: Path):
    run = copy_run(run2d, tmp_path / "run", parts=[1], vtk=True)
    res = invoke("run", run, "-o", tmp_path / "out")
    assert res.exit_code == 0, res.output
    _, arrays, fields = read_vtp(tmp_path / "out" / "vtp" / f"{CASE}_0001.vtp")
    for name in (
        "Idp",
        "Vel",
        "Rhop",
        "Press",
        "Mass",
        "Type",
        "Mk",
        "seq_len",
        "disc_count",
        "disc_first",
        "disc_sigma",
        "disc_threshold",
        "disc_status",
    ):
        assert name in arrays
    t = bi4.read(run / "data" / "Part_0001.bi4").time
    assert fields["TimeValue"][0] == t
    assert float(pvd_entries(tmp_path / "out")[0][0]) == t


# --------------------------------------------------------------------------------------
# Bad constants: a traceback / exit 1 instead of a one-line message and exit 2
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("tag,value", [("b", "-549360"), ("rhop0", "0")])
def test_negative_b_or_zero_rho0_is_a_clean_error(run2d, tmp_path, tag, value):
    run = copy_run(run2d, tmp_path / "run", parts=[0])
    edit_constant(run / f"{CASE}.xml", tag, value)
    assert_clean_error(invoke("info", run), EXIT_BAD_INPUT, f"{CASE}.xml", tag)


def test_zero_h_names_the_case_file(run2d, tmp_path):
    run = copy_run(run2d, tmp_path / "run", parts=[0])
    edit_constant(run / f"{CASE}.xml", "h", "0")
    assert_clean_error(invoke("info", run), EXIT_BAD_INPUT, f"{CASE}.xml", "h")


def test_zero_massfluid_names_the_case_file(run2d, tmp_path):
    run = copy_run(run2d, tmp_path / "run", parts=[0, 1])
    edit_constant(run / f"{CASE}.xml", "massfluid", "0")
    assert_clean_error(
        invoke("run", run, "-o", tmp_path / "out"), EXIT_BAD_INPUT, f"{CASE}.xml", "massfluid"
    )


def test_binary_settings_file_is_a_clean_error(run2d, tmp_path):
    run = copy_run(run2d, tmp_path / "run", parts=[0])
    bad = tmp_path / "s.toml"
    bad.write_bytes(b"\xff\xfe\x00garbage")
    assert_clean_error(
        invoke("run", run, "-o", tmp_path / "out", "--settings", bad), EXIT_BAD_INPUT, "s.toml"
    )


def test_non_object_manifest_is_ignored_or_a_clean_error(run2d, tmp_path):
    run = copy_run(run2d, tmp_path / "run", parts=[0])
    out = tmp_path / "out"
    out.mkdir()
    (out / "manifest.json").write_text("[1, 2]")
    res = invoke("run", run, "-o", out)
    assert "Traceback" not in res.output and not isinstance(res.exception, AttributeError)
    assert res.exit_code in (0, EXIT_BAD_INPUT), res.output


def test_a_batch_where_every_part_fails_exits_2(run2d, tmp_path):
    run = copy_run(run2d, tmp_path / "run", parts=[0, 1])
    for k in (0, 1):
        f = run / "data" / f"Part_{k:04d}.bi4"
        f.write_bytes(f.read_bytes()[:5000])
    res = invoke("run", run, "-o", tmp_path / "out")
    assert res.exit_code == EXIT_BAD_INPUT, res.output


# --------------------------------------------------------------------------------------
# Which series, merge by Idp
# --------------------------------------------------------------------------------------


def _partall_and_rich_partfluid(run2d: Path, dst: Path, extra_in_partall: bool) -> Path:
    run = copy_run(run2d, dst, parts=[0, 1], bi=False)
    (run / "particles").mkdir()
    c = casexml.read_case_xml(run / f"{CASE}.xml")
    for k in (0, 1):
        full = read_frame(run2d / "data" / f"Part_{k:04d}.bi4", c)
        names = ["Idp", "Vel", "Rhop", "Type", "Mk"]
        if extra_in_partall:  # an array only PartAll has
            full.extra["Shift"] = np.zeros((full.n, 3), dtype=np.float32)
            names.insert(3, "Shift")
        partvtk.write_partvtk(run / "particles" / f"PartAll_{k:04d}.vtk", full, arrays=names)
        fluid = read_frame(run2d / "particles" / f"PartFluid_{k:04d}.vtk", c)
        for name in ("Ace", "Vor", "Extra1", "Extra2"):
            fluid.extra[name] = np.zeros((fluid.n, 3), dtype=np.float32)
        fluid.extra["Vol"] = np.zeros(fluid.n, dtype=np.float32)
        partvtk.write_partvtk(run / "particles" / f"PartFluid_{k:04d}.vtk", fluid)
    return run


def test_partall_is_primary_over_a_larger_partfluid(run2d, tmp_path):
    run = _partall_and_rich_partfluid(run2d, tmp_path / "run", extra_in_partall=False)
    rd = discover(run)
    assert rd.primary.prefix == "PartAll", rd.primary.label


def test_source_partfluid_with_a_partall_secondary(run2d, tmp_path):
    run = _partall_and_rich_partfluid(run2d, tmp_path / "run", extra_in_partall=True)
    res = invoke("run", run, "-o", tmp_path / "out", "--source", "PartFluid")
    assert res.exit_code == 0, res.output


def test_part_file_holding_another_part_is_caught(run2d, tmp_path):
    run = copy_run(run2d, tmp_path / "run", parts=[0, 1, 2])
    shutil.copy(run2d / "data" / "Part_0001.bi4", run / "data" / "Part_0003.bi4")
    res = invoke("run", run, "-o", tmp_path / "out")
    out = tmp_path / "out"
    times = [float(t) for t, _ in pvd_entries(out)] if (out / f"{CASE}.pvd").exists() else []
    flagged = "Part_0003" in res.output and res.exit_code != 0
    assert flagged or times == sorted(set(times)), (times, res.output)


def test_csv_time_reported_by_info_is_the_time_used(allvars, run2d, tmp_path):
    run = tmp_path / "csv"
    run.mkdir()
    shutil.copy(run2d / f"{CASE}.xml", run)
    shutil.copy(allvars / "csvFull_0050.csv", run / "PartAll_0050.csv")
    res = invoke("run", run, "-o", tmp_path / "out")
    assert res.exit_code == 0, res.output
    assert pvd_entries(tmp_path / "out")[0][0] == "0.500056"


def test_info_on_csv_reports_the_file_time(allvars, run2d, tmp_path):
    run = tmp_path / "csv"
    run.mkdir()
    shutil.copy(run2d / f"{CASE}.xml", run)
    shutil.copy(allvars / "csvFull_0050.csv", run / "PartAll_0050.csv")
    res = invoke("info", run)
    assert res.exit_code == 0, res.output
    assert "TimeOut" not in res.output and "0.500056" in res.output


# --------------------------------------------------------------------------------------
# Manifest skip / resume
# --------------------------------------------------------------------------------------


def test_rerun_after_turning_vtp_on_writes_the_vtp(run2d, tmp_path):
    run = copy_run(run2d, tmp_path / "run", parts=[0, 1])
    off = tmp_path / "off.toml"
    off.write_text("[output]\nvtp = false\n")
    assert invoke("run", run, "-o", tmp_path / "out", "--settings", off).exit_code == 0
    assert not (tmp_path / "out" / f"{CASE}.pvd").exists()
    # other settings: refused, then replaced with --force
    assert_clean_error(invoke("run", run, "-o", tmp_path / "out"), EXIT_BAD_INPUT, "output.vtp")
    assert invoke("run", run, "-o", tmp_path / "out", "--force").exit_code == 0
    assert len(pvd_entries(tmp_path / "out")) == 2


def test_force_one_part_keeps_the_others_in_the_series(run2d, tmp_path):
    run = copy_run(run2d, tmp_path / "run", parts=range(3))
    out = tmp_path / "out"
    assert invoke("run", run, "-o", out).exit_code == 0
    assert invoke("run", run, "-o", out, "--parts", "1", "--force").exit_code == 0
    assert len(pvd_entries(out)) == 3


def test_rerun_after_run_out_appears_updates_the_times(run2d, tmp_path):
    run = copy_run(run2d, tmp_path / "run", parts=[0, 1], vtk=True, bi=False)
    (run / "Run.out").unlink()
    out = tmp_path / "out"
    assert invoke("run", run, "-o", out).exit_code == 0
    assert pvd_entries(out)[1][0] == "0.01"
    shutil.copy(run2d / "Run.out", run)
    assert invoke("run", run, "-o", out).exit_code == 0
    assert pvd_entries(out)[1][0] == "0.010019"


def test_unknown_times_never_reach_the_pvd_as_nan_or_none(run2d, tmp_path):
    run = tmp_path / "nt"
    (run / "particles").mkdir(parents=True)
    shutil.copy(run2d / "data" / "Part_Head.ibi4", run)
    for k in (0, 1):
        shutil.copy(run2d / "particles" / f"PartFluid_{k:04d}.vtk", run / "particles")
    out = tmp_path / "out"
    assert invoke("run", run / "particles", "-o", out).exit_code == 0
    assert invoke("run", run / "particles", "-o", out, "--parts", "1").exit_code == 0
    for t, _ in pvd_entries(out):
        assert t not in ("nan", "None")


def test_fluid_only_warning_survives_a_rerun(run2d, tmp_path):
    run = copy_run(run2d, tmp_path / "run", parts=[0], vtk=True, bi=False)
    out = tmp_path / "out"
    assert "fluid-only" in invoke("run", run, "-o", out).output
    res = invoke("run", run, "-o", out)
    assert "fluid-only" in res.output
    assert any(
        "fluid-only" in w for w in json.loads((out / "manifest.json").read_text())["warnings"]
    )


def test_a_broken_symlink_part_is_named(run2d, tmp_path):
    run = copy_run(run2d, tmp_path / "run", parts=[0])
    (run / "data" / "Part_0001.bi4").symlink_to(tmp_path / "gone.bi4")
    rd = discover(run)
    assert [p.number for p in rd.parts] == [0]
    assert any("Part_0001.bi4: a broken symbolic link" in w for w in rd.warnings)
