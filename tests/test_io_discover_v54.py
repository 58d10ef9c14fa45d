"""Real DualSPHysics v5.4 run directories: logs, non-particle files, secondary-only parts."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import pytest
from click.testing import CliRunner

from dsph_post.cli import EXIT_BAD_INPUT, EXIT_PARTS_FAILED, main
from dsph_post.errors import InputError
from dsph_post.io import jbinary, runlog
from dsph_post.io.discover import discover

SLOSH = "v5.4-CaseSloshingMotion_dp0.004_out"
EXTRAS = "v5.4-CaseDambreakVal2D-extras"
FALSE_WARNINGS = ("no part records", "fields, the header", "WARNING")


def invoke(*args):
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


@pytest.fixture(scope="session")
def slosh(dsph_data: Path) -> Path:
    return dsph_data / SLOSH


@pytest.fixture(scope="session")
def extras(dsph_data: Path) -> Path:
    return dsph_data / EXTRAS


@pytest.fixture()
def combined(slosh: Path, extras: Path, tmp_path: Path) -> Path:
    """The sloshing run directory plus the dam-break's gauge, gauge CSV and PartFluidOut files.

    Built of symbolic links to the real files, so nothing large is copied.
    """
    run = tmp_path / "CaseSloshingMotion_out"
    run.mkdir()
    for item in slosh.iterdir():
        (run / item.name).symlink_to(item)
    for name in ("gauges_vtk", "fluidout_vtk", "GaugesSWL_Swl_x02.csv"):
        (run / name).symlink_to(extras / name)
    return run


def runparts_times(run: Path) -> dict[int, float]:
    return runlog.read_runparts_csv(run / "RunPARTs.csv").part_times()


# --------------------------------------------------------------------------------------
# Run.out and RunPARTs.csv of v5.4
# --------------------------------------------------------------------------------------


def test_v54_run_out_part_table(slosh: Path, extras: Path):
    t = runlog.read_run_out(slosh / "Run.out").table
    assert list(t["part"]) == list(range(101))
    assert t["np"].iloc[0] == 5632  # "Part_0000  5,632 (100.0%) particles successfully stored"
    assert t["time"].iloc[1] == 0.020005 and t["total_steps"].iloc[1] == 522
    assert t["time"].iloc[100] == 2.000015 and t["total_steps"].iloc[100] == 52675
    assert t["np"].iloc[100] == 5632 and t["cells"].iloc[100] == 1496
    exact = runparts_times(slosh)
    for k in range(101):  # Run.out prints 6 decimals of the RunPARTs.csv times
        assert t["time"].iloc[k] == pytest.approx(exact[k], abs=5e-7)
    summary = runlog.read_run_csv(slosh / "Run.csv").values
    assert summary["Steps"] == t["total_steps"].iloc[100]

    dam = runlog.read_run_out(extras / "Run.out").table.set_index("part")
    assert dam.loc[0, "np"] == 5501
    # "00056 ... 5,489 ..." then "Particles out: 12  (total out: 12)  -  Current np: 5,489"
    assert dam.loc[56, "nout"] == 12 and dam.loc[56, "nout_total"] == 12
    assert dam.loc[57, "nout"] == 3 and dam.loc[57, "nout_total"] == 15
    assert dam.loc[56, "np"] == 5489


def test_v54_runparts_csv_with_comment_lines(slosh: Path, extras: Path):
    for run, n in ((slosh, 101), (extras, 76)):
        text = (run / "RunPARTs.csv").read_text()
        assert re.search(r"^# Part:", text, re.M), "the file ends with '#' comment lines"
        t = runlog.read_runparts_csv(run / "RunPARTs.csv").table
        assert list(t["part"]) == list(range(n))
    t = runlog.read_runparts_csv(extras / "RunPARTs.csv").table.set_index("part")
    assert t.loc[56, "nout"] == 12 and t.loc[56, "np"] == 5489  # NpOut, NpSave
    assert t.loc[1, "time"] == 0.02000501033802877


def test_a_bare_number_line_outside_the_part_table_is_not_a_part(tmp_path: Path):
    p = tmp_path / "Run.out"
    p.write_text(
        "Part_0000        10 (100.0%) particles successfully stored\n"
        "00007   1.5\n"  # before the table header: not a part
        "PART   PartTime   TotalSteps   Steps    Particles    Cells        Time/Sec   Finish time\n"
        "00001   0.020005   522   522   5,632   968   161.05  13-12-2026 02:53:18\n"
        "00002   0.040031   1,047   525   5,632   968   181.25  13-12-2026 02:53:38\n"
    )
    t = runlog.read_run_out(p).table
    assert list(t["part"]) == [0, 1, 2]
    assert list(t["total_steps"]) == [0, 522, 1047]


def test_part_motion_ref_is_read_and_written_back(slosh: Path, tmp_path: Path):
    path = slosh / "data" / "PartMotionRef.ibi4"
    root = jbinary.read_jbd(path)
    assert root.appended and root.name == "JPartMotRefBi4"
    head, records = root.items[0], root.items[1:]
    assert head.name == "JPartMotRefBi4" and head.values["MkMovingCount"] == 1
    assert [r.name for r in records] == [f"PART_{k:04d}" for k in range(101)]
    exact = runparts_times(slosh)
    assert all(r.values["TimeStep"] == exact[r.values["Cpart"]] for r in records[:3])
    out = tmp_path / "PartMotionRef.ibi4"
    jbinary.write_jbd(out, root)
    assert out.read_bytes() == path.read_bytes()
    # not a part: the registry says what it is, discovery never makes it a series
    with pytest.raises(InputError, match="JPartMotRefBi4"):
        from dsph_post.io import reader_for

        reader_for(path)


# --------------------------------------------------------------------------------------
# Discovery of a whole run directory
# --------------------------------------------------------------------------------------


def test_times_equal_runparts_for_bi4_and_partvtk(combined: Path):
    exact = runparts_times(combined)
    bi = discover(combined)
    assert bi.fmt == "bi4" and [p.number for p in bi.parts] == list(range(0, 101, 10))
    for p in bi.parts:  # the bi4 TimeStep; RunPARTs.csv prints 16 digits of it
        assert p.time_source == "file"
        assert p.time == pytest.approx(exact[p.number], rel=1e-15, abs=1e-15)
    vtk = discover(combined, source="partvtk")
    assert vtk.primary.label == "particles/PartFluid*.vtk"
    assert [p.number for p in vtk.parts] == list(range(101))
    assert {p.time_source for p in vtk.parts} == {"RunPARTs.csv"}
    assert [p.time for p in vtk.parts] == [exact[k] for k in range(101)]
    assert not [w for w in vtk.warnings if "TimeOut" in w]


def test_non_particle_files_are_listed_not_read(combined: Path):
    run = discover(combined)
    labels = {s.label: s.note for s in run.not_parts}
    assert set(labels) == {
        "gauges_vtk/GaugesSWL_Swl_x02*.vtk",
        "gauges_vtk/GaugesSWL_Swl_z003*.vtk",
        "fluidout_vtk/PartFluidOut*.vtk",
    }
    assert all(s.label not in labels for s in run.series)
    with pytest.raises(InputError, match="not particle parts"):
        discover(combined, source="GaugesSWL_Swl_x02")


def test_a_gauge_series_is_recognised_by_content_too(extras: Path, tmp_path: Path):
    """A gauge VTK renamed to an unknown prefix: no POINT_DATA, so not a series."""
    folder = tmp_path / "probe"
    folder.mkdir()
    for k in (0, 1):
        shutil.copy(
            extras / "gauges_vtk" / f"GaugesSWL_Swl_x02_{k:04d}.vtk", folder / f"Probe_{k:04d}.vtk"
        )
    with pytest.raises(InputError, match=r"found only probe/Probe\*\.vtk \(VTK files with no"):
        discover(folder)


def test_secondary_only_parts_are_named_with_the_option(combined: Path):
    run = discover(combined)
    only = run.secondary_only()
    assert only["particles/PartFluid*.vtk"] == [k for k in range(101) if k % 10]
    note = run.secondary_only_note()
    assert note.startswith("90 part(s) only in particles/PartFluid*.vtk")
    assert "--source partvtk" in note
    assert not [w for w in run.warnings if "missing from the numbering" in w]
    assert discover(combined, source="partvtk").secondary_only_note() == ""


def test_part_selection_warns_and_rejects_reversed(combined: Path):
    run = discover(combined)
    assert [p.number for p in run.select("0-20")] == [0, 10, 20]
    assert any("18 part(s) not in data/Part*.bi4: 1-9, 11-19" in w for w in run.warnings)
    with pytest.raises(InputError, match=r"reversed range \(did you mean 2-7\?\)"):
        run.select("7-2")
    with pytest.raises(InputError, match=r"no part matches --parts 300 \(the run has 11"):
        run.select("300")


# --------------------------------------------------------------------------------------
# The CLI on real v5.4 run directories
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("which", ["slosh", "combined"])
def test_info_on_v54_run_directories(which, request):
    run = request.getfixturevalue(which)
    res = invoke("info", run)
    assert res.exit_code == 0, res.output
    for bad in FALSE_WARNINGS:
        assert bad not in res.output, res.output
    assert "times from file (11)" in res.output
    assert "note        90 part(s) only in particles/PartFluid*.vtk" in res.output
    assert ("not parts   gauges_vtk/GaugesSWL_Swl_x02*.vtk (2)" in res.output) == (
        which == "combined"
    )
    vtk = invoke("info", run, "--source", "partvtk")
    assert vtk.exit_code == 0, vtk.output
    assert "times from RunPARTs.csv (101)" in vtk.output
    assert "TimeOut" not in vtk.output
    for bad in FALSE_WARNINGS:
        assert bad not in vtk.output, vtk.output


def test_run_on_the_combined_directory(combined: Path, tmp_path: Path):
    res = invoke("run", combined, "-o", tmp_path / "bi", "--parts", "0,10")
    assert res.exit_code == 0, res.output
    for bad in FALSE_WARNINGS:
        assert bad not in res.output, res.output
    assert "2 part(s) processed" in res.output
    assert "90 part(s) only in particles/PartFluid*.vtk" in res.output
    assert "--source partvtk reads them" in res.output
    res = invoke("run", combined, "-o", tmp_path / "vtk", "--source", "partvtk", "--parts", "1-2")
    assert res.exit_code == 0, res.output
    pvd = (tmp_path / "vtk" / "CaseSloshingMotion.pvd").read_text()
    times = [float(t) for t in re.findall(r'timestep="([^"]*)"', pvd)]
    exact = runparts_times(combined)
    assert times == [exact[1], exact[2]]


def test_a_damaged_file_beside_gauges_fails_its_part_only(slosh, extras, tmp_path: Path):
    run = tmp_path / "run"
    (run / "particles").mkdir(parents=True)
    shutil.copy(slosh / "CaseSloshingMotion.xml", run)
    shutil.copy(slosh / "RunPARTs.csv", run)
    (run / "gauges_vtk").symlink_to(extras / "gauges_vtk")
    for k in range(3):
        shutil.copy(slosh / "particles" / f"PartFluid_{k:04d}.vtk", run / "particles")
    broken = run / "particles" / "PartFluid_0001.vtk"
    broken.write_bytes(broken.read_bytes()[:50000])
    res = invoke("run", run, "-o", tmp_path / "out")
    assert res.exit_code == EXIT_PARTS_FAILED, res.output
    assert "part 0001 failed" in res.output and "PartFluid_0001.vtk" in res.output
    assert "GaugesSWL" not in res.output.split("part 0001 failed")[1].splitlines()[0]
    # only gauges: one line saying so
    only = tmp_path / "only"
    only.mkdir()
    (only / "gauges_vtk").symlink_to(extras / "gauges_vtk")
    res = invoke("info", only)
    assert res.exit_code == EXIT_BAD_INPUT
    assert "found only gauges_vtk/GaugesSWL_Swl_x02*.vtk" in res.output
