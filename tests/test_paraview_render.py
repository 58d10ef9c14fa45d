"""The view's renders read right (issue 26): ranges, units, 3D fluid first, empty frames.

Settings are checked without ParaView; the renders with pvbatch (skips without it on a
developer's machine, FAILS in CI).
"""

# ruff: noqa: F811  (pvbatch: the fixture imported from test_paraview)

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from test_paraview import _settings, make_output, pvbatch  # noqa: F401 (fixture)

from dsph_post import paraview as pv


def test_pooled_range_is_not_set_by_a_few_spiky_parts():
    rng = np.random.default_rng(1)
    calm = [rng.normal(0.0, 1.0, 10_000) for _ in range(9)]
    spiky = rng.normal(0.0, 1.0, 10_000)
    spiky[:300] = 100.0 * np.sign(rng.normal(size=300))  # 3 % spikes in one part
    lo, hi, amax = pv.pooled_range([*calm, spiky])
    # the pooled 95th percentile of |v| is that of the calm values (about 1.96)
    assert 1.8 < amax < 2.3, amax
    # the old rule (the largest of the per-part percentiles) was set by the spiky part
    old = max(float(np.percentile(np.abs(v), 99.5)) for v in [*calm, spiky])
    assert old > 50
    assert lo < -1.5 and hi > 1.5
    assert pv.pooled_range([np.array([np.nan])]) == (0.0, 1.0, 1.0)


def test_script_settings_units_swatch_and_3d_focus(tmp_path: Path):
    out = make_output(tmp_path / "o", dim=3, coherent=True, times=(0.0, 0.5))
    s = _settings(pv.write_view_script(out, array="Vor:Y", threshold="coherent"))
    assert s["TITLE"] == "Vor Y [1/s]"
    assert s["NAN_LABEL"] == "not fluid / not computed"
    assert s["THRESHOLD_LABEL"] == "coherent == 1"
    assert s["FLUID_FIRST"] is True
    b = s["FOCUS_BOUNDS"]
    # the fluid block (x 0.04..0.58 moving +0.15 by t=0.5, z 0.04..0.28), not the tank
    assert b[0] > 0.03 and b[1] < 0.8 and b[5] < 0.3, b
    s = _settings(pv.write_view_script(out, array="disc_status"))
    assert s["TITLE"] == "disc_status" and s["NAN_LABEL"] is None  # its -1 is a category
    s2 = _settings(pv.write_view_script(make_output(tmp_path / "o2"), array="Rhop"))
    assert s2["TITLE"] == "Rhop [kg/m^3]" and s2["FLUID_FIRST"] is False
    assert s2["NAN_LABEL"] is None and s2["FOCUS_BOUNDS"] is None


def _red_caption_pixels(png: Path) -> int:
    from vtkmodules.util.numpy_support import vtk_to_numpy
    from vtkmodules.vtkIOImage import vtkPNGReader

    reader = vtkPNGReader()
    reader.SetFileName(str(png))
    reader.Update()
    pix = vtk_to_numpy(reader.GetOutput().GetPointData().GetScalars())[:, :3].astype(int)
    w, h, _ = reader.GetOutput().GetDimensions()
    top = pix.reshape(h, w, 3)[::-1][: h // 10]  # the top tenth of the image (VTK: bottom-up)
    red = (top[..., 0] > 150) & (top[..., 1] < 80) & (top[..., 2] < 80)
    return int(red.sum())


@pytest.mark.slow
def test_pvbatch_empty_threshold_frame_has_a_caption(tmp_path: Path, pvbatch):
    from vtkmodules.util.numpy_support import numpy_to_vtk, vtk_to_numpy
    from vtkmodules.vtkIOXML import vtkXMLPolyDataReader, vtkXMLPolyDataWriter

    out = make_output(tmp_path / "o", dim=3, coherent=True, times=(0.0, 0.5))
    # part 1 with no coherent particle
    path = out / "vtp" / "Tank_0001.vtp"
    reader = vtkXMLPolyDataReader()
    reader.SetFileName(str(path))
    reader.Update()
    poly = reader.GetOutput()
    flag = vtk_to_numpy(poly.GetPointData().GetArray("coherent")).copy()
    flag[flag == 1] = 0
    arr = numpy_to_vtk(flag, deep=True)
    arr.SetName("coherent")
    poly.GetPointData().RemoveArray("coherent")
    poly.GetPointData().AddArray(arr)
    writer = vtkXMLPolyDataWriter()
    writer.SetFileName(str(path))
    writer.SetInputData(poly)
    assert writer.Write() == 1
    script = pv.write_view_script(out, array="vorticity", threshold="coherent")
    pngs = pv.run_view_script(script, tmp_path / "png")
    assert len(pngs) == 2
    assert _red_caption_pixels(pngs[0]) == 0  # coherent particles: no caption
    assert _red_caption_pixels(pngs[1]) > 100  # none kept: the caption
