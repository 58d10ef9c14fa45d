"""End to end on the real runs (issue 13 item 8): the CLI, then VTK's own readers.

``dsph-post run`` (in-process, click's CliRunner) on real DualSPHysics run directories, and
every output opened with VTK's ``vtkXMLPolyDataReader`` (the .pvd is parsed as XML: the
vtk wheel has no ``vtkPVDReader``, which is ParaView's). Checked for every part: one point
per particle of the input part (the Idp of the .vtp are those of the part file), every
array of the manifest (the input arrays and each stage's) present with one tuple per point,
``TimeValue`` equal to the manifest's part time, and the .pvd listing exactly the written
parts at the parts' times (the bi4 ``TimeStep``, or RunPARTs.csv for PartVTK parts).

The v5.4 logs are read without a false warning and a lone v5.2 bi4 part runs on its own
constants (issues 8 and 14; these were strict xfails until those fixes landed).
"""

from __future__ import annotations

import json
import logging
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from dsph_post.cli import main
from dsph_post.io import read_raw

#: The arrays every .vtp holds besides the stage arrays (Frame.arrays(); Mk when known).
INPUT_ARRAYS = ("Idp", "Vel", "Rhop", "Press", "Mass", "Type")


class _Collect(logging.Handler):
    def __init__(self):
        super().__init__(logging.WARNING)
        self.lines: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.lines.append(f"{record.levelname.lower()}: {record.getMessage()}")


def run_cli(path: Path, out: Path, *args: str):
    """``dsph-post run``; ``result.messages`` holds its output and every logged warning."""
    collect = _Collect()
    logger = logging.getLogger("dsph_post")
    logger.addHandler(collect)
    try:
        result = CliRunner().invoke(
            main, ["run", str(path), "-o", str(out), *args], catch_exceptions=False
        )
    finally:
        logger.removeHandler(collect)
    result.messages = result.output + "\n".join(collect.lines)
    return result


def read_vtp(path: Path):
    """Points and point / field arrays through VTK's reader (not the project's)."""
    from vtkmodules.util.numpy_support import vtk_to_numpy
    from vtkmodules.vtkIOXML import vtkXMLPolyDataReader

    reader = vtkXMLPolyDataReader()
    reader.SetFileName(str(path))
    reader.Update()
    assert reader.GetErrorCode() == 0, path
    poly = reader.GetOutput()
    pd, fd = poly.GetPointData(), poly.GetFieldData()
    points = poly.GetNumberOfPoints()
    arrays = {pd.GetArrayName(i): pd.GetArray(i) for i in range(pd.GetNumberOfArrays())}
    fields = {
        fd.GetArrayName(i): vtk_to_numpy(fd.GetArray(i)) for i in range(fd.GetNumberOfArrays())
    }
    idp = vtk_to_numpy(arrays["Idp"]) if "Idp" in arrays else None
    return points, poly.GetNumberOfVerts(), arrays, fields, idp


def pvd_datasets(path: Path) -> list[tuple[float, str]]:
    root = ET.parse(path).getroot()
    assert root.get("type") == "Collection"
    return [(float(ds.get("timestep")), ds.get("file")) for ds in root.iter("DataSet")]


def check_outputs(out: Path, part_files: dict[int, Path], times: dict[int, float]) -> dict:
    """Every output of a batch, against the input part files and the parts' true times."""
    manifest = json.loads((out / "manifest.json").read_text())
    records = {r["part"]: r for r in manifest["parts"]}
    assert sorted(records) == sorted(part_files), "one record per selected part"
    stage_arrays = [a for arrays in manifest["arrays"].values() for a in arrays]
    assert "disc_count" in stage_arrays
    for part, rec in records.items():
        assert rec["status"] == "done", rec
        raw = read_raw(part_files[part])
        n = raw.arrays["idp"].shape[0]
        assert rec["n_particles"] == n
        assert rec["time"] == pytest.approx(times[part], rel=1e-12, abs=1e-12)
        points, verts, arrays, fields, idp = read_vtp(out / rec["vtp"])
        assert points == n and verts == n, "one point (and vertex) per particle"
        for name in (*INPUT_ARRAYS, *stage_arrays):
            assert name in arrays, (rec["vtp"], name)
        for name, arr in arrays.items():
            assert arr.GetNumberOfTuples() == n, (rec["vtp"], name)
        np.testing.assert_array_equal(np.sort(idp), np.sort(raw.arrays["idp"]))
        assert fields["TimeValue"].size == 1
        assert float(fields["TimeValue"][0]) == rec["time"]
    pvds = list(out.glob("*.pvd"))
    assert len(pvds) == 1
    datasets = pvd_datasets(pvds[0])
    assert [f for _, f in datasets] == [records[p]["vtp"] for p in sorted(records)]
    for (t, file), part in zip(datasets, sorted(records), strict=True):
        assert t == records[part]["time"], file
        assert (out / file).is_file()
    assert [t for t, _ in datasets] == sorted(t for t, _ in datasets)
    return manifest


def bi4_times(files: dict[int, Path]) -> dict[int, float]:
    return {part: read_raw(path).time for part, path in files.items()}


def runparts_times(path: Path) -> dict[int, float]:
    """Part -> TimeStep from a v5.4 RunPARTs.csv, read here independently of the project."""
    import pandas as pd

    table = pd.read_csv(path, sep=";", comment="#", thousands=",")
    return dict(zip(table["Part"].astype(int), table["TimeStep [s]"].astype(float), strict=True))


def false_log_warnings(output: str) -> list[str]:
    """Warnings about the run logs of a healthy run directory."""
    return [
        line
        for line in output.splitlines()
        if "warning" in line.lower() and ("Run.out" in line or "RunPARTs.csv" in line)
    ]


# ---------------------------------------------------------------------------------------
# v5.0 2D run: bi4 parts 0-2
# ---------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def v50(dsph_data: Path, tmp_path_factory):
    run = dsph_data / "v5.0-CaseOpenFtMove_out"
    out = tmp_path_factory.mktemp("e2e") / "v50"
    result = run_cli(run, out, "--parts", "0-2")
    files = {k: run / "data" / f"Part_{k:04d}.bi4" for k in range(3)}
    return result, out, files


def test_v50_2d_run(v50):
    result, out, files = v50
    assert result.exit_code == 0, result.output
    manifest = check_outputs(out, files, bi4_times(files))
    assert manifest["source_format"] == "bi4" and manifest["dim"] == 2
    assert not false_log_warnings(result.messages), result.messages


# ---------------------------------------------------------------------------------------
# v5.4 sloshing run: bi4 parts 0, 10, 20 and PartVTK parts 0-20
# ---------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def sloshing_bi4(dsph_data: Path, tmp_path_factory):
    run = dsph_data / "v5.4-CaseSloshingMotion_dp0.004_out"
    out = tmp_path_factory.mktemp("e2e") / "slosh_bi4"
    result = run_cli(run, out, "--parts", "0-20")
    files = {k: run / "data" / f"Part_{k:04d}.bi4" for k in (0, 10, 20)}
    return result, out, files


@pytest.fixture(scope="module")
def sloshing_vtk(dsph_data: Path, tmp_path_factory):
    run = dsph_data / "v5.4-CaseSloshingMotion_dp0.004_out"
    out = tmp_path_factory.mktemp("e2e") / "slosh_vtk"
    result = run_cli(run, out, "--parts", "0-20", "--source", "PartFluid")
    files = {k: run / "particles" / f"PartFluid_{k:04d}.vtk" for k in range(21)}
    return result, out, files, runparts_times(run / "RunPARTs.csv")


def test_v54_sloshing_bi4_parts(sloshing_bi4):
    result, out, files = sloshing_bi4
    assert result.exit_code == 0, result.output
    manifest = check_outputs(out, files, bi4_times(files))
    assert manifest["source_series"] == "data/Part*.bi4"


def test_v54_sloshing_partvtk_parts_outputs(sloshing_vtk):
    """Every output readable and consistent; times as the manifest says (checked below)."""
    result, out, files, _ = sloshing_vtk
    assert result.exit_code == 0, result.output
    manifest = json.loads((out / "manifest.json").read_text())
    check_outputs(out, files, {r["part"]: r["time"] for r in manifest["parts"]})


def test_v54_sloshing_partvtk_times_are_the_runs(sloshing_vtk):
    result, out, files, times = sloshing_vtk
    assert result.exit_code == 0, result.output
    check_outputs(out, files, times)


@pytest.mark.parametrize("fixture", ["sloshing_bi4", "sloshing_vtk", "dambreak3d"])
def test_v54_runs_give_no_warning_about_their_logs(fixture, request):
    result = request.getfixturevalue(fixture)[0]
    assert result.exit_code == 0, result.output
    assert not false_log_warnings(result.messages), false_log_warnings(result.messages)


# ---------------------------------------------------------------------------------------
# v5.4 3D dam break: one bi4 part
# ---------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def dambreak3d(dsph_data: Path, tmp_path_factory):
    run = dsph_data / "v5.4-CaseDambreak3D_dp0.02_out"
    out = tmp_path_factory.mktemp("e2e") / "dambreak3d"
    result = run_cli(run, out, "--parts", "10")
    return result, out, {10: run / "data" / "Part_0010.bi4"}


def test_v54_dambreak_3d_part(dambreak3d):
    result, out, files = dambreak3d
    assert result.exit_code == 0, result.output
    manifest = check_outputs(out, files, bi4_times(files))
    assert manifest["dim"] == 3
    assert manifest["constants"]["kernel"] in ("cubic", 1), manifest["constants"]


# ---------------------------------------------------------------------------------------
# a lone v5.2 bi4 part: no case XML, no Part_Head.ibi4
# ---------------------------------------------------------------------------------------


def test_v52_lone_bi4_part(dsph_data: Path, tmp_path: Path):
    part = dsph_data / "v5.2-pydsphtools-files" / "Part_0000.bi4"
    result = run_cli(part, tmp_path / "out")
    assert result.exit_code == 0, result.output
    check_outputs(tmp_path / "out", {0: part}, bi4_times({0: part}))
