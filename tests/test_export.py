"""``dsph-post export``: an output folder as XDMF + HDF5 or .vtu (meshio), read back.

meshio (the project's Python) and ParaView (pvbatch, .ci/pvplugin.py; skips without it on a
developer's machine, FAILS in CI) must find the .vtp files' points, arrays and times.
"""

# ruff: noqa: F811  (pvbatch: the fixture imported from test_paraview)

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from pathlib import Path

import meshio
import numpy as np
import pytest
from click.testing import CliRunner
from test_paraview import make_output, pvbatch  # noqa: F401 (fixture)

from dsph_post import paraview as pv
from dsph_post.errors import InputError
from dsph_post.export import export
from dsph_post.outputs import open_output

ROOT = Path(__file__).resolve().parents[1]
PVPLUGIN = ROOT / ".ci" / "pvplugin.py"


@pytest.fixture
def out(tmp_path: Path) -> Path:
    return make_output(tmp_path / "out", coherent=True, times=(0.0, 0.1000000001, 0.25))


def _expected(out: Path):
    folder = open_output(out)
    rows = []
    for rec in folder.parts:
        arrays = folder.arrays(rec)
        rows.append((float(rec["time"]), arrays.pop("Pos"), arrays))
    return rows


def _same_arrays(got: dict, want: dict):
    assert list(got) == list(want)
    for name, values in want.items():
        g = np.asarray(got[name])
        if values.dtype == np.bool_:
            values = values.astype(np.int8)
        assert g.dtype == values.dtype, name
        np.testing.assert_array_equal(g.reshape(values.shape), values, err_msg=name)


def test_xdmf_is_one_time_series_meshio_reads_back(out: Path):
    files = export(out, "xdmf")
    assert [f.name for f in files] == ["Tank.xdmf", "Tank.h5"]
    assert all(f.is_file() for f in files)
    assert not list(out.glob("export/.*"))  # no temporary file left
    expected = _expected(out)
    with meshio.xdmf.TimeSeriesReader(files[0]) as reader:
        points, _ = reader.read_points_cells()
        np.testing.assert_array_equal(points, expected[0][1])
        assert reader.num_steps == len(expected)
        for k, (time, _pts, arrays) in enumerate(expected):
            t, point_data, _ = reader.read_data(k)
            assert t == time  # exactly: the time is written with repr
            _same_arrays(point_data, arrays)
    # each step has its own geometry (the particles move): the positions of its part
    root = ET.parse(files[0]).getroot()
    grids = root.find("Domain").find("Grid").findall("Grid")
    assert [g.get("Name") for g in grids] == ["part_0000", "part_0001", "part_0002"]
    import h5py

    with h5py.File(files[1]) as h5:
        for grid, (_t, pts, _a) in zip(grids, expected, strict=True):
            ref = grid.find("Geometry").find("DataItem").text.split(":")[1]
            np.testing.assert_array_equal(h5[ref][()], pts)


def test_vtu_files_and_series_meshio_reads_back(out: Path, tmp_path: Path):
    files = export(out, "vtu", tmp_path / "dest")
    pvd = files[0]
    assert pvd == tmp_path / "dest" / "Tank.pvd"
    rows = ET.parse(pvd).getroot().find("Collection").findall("DataSet")
    expected = _expected(out)
    assert [float(r.get("timestep")) for r in rows] == [t for t, _, _ in expected]
    for row, (_t, pts, arrays) in zip(rows, expected, strict=True):
        mesh = meshio.read(pvd.parent / row.get("file"))
        np.testing.assert_array_equal(mesh.points, pts)
        assert mesh.cells[0].type == "vertex" and len(mesh.cells[0].data) == pts.shape[0]
        _same_arrays(mesh.point_data, arrays)


def test_export_refuses_what_it_cannot_do(out: Path, tmp_path: Path):
    with pytest.raises(InputError, match="unknown export format"):
        export(out, "stl")
    with pytest.raises(InputError):
        export(tmp_path / "nowhere", "xdmf")


def test_export_command(out: Path):
    from dsph_post.cli import main

    res = CliRunner().invoke(main, ["export", str(out), "--format", "xdmf"])
    assert res.exit_code == 0, res.output
    assert "Tank.xdmf" in res.output and (out / "export" / "Tank.h5").is_file()
    res = CliRunner().invoke(main, ["export", str(out.parent / "missing")])
    assert res.exit_code == 2 and "Traceback" not in res.output


@pytest.mark.slow
@pytest.mark.parametrize("fmt", ["xdmf", "vtu"])
def test_paraview_reads_the_export_with_the_same_arrays_and_times(
    out: Path, tmp_path: Path, pvbatch, fmt: str
):
    files = export(out, fmt)
    target = files[0]
    dump = tmp_path / "pv.json"
    cmd = [*pvbatch, str(PVPLUGIN), str(target), "--reader", "xdmf" if fmt == "xdmf" else "pvd"]
    proc = pv.run_pvbatch([*cmd, "--json", str(dump)], timeout=600)
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-3000:]
    got = json.loads(dump.read_text())
    expected = _expected(out)
    assert got["times"] == [t for t, _, _ in expected]
    for step, (time, pts, arrays) in zip(got["steps"], expected, strict=True):
        assert step["data_time"] == time
        assert step["points"] == step["verts"] == pts.shape[0]
        assert step["points_sum"] == pytest.approx(float(pts.astype(np.float64).sum()), rel=1e-12)
        assert list(step["arrays"]) == list(arrays)
        for name, values in arrays.items():
            values = np.asarray(values, dtype=np.float64)
            assert step["arrays"][name]["tuples"] == values.shape[0], name
            ncomp = 1 if values.ndim == 1 else values.shape[1]
            assert step["arrays"][name]["components"] == ncomp, name
            assert step["arrays"][name]["sum"] == pytest.approx(np.nansum(values), rel=1e-12)
