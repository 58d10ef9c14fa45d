"""The command line: info, run, exit codes, and one-line messages for bad input."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from click.testing import CliRunner
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dsph_post.cli import EXIT_BAD_INPUT, EXIT_PARTS_FAILED, main


def invoke(*args: str):
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


def assert_one_line_error(result, *needles: str) -> None:
    assert result.exit_code == EXIT_BAD_INPUT, result.output
    lines = [ln for ln in result.output.splitlines() if ln.strip()]
    assert len(lines) == 1, result.output
    assert lines[0].startswith("dsph-post: error: ")
    assert "Traceback" not in result.output
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])


def test_info_on_the_real_run(run2d: Path):
    result = invoke("info", run2d)
    assert result.exit_code == 0, result.output
    out = result.output
    assert "case        CaseOpenFtMove" in out
    assert "2D (x-z plane, y = 0)" in out
    assert "151 fixed, 44 moving, 138 floating, 7368 fluid" in out
    assert "21: 0000 .. 0020" in out
    assert "periodic domain" in out
    assert "fluid-only" not in out  # bi4 has the walls


def test_info_warns_of_fluid_only_input(run2d: Path):
    result = invoke("info", run2d / "particles")
    assert result.exit_code == 0, result.output
    assert "fluid-only input" in result.output
    assert "reading     particles/PartFluid*.vtk" in result.output


def test_info_on_one_file_with_every_variable(allvars: Path):
    result = invoke("info", allvars / "vtkAll_0050.vtk")
    assert result.exit_code == 0, result.output
    for name in ("Vor", "Ace", "Press", "Vol"):
        assert name in result.output
    assert "pressure from file" in result.output


def test_info_3d_case(run3d: Path):
    result = invoke("info", run3d)
    assert result.exit_code == 0, result.output
    assert "dimension   3D" in result.output
    assert " 0 fluid" in result.output


def test_run_closing_line_and_exit_code(run2d: Path, tmp_path: Path):
    result = invoke("run", run2d, "-o", tmp_path / "out", "--parts", "0-1")
    assert result.exit_code == 0, result.output
    assert "2 part(s) processed, 0 unchanged, 0 failed" in result.output
    again = invoke("run", run2d, "-o", tmp_path / "out", "--parts", "0-1")
    assert "0 part(s) processed, 2 unchanged" in again.output


def test_run_with_a_failed_part_exits_1(run2d: Path, tmp_path: Path):
    src = tmp_path / "vtk"
    src.mkdir()
    for k in range(3):
        shutil.copy(run2d / "particles" / f"PartFluid_{k:04d}.vtk", src)
    shutil.copy(run2d / "CaseOpenFtMove.xml", src)
    broken = src / "PartFluid_0001.vtk"
    broken.write_bytes(broken.read_bytes()[:-100])
    result = invoke("run", src, "-o", tmp_path / "out")
    assert result.exit_code == EXIT_PARTS_FAILED
    assert "part 0001 failed" in result.output and "PartFluid_0001.vtk" in result.output
    assert "2 part(s) processed" in result.output


def _file(name: str, data: bytes):
    def make(d: Path) -> Path:
        (d / name).write_bytes(data)
        return d / name

    return make


def _folder(d: Path) -> Path:
    (d / "x").mkdir()
    return d / "x"


@pytest.mark.parametrize(
    "make, needles",
    [
        (lambda d: d / "missing", ["missing", "no such file or directory"]),
        (_file("empty.vtk", b""), ["empty.vtk", "empty"]),
        (_file("Part_0001.vtk", b"hello world\n" * 4), ["Part_0001.vtk"]),
        (_file("Part_0001.bi4", b"#FileJBD JPartDataBi4" + b" " * 60), ["Part_0001.bi4"]),
        (_folder, ["no DualSPHysics part files"]),
    ],
)
def test_bad_paths_give_one_line(tmp_path: Path, make, needles):
    assert_one_line_error(invoke("info", make(tmp_path)), *needles)


def test_bad_settings_give_one_line(run2d: Path, tmp_path: Path):
    bad = tmp_path / "s.toml"
    bad.write_text("[discontinuities]\nq = 7\n")
    result = invoke("run", run2d, "-o", tmp_path / "o", "--settings", bad)
    assert_one_line_error(result, "discontinuities.q")
    result = invoke("run", run2d, "-o", tmp_path / "o", "--stages", "vorticty")
    assert_one_line_error(result, "unknown stage or array 'vorticty'")


@settings(
    max_examples=40,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(data=st.data())
def test_corrupted_real_files_never_traceback(allvars: Path, tmp_path_factory, data):
    """Truncate or flip bytes of real files: the CLI succeeds or prints one line, exit 2."""
    name = data.draw(st.sampled_from(["vtkAll_0050.vtk", "Part_0050.bi4", "csvFull_0050.csv"]))
    original = (allvars / name).read_bytes()
    blob = bytearray(original)
    if data.draw(st.booleans(), label="truncate"):
        blob = blob[: data.draw(st.integers(0, len(blob) - 1), label="length")]
    else:
        for _ in range(data.draw(st.integers(1, 8), label="flips")):
            at = data.draw(st.integers(0, len(blob) - 1), label="at")
            blob[at] ^= data.draw(st.integers(1, 255), label="mask")
    folder = tmp_path_factory.mktemp("corrupt")
    target = folder / name
    target.write_bytes(bytes(blob))
    shutil.copy(allvars.parent / "v5.0-CaseOpenFtMove_out" / "CaseOpenFtMove.xml", folder)
    result = CliRunner().invoke(main, ["info", str(target)])
    assert "Traceback" not in result.output
    assert result.exception is None or isinstance(result.exception, SystemExit), repr(
        result.exception
    )
    if result.exit_code != 0:
        assert_one_line_error(result, name)
    assert (allvars / name).read_bytes() == original


def test_case_option_supplies_constants(allvars: Path, run2d: Path, tmp_path: Path):
    """PartVTK parts copied away from their run need --case for h; without it, one line.

    (With the bi4 part beside them the constants come from the part: tests/test_lone_part.py.)
    """
    vtk_only = tmp_path / "vtk_only"
    vtk_only.mkdir()
    shutil.copy(allvars / "vtkAll_0050.vtk", vtk_only)
    result = invoke("run", vtk_only, "-o", tmp_path / "no")
    assert_one_line_error(result, "no case constants")
    xml = run2d / "CaseOpenFtMove.xml"
    result = invoke("run", allvars, "-o", tmp_path / "yes", "--case", xml)
    assert result.exit_code == 0, result.output
    assert "1 part(s) processed" in result.output
    info = invoke("info", allvars, "--case", xml)
    assert "pressure from file" in info.output  # PartVTK's Press merged into the bi4 frame
    assert "Vor" in info.output and "Ace" in info.output


def test_plot_sequence_of_a_flagged_particle(run2d: Path, tmp_path: Path):
    import matplotlib.image as mpimg
    import pandas as pd

    out = tmp_path / "out"
    assert invoke("run", run2d, "-o", out, "--parts", "5").exit_code == 0
    flagged = pd.read_csv(out / "parts" / "CaseOpenFtMove_0005_flagged.csv")
    idp = int(flagged["Idp"].iloc[0])
    png = tmp_path / "seq.png"
    result = invoke("plot", "sequence", out, "--part", "5", "--idp", idp, "--png", png)
    assert result.exit_code == 0, result.output
    image = mpimg.imread(png)
    assert image.shape[0] > 300 and image[..., :3].std() > 0.05
    # a boundary particle has no sequence; a missing one is named
    assert_one_line_error(
        invoke("plot", "sequence", out, "--part", "5", "--idp", "3"), "not a fluid particle"
    )
    assert_one_line_error(
        invoke("plot", "sequence", out, "--part", "5", "--idp", "999999"), "no particle"
    )
    assert_one_line_error(
        invoke("plot", "sequence", tmp_path, "--part", "5", "--idp", idp), "no manifest.json"
    )
