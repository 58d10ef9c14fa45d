"""The small things a user hit: -v/-vv, run --help, --case hint, no-fluid warning, --parts,
ParaView colour maps and the names of the scripts and PNGs."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from click.testing import CliRunner
from test_paraview import _settings, make_output, pvbatch  # noqa: F401 (fixture)

from dsph_post import paraview as pv
from dsph_post.cli import EXIT_BAD_INPUT, main
from dsph_post.errors import SettingsError
from dsph_post.stages import registry

CASE = "CaseOpenFtMove"


def invoke(*args):
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


@pytest.fixture()
def run2(run2d: Path, tmp_path: Path) -> Path:
    dst = tmp_path / f"{CASE}_out"
    (dst / "data").mkdir(parents=True)
    shutil.copy(run2d / f"{CASE}.xml", dst)
    for k in range(2):
        shutil.copy(run2d / "data" / f"Part_{k:04d}.bi4", dst / "data")
    return dst


def test_verbose_levels_show_timings_and_files(run2: Path, tmp_path: Path):
    quiet = invoke("run", run2, "-o", tmp_path / "q", "--parts", "0")
    assert "INFO" not in quiet.output and "DEBUG" not in quiet.output
    one = invoke("-v", "run", run2, "-o", tmp_path / "v", "--parts", "0")
    assert "part 0000 done: read " in one.output and "discontinuities " in one.output
    assert "DEBUG" not in one.output
    two = invoke("-vv", "run", run2, "-o", tmp_path / "vv", "--parts", "0")
    assert f"reading {run2 / 'data' / 'Part_0000.bi4'}" in two.output


def test_run_help_lists_the_stages_and_arrays():
    text = invoke("run", "--help").output
    for stage in registry().values():
        assert stage.name in text
        for array in stage.arrays:
            assert array in text
    assert "docs/outputs.md" in text


def test_missing_constants_suggest_case(allvars: Path, tmp_path: Path):
    folder = tmp_path / "vtk"
    folder.mkdir()
    shutil.copy(allvars / "vtkAll_0050.vtk", folder / "PartAll_0050.vtk")  # no constants in it
    res = invoke("run", folder, "-o", tmp_path / "o")
    assert res.exit_code == EXIT_BAD_INPUT
    assert "--case" in res.output


def test_info_warns_when_the_run_has_no_fluid(run3d: Path):
    res = invoke("info", run3d)
    assert res.exit_code == 0, res.output
    assert "warning     the case has no fluid particles" in res.output


def test_parts_warns_of_absent_parts_and_rejects_a_reversed_range(run2: Path, tmp_path: Path):
    res = invoke("run", run2, "-o", tmp_path / "o", "--parts", "0-3")
    assert res.exit_code == 0, res.output
    assert "--parts 0-3: 2 part(s) not in data/Part*.bi4: 2-3" in res.output
    res = invoke("run", run2, "-o", tmp_path / "o", "--parts", "1-0")
    assert res.exit_code == EXIT_BAD_INPUT
    assert "reversed range" in res.output


def test_scripts_and_pngs_are_named_by_array_and_component(tmp_path: Path):
    out = make_output(tmp_path / "o", dim=3, coherent=True)
    vel = pv.write_view_script(out, array="Vel:X")
    assert vel.name == "view_Tank_Vel_x.py"
    assert _settings(vel)["PNG_PREFIX"] == "Tank_Vel_x"
    mag = pv.write_view_script(out, array="Vel")
    assert mag.name == "view_Tank_Vel_magnitude.py"
    flagged = pv.write_view_script(out, threshold="flagged")
    assert flagged.name == "view_Tank_disc_count_flagged.py"
    assert vel.is_file() and mag.is_file() and flagged.is_file(), "one does not replace another"


@pytest.mark.slow
def test_an_unknown_colour_map_is_rejected(tmp_path: Path, pvbatch):  # noqa: F811
    out = make_output(tmp_path / "o")
    with pytest.raises(
        SettingsError, match=r"unknown colour map 'viridis'.*Viridis \(matplotlib\)"
    ):
        pv.write_view_script(out, colormap="viridis")
    assert not list(out.glob("view_*.py"))
    res = invoke("paraview", out, "--colormap", "NoSuchMap")
    assert res.exit_code == EXIT_BAD_INPUT and "unknown colour map 'NoSuchMap'" in res.output
    ok = pv.write_view_script(out, colormap="Turbo")
    assert _settings(ok)["COLORMAP"] == "Turbo"
