"""The ParaView view script, and the pvbatch check of run outputs (.ci/pvcheck.py).

Tests that run ``pvbatch`` skip on a machine without it and FAIL in CI (``CI=true``), where
``.ci/paraview_check.sh`` installs it.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from dsph_post import paraview as pv
from dsph_post.errors import DsphPostError, InputError, SettingsError

ROOT = Path(__file__).resolve().parents[1]
PVCHECK = ROOT / ".ci" / "pvcheck.py"
DISC = ["seq_len", "disc_count", "disc_first", "disc_sigma", "disc_threshold", "disc_status"]
COHERENT = [
    "wavelet_coeff",
    "coherent",
    "coherent_high",
    "vorticity_coherent",
    "vorticity_incoherent",
]


def _in_ci() -> bool:
    return os.environ.get("CI", "").lower() in ("1", "true", "yes")


@pytest.fixture(scope="session")
def pvbatch() -> list[str]:
    """The command that runs pvbatch headless; fails in CI, skips elsewhere, when missing."""
    try:
        return pv._pvbatch_command()
    except DsphPostError as exc:
        if _in_ci():
            pytest.fail(f"CI installs ParaView (.ci/paraview_check.sh) but: {exc}")
        pytest.skip(str(exc))


def make_output(
    out: Path,
    case: str = "Tank",
    dim: int = 2,
    times=(0.0, 0.1000000001, 0.2500000003),
    coherent: bool = False,
    dp: float = 0.02,
) -> Path:
    """Write a small ``dsph-post run`` output following the layout contract.

    A 2D tank (x-z) of boundary particles around a block of fluid that moves with time; the
    fluid's ``disc_count`` grows with height and time, so a coloured render has several colours.
    """
    from vtkmodules.util.numpy_support import numpy_to_vtk
    from vtkmodules.vtkCommonCore import vtkPoints
    from vtkmodules.vtkCommonDataModel import vtkCellArray, vtkPolyData
    from vtkmodules.vtkIOXML import vtkXMLPolyDataWriter

    out.mkdir(parents=True, exist_ok=True)
    (out / "vtp").mkdir(exist_ok=True)
    posy = 0.0 if dim == 2 else None
    xs = np.arange(0.0, 1.0 + 1e-9, dp)
    zs = np.arange(0.0, 0.6 + 1e-9, dp)
    wall = [(x, 0.0) for x in xs] + [(0.0, z) for z in zs[1:]] + [(1.0, z) for z in zs[1:]]
    fx, fz = np.meshgrid(np.arange(2 * dp, 0.6, dp), np.arange(2 * dp, 0.3, dp))
    fluid = np.column_stack([fx.ravel(), fz.ravel()])
    n_b, n_f = len(wall), len(fluid)
    n = n_b + n_f
    parts, pvd_rows = [], []
    arrays = {"discontinuities": list(DISC)}
    if coherent:
        arrays["vorticity"] = ["Vor", "vorticity"]
        arrays["coherent"] = list(COHERENT)
    for i, t in enumerate(times):
        xz = np.vstack([np.array(wall), fluid + [0.3 * t, 0.0]])
        if dim == 2:
            pts = np.column_stack([xz[:, 0], np.zeros(n), xz[:, 1]])
        else:
            pts = np.column_stack([xz[:, 0], np.full(n, 0.5), xz[:, 1]])
        fluid_mask = np.arange(n) >= n_b
        count = np.full(n, -1, np.int32)
        count[fluid_mask] = np.minimum((fluid[:, 1] / 0.3 * (2 + i)).astype(np.int32), 3)
        vel = np.zeros((n, 3))
        vel[fluid_mask, 0] = 0.3
        vel[fluid_mask, 2] = np.sin(fluid[:, 0] * 6.0)
        vor = np.zeros((n, 3))
        vor[fluid_mask, 1] = np.cos(fluid[:, 0] * 9.0) * 4.0
        sigma = np.full(n, np.nan)
        sigma[fluid_mask] = 0.01 + fluid[:, 1]
        status = np.full(n, -1, np.int8)
        status[fluid_mask] = np.arange(n_f) % 4
        cols = {
            "Idp": np.arange(n, dtype=np.uint32),
            "Vel": vel.astype(np.float32),
            "Rhop": np.full(n, 1000.0, np.float32),
            "Press": np.linspace(0, 3000, n).astype(np.float32),
            "Mass": np.full(n, 0.4, np.float32),
            "Type": np.where(fluid_mask, 3, 0).astype(np.uint8),
            "Mk": np.where(fluid_mask, 1, 11).astype(np.uint8),
            "Vor": vor.astype(np.float32),
            "seq_len": np.where(fluid_mask, 10, -1).astype(np.int32),
            "disc_count": count,
            "disc_first": np.where(count > 0, 2, -1).astype(np.int32),
            "disc_sigma": sigma,
            "disc_threshold": np.where(count > 0, 0.5, np.nan),
            "disc_status": status,
        }
        if coherent:
            # as stages vorticity and coherent write them: NaN / -1 on boundary particles,
            # the input's own Vor kept as Vor_input
            cols["Vor_input"] = cols["Vor"]
            vor_stage = np.full((n, 3), np.nan)
            vor_stage[fluid_mask] = vor[fluid_mask]
            cols["Vor"] = vor_stage
            scalar = vor_stage[:, 1] if dim == 2 else np.linalg.norm(vor_stage, axis=1)
            cols["vorticity"] = scalar
            coeff = np.full(n, np.nan)
            coeff[fluid_mask] = np.sin(fluid[:, 0] * 40.0) * np.exp(-fluid[:, 1] * 5.0)
            cols["wavelet_coeff"] = coeff
            flag = np.full(n, -1, np.int8)
            flag[fluid_mask] = fluid[:, 0] > 0.3
            flag[n_b] = -1  # one fluid particle the grid did not capture
            cols["coherent"] = flag
            high = np.where(flag == 1, (np.arange(n) % 3 == 0).astype(np.int8), flag)
            cols["coherent_high"] = high.astype(np.int8)
            coh = np.where(flag == 1, scalar, 0.0)
            coh[~fluid_mask] = np.nan
            cols["vorticity_coherent"] = coh
            cols["vorticity_incoherent"] = scalar - coh
        poly = vtkPolyData()
        vpts = vtkPoints()
        vpts.SetData(numpy_to_vtk(pts.astype(np.float32), deep=True))
        poly.SetPoints(vpts)
        verts = vtkCellArray()
        for k in range(n):
            verts.InsertNextCell(1)
            verts.InsertCellPoint(k)
        poly.SetVerts(verts)
        for name, values in cols.items():
            arr = numpy_to_vtk(values, deep=True)
            arr.SetName(name)
            poly.GetPointData().AddArray(arr)
        tv = numpy_to_vtk(np.array([t], np.float64), deep=True)
        tv.SetName("TimeValue")
        poly.GetFieldData().AddArray(tv)
        pn = numpy_to_vtk(np.array([i], np.int32), deep=True)
        pn.SetName("PartNumber")
        poly.GetFieldData().AddArray(pn)
        rel = f"vtp/{case}_{i:04d}.vtp"
        writer = vtkXMLPolyDataWriter()
        writer.SetFileName(str(out / rel))
        writer.SetInputData(poly)
        writer.SetDataModeToAppended()
        assert writer.Write() == 1
        parts.append({"part": i, "time": t, "vtp": rel, "n_particles": n})
        pvd_rows.append(f'    <DataSet timestep="{t!r}" part="0" file="{rel}"/>')
    (out / f"{case}.pvd").write_text(
        '<?xml version="1.0"?>\n<VTKFile type="Collection" version="0.1">\n  <Collection>\n'
        + "\n".join(pvd_rows)
        + "\n  </Collection>\n</VTKFile>\n"
    )
    manifest = {"case": case, "dim": dim, "data2d_posy": posy, "parts": parts, "arrays": arrays}
    (out / "manifest.json").write_text(json.dumps(manifest, indent=1))
    return out


@pytest.fixture
def out2d(tmp_path: Path) -> Path:
    return make_output(tmp_path / "out")


def _settings(script: Path) -> dict:
    """The settings block at the top of a view script, evaluated."""
    ns: dict = {}
    head = script.read_text().split("\nimport os\n", 1)[0]
    exec(compile(head, str(script), "exec"), ns)
    return ns


def _png_stats(path: Path) -> tuple[float, int]:
    """Fraction of non-white pixels and number of distinct colours of a PNG."""
    from vtkmodules.util.numpy_support import vtk_to_numpy
    from vtkmodules.vtkIOImage import vtkPNGReader

    reader = vtkPNGReader()
    reader.SetFileName(str(path))
    reader.Update()
    pix = vtk_to_numpy(reader.GetOutput().GetPointData().GetScalars())[:, :3]
    fg = pix[np.any(pix != 255, axis=1)]
    return len(fg) / len(pix), len(np.unique(fg, axis=0))


# --- the generated script, without ParaView ------------------------------------------------


def test_default_script_compiles_and_colours_disc_count_discretely(out2d: Path):
    script = pv.write_view_script(out2d)
    assert script == out2d.resolve() / "view_Tank_disc_count.py"
    text = script.read_text()
    compile(text, str(script), "exec")
    s = _settings(script)
    assert s["ARRAY"] == "disc_count" and s["KIND"] == "discrete"
    # fluid values are 0..3; the -1 fill of boundary particles is left out (drawn grey)
    assert s["RANGE"] == [-0.5, 3.5] and s["N_VALUES"] == 4 and s["BELOW_RANGE_GREY"]
    assert s["COLORMAP"] == "Viridis (matplotlib)"
    assert s["THRESHOLD"] is None and s["DIM"] == 2 and s["PARTS"] == [0, 1, 2]
    assert s["POINT_RADIUS"] == pytest.approx(0.01, rel=1e-3)  # half the 0.02 spacing
    assert "CameraParallelProjection = 1" in text and "CameraViewUp = [0.0, 0.0, 1.0]" in text
    assert "SetScalarBarVisibility(view, True)" in text


def test_threshold_and_colormap_choices(tmp_path: Path):
    out = make_output(tmp_path / "o", dim=3, coherent=True)
    flagged = _settings(pv.write_view_script(out, threshold="flagged"))
    assert flagged["THRESHOLD"] == ["disc_count", 1.0, None]
    assert flagged["PNG_PREFIX"] == "Tank_disc_count_flagged"
    coherent = _settings(pv.write_view_script(out, array="Vor:Y", threshold="coherent"))
    assert coherent["THRESHOLD"] == ["coherent", 1.0, 1.0]
    assert coherent["KIND"] == "diverging" and coherent["COLORMAP"] == "Cool to Warm"
    lo, hi = coherent["RANGE"]
    assert lo == -hi and 3.5 < hi <= 4.0  # symmetric, 99.5th percentile of |Vor_y| <= 4
    assert coherent["COMPONENT"] == "Y" and coherent["DIM"] == 3
    status = _settings(pv.write_view_script(out, array="disc_status"))
    assert status["KIND"] == "categorical"
    assert [a[1] for a in status["ANNOTATIONS"]] == [
        "not fluid",
        "ok",
        "too_short",
        "degenerate",
        "isolated",
    ]
    sigma = _settings(pv.write_view_script(out, array="disc_sigma"))  # NaN on boundaries
    assert sigma["KIND"] == "sequential"
    assert all(np.isfinite(sigma["RANGE"])) and 0.0 < sigma["RANGE"][0] < sigma["RANGE"][1]
    vel = _settings(pv.write_view_script(out, array="Vel", colormap="Turbo"))
    assert vel["COMPONENT"] == "Magnitude" and vel["KIND"] == "sequential"
    assert vel["COLORMAP"] == "Turbo"


def test_disc_threshold_all_nan_part_gives_finite_range(tmp_path: Path):
    out = make_output(tmp_path / "o", times=(0.0,))  # part 0: only some particles flagged
    s = _settings(pv.write_view_script(out, array="disc_threshold"))
    assert all(np.isfinite(s["RANGE"]))


@pytest.mark.parametrize(
    ("kwargs", "error", "words"),
    [
        ({"array": "Nope"}, SettingsError, ["unknown array 'Nope'", "disc_count", "Vel"]),
        ({"array": "Rhop:X"}, SettingsError, ["one component"]),
        ({"array": "Vel:W"}, SettingsError, ["component 'W'"]),
        ({"threshold": "coherent"}, SettingsError, ["'coherent'", "did not produce"]),
        ({"threshold": "big"}, SettingsError, ["flagged", "coherent"]),
    ],
)
def test_bad_requests_raise_clear_errors(out2d: Path, kwargs, error, words):
    with pytest.raises(error) as info:
        pv.write_view_script(out2d, **kwargs)
    for word in words:
        assert word in str(info.value)
    assert not list(out2d.glob("view_*.py"))


def test_output_without_manifest_or_parts_is_an_input_error(out2d: Path, tmp_path: Path):
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(InputError, match="no manifest.json"):
        pv.write_view_script(empty)
    (out2d / "vtp" / "Tank_0001.vtp").unlink()
    with pytest.raises(InputError, match="part 1 listed in manifest is missing"):
        pv.write_view_script(out2d)


def test_run_view_script_without_pvbatch_says_so(out2d: Path, monkeypatch, tmp_path: Path):
    script = pv.write_view_script(out2d)
    monkeypatch.setenv("PATH", str(tmp_path))  # nothing on PATH
    with pytest.raises(DsphPostError, match="pvbatch .* not installed"):
        pv.run_view_script(script, tmp_path / "png")


# --- in ParaView (pvbatch, paraview) ----------------------------------------------------------


@pytest.mark.slow
def test_pvbatch_renders_one_png_per_step(out2d: Path, tmp_path: Path, pvbatch):
    script = pv.write_view_script(out2d)
    pngs = pv.run_view_script(script, tmp_path / "png")
    assert [p.name for p in pngs] == [f"Tank_disc_count_{i:04d}.png" for i in range(3)]
    for png in pngs:
        fraction, colours = _png_stats(png)
        assert fraction > 0.05 and colours >= 5, (png, fraction, colours)


@pytest.mark.slow
def test_pvbatch_threshold_3d_png_dir_from_script(tmp_path: Path, pvbatch):
    out = make_output(tmp_path / "o", dim=3, coherent=True, times=(0.0, 0.5))
    png_dir = tmp_path / "frames"
    script = pv.write_view_script(out, array="Vor:Y", threshold="coherent", png_dir=png_dir)
    assert pv.run_view_script(script) == []  # no --png: the script's own PNG_DIR is used
    pngs = sorted(png_dir.glob("*.png"))
    assert [p.name for p in pngs] == [
        "Tank_Vor_y_coherent_0000.png",
        "Tank_Vor_y_coherent_0001.png",
    ]
    fraction, colours = _png_stats(pngs[-1])
    assert fraction > 0.02 and colours >= 5


def _pvcheck(out: Path, pvbatch: list[str], *args: str) -> subprocess.CompletedProcess:
    return pv.run_pvbatch([*pvbatch, str(PVCHECK), str(out), *args], timeout=300)


@pytest.mark.slow
def test_pvcheck_accepts_a_good_output(out2d: Path, tmp_path: Path, pvbatch):
    png = tmp_path / "check.png"
    proc = _pvcheck(out2d, pvbatch, "--png", str(png))
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "pvcheck: OK Tank" in proc.stdout and "one series of 3 steps" in proc.stdout
    assert "6 stage arrays" in proc.stdout
    assert _png_stats(png)[0] > 0.005


@pytest.mark.parametrize("fault", ["time", "array", "series"])
@pytest.mark.slow
def test_pvcheck_rejects_a_broken_output(out2d: Path, pvbatch, fault: str):
    manifest = json.loads((out2d / "manifest.json").read_text())
    if fault == "time":  # manifest and .pvd disagree on a part's physical time
        manifest["parts"][1]["time"] = 0.1000001
        expect = "time step 1"
    elif fault == "array":  # a stage lists an array the files do not hold
        manifest["arrays"]["coherent_vorticity"] = ["coherent"]
        expect = "stage array 'coherent' missing"
    else:  # every part as a separate dataset at one time: not a time series
        pvd = (out2d / "Tank.pvd").read_text()
        for i, part in enumerate(manifest["parts"]):
            pvd = pvd.replace(f'timestep="{part["time"]!r}" part="0"', f'timestep="0" part="{i}"')
        (out2d / "Tank.pvd").write_text(pvd)
        expect = "not one time series"
    (out2d / "manifest.json").write_text(json.dumps(manifest))
    proc = _pvcheck(out2d, pvbatch)
    assert proc.returncode != 0
    assert "pvcheck: FAIL" in proc.stderr and expect in proc.stderr, proc.stderr[-2000:]


@pytest.mark.slow
def test_paraview_gui_runs_the_script(out2d: Path, tmp_path: Path, pvbatch):
    """``paraview --script=view.py`` sets the view up; a wrapper saves it and quits."""
    gui = shutil.which("paraview")
    assert gui is not None, "pvbatch is installed but not the paraview GUI"
    script = pv.write_view_script(out2d, threshold="flagged")
    home = tmp_path / "home"  # no first-start welcome dialog, which would block
    (home / ".config" / "ParaView").mkdir(parents=True)
    ini = home / ".config" / "ParaView" / "ParaView5.11.0.ini"
    ini.write_text("[General]\nGeneralSettings.ShowWelcomeDialog=0\n")
    shot, log = tmp_path / "gui.png", tmp_path / "gui.log"
    wrapper = tmp_path / "wrap.py"
    wrapper.write_text(
        "import os, traceback\n"
        "try:\n"
        f"    g = {{'__file__': {str(script)!r}, '__name__': '__main__'}}\n"
        "    exec(compile(open(g['__file__']).read(), g['__file__'], 'exec'), g)\n"
        "    from paraview.simple import GetActiveView, SaveScreenshot\n"
        f"    SaveScreenshot({str(shot)!r}, GetActiveView(), ImageResolution=[800, 500])\n"
        f"    open({str(log)!r}, 'w').write('ok batch=%s' % g['_is_batch']())\n"
        "except BaseException:\n"
        f"    open({str(log)!r}, 'w').write(traceback.format_exc())\n"
        "os._exit(0)\n"
    )
    cmd = [*pvbatch[:-1], gui, f"--script={wrapper}"]
    env = {**os.environ, "HOME": str(home)}
    subprocess.run(cmd, env=env, capture_output=True, timeout=120, check=False)
    assert log.read_text() == "ok batch=False"
    assert not list(tmp_path.glob("**/Tank_*.png"))  # the GUI saves no frames
    assert _png_stats(shot)[0] > 0.02


# --- the coherent stage's arrays (issue 9) ----------------------------------------------------


def test_coherent_arrays_colour_rules(tmp_path: Path):
    out = make_output(tmp_path / "o", coherent=True)
    spec = {a: _settings(pv.write_view_script(out, array=a)) for a in ["coherent", "coherent_high"]}
    for s in spec.values():
        assert s["KIND"] == "categorical" and s["RANGE"] == [-1.0, 1.0]
        assert [a[0] for a in s["ANNOTATIONS"]] == [-1.0, 0.0, 1.0]
    assert [a[1] for a in spec["coherent"]["ANNOTATIONS"]] == [
        "not classified",
        "incoherent",
        "coherent",
    ]
    for name in ("vorticity", "wavelet_coeff", "vorticity_coherent", "vorticity_incoherent"):
        s = _settings(pv.write_view_script(out, array=name))
        lo, hi = s["RANGE"]
        assert s["KIND"] == "diverging" and lo == -hi and hi > 0 and np.isfinite(hi), name
    vor = _settings(pv.write_view_script(out, array="Vor"))  # NaN on boundaries: ignored
    assert vor["COMPONENT"] == "Magnitude" and vor["KIND"] == "sequential"
    assert all(np.isfinite(vor["RANGE"]))
    vor_in = _settings(pv.write_view_script(out, array="Vor_input:Y"))
    assert vor_in["KIND"] == "diverging" and vor_in["PNG_PREFIX"] == "Tank_Vor_input_y"
    # 3D: `vorticity` is |omega|, never negative: a sequential map, not half a diverging one
    out3 = make_output(tmp_path / "o3", dim=3, coherent=True)
    s3 = _settings(pv.write_view_script(out3, array="vorticity"))
    assert s3["KIND"] == "sequential" and s3["RANGE"][0] >= 0.0
    thr = _settings(pv.write_view_script(out, array="vorticity", threshold="coherent"))
    assert thr["THRESHOLD"] == ["coherent", 1.0, 1.0]


@pytest.mark.slow
def test_pvcheck_renders_vorticity_and_the_coherent_threshold(tmp_path: Path, pvbatch):
    out = make_output(tmp_path / "o", coherent=True)
    png = tmp_path / "check.png"
    proc = _pvcheck(out, pvbatch, "--png", str(png))
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert f"{len(DISC) + 2 + len(COHERENT)} stage arrays" in proc.stdout
    from dsph_post.io.vtp import read_vtp

    _, arrays, _ = read_vtp(out / "vtp" / "Tank_0002.vtp")
    n_coherent = int(np.count_nonzero(arrays["coherent"] == 1))
    assert f"coherent threshold keeps the {n_coherent} coherent particles" in proc.stdout
    assert "vorticity render" in proc.stdout
    for suffix in ("_vorticity", "_coherent"):
        fraction, colours = _png_stats(tmp_path / f"check{suffix}.png")
        assert fraction > 0.005 and colours >= 5, (suffix, fraction, colours)


@pytest.mark.slow
def test_pvcheck_rejects_a_code_array_with_other_values(tmp_path: Path, pvbatch):
    out = make_output(tmp_path / "o", coherent=True, times=(0.0,))
    from vtkmodules.util.numpy_support import numpy_to_vtk
    from vtkmodules.vtkIOXML import vtkXMLPolyDataReader, vtkXMLPolyDataWriter

    path = out / "vtp" / "Tank_0000.vtp"
    reader = vtkXMLPolyDataReader()
    reader.SetFileName(str(path))
    reader.Update()
    poly = reader.GetOutput()
    bad = np.full(poly.GetNumberOfPoints(), 2, np.int8)  # 2 is no code of `coherent`
    arr = numpy_to_vtk(bad, deep=True)
    arr.SetName("coherent")
    poly.GetPointData().RemoveArray("coherent")
    poly.GetPointData().AddArray(arr)
    writer = vtkXMLPolyDataWriter()
    writer.SetFileName(str(path))
    writer.SetInputData(poly)
    assert writer.Write() == 1
    proc = _pvcheck(out, pvbatch)
    assert proc.returncode != 0
    assert "array 'coherent' holds [2]" in proc.stderr, proc.stderr[-2000:]


@pytest.mark.realdata
@pytest.mark.slow
def test_coherent_threshold_on_a_real_run(run2d: Path, tmp_path: Path, pvbatch):
    """The real 2D run through every stage: the view script and pvcheck in ParaView."""
    from dsph_post.batch import run_pipeline
    from dsph_post.settings import Settings

    out = tmp_path / "out"
    result = run_pipeline(run2d, out, Settings(), parts="4-5")
    assert result.counts()["done"] == 2
    manifest = json.loads((out / "manifest.json").read_text())
    listed = [a for names in manifest["arrays"].values() for a in names]
    assert {"Vor", "vorticity", *COHERENT} <= set(listed)
    script = pv.write_view_script(out, array="vorticity", threshold="coherent")
    s = _settings(script)
    assert s["KIND"] == "diverging" and s["THRESHOLD"] == ["coherent", 1.0, 1.0]
    pngs = pv.run_view_script(script, tmp_path / "png")
    assert [p.name for p in pngs] == [
        "CaseOpenFtMove_vorticity_coherent_0004.png",
        "CaseOpenFtMove_vorticity_coherent_0005.png",
    ]
    for png in pngs:
        fraction, colours = _png_stats(png)
        assert fraction > 0.05 and colours >= 20, (png, fraction, colours)
    categorical = _settings(pv.write_view_script(out, array="coherent"))
    assert categorical["KIND"] == "categorical"
    proc = _pvcheck(out, pvbatch, "--png", str(tmp_path / "check.png"))
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert f"{len(listed)} stage arrays" in proc.stdout or "stage arrays" in proc.stdout
    assert "coherent threshold keeps the" in proc.stdout and "vorticity render" in proc.stdout


def test_a_display_with_no_server_counts_as_none(tmp_path, monkeypatch):
    """A DISPLAY left set with no server behind it: pvbatch must go through xvfb-run then.

    Trusting the variable, pvbatch finds no server and dies with "bad X server connection"
    (exit 134). A display is usable only when its X socket accepts a connection; a socket
    file left behind by a dead server does not count. Under xvfb-run, Xvfb gets
    ``-noreset`` (see pv.XVFB_ARGS).
    """
    import socket

    monkeypatch.setattr(pv, "X11_SOCKET_DIR", str(tmp_path))
    for display in (None, "", "not a display", ":7", ":7.0"):
        assert not pv.display_usable(display), display
    server = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    server.bind(str(tmp_path / "X7"))
    server.listen(16)  # connections are never accepted: room for all of them in the backlog
    try:
        assert pv.display_usable(":7")
        assert pv.display_usable(":7.0")
        assert pv.display_usable("unix:7")
        assert not pv.display_usable(":8")
        if shutil.which("pvbatch") and shutil.which("xvfb-run"):
            monkeypatch.setenv("DISPLAY", ":8")
            cmd = pv._pvbatch_command()
            assert Path(cmd[0]).name == "xvfb-run"
            assert "-noreset" in cmd[cmd.index("-s") + 1]
            monkeypatch.setenv("DISPLAY", ":7")
            assert Path(pv._pvbatch_command()[0]).name == "pvbatch"
    finally:
        server.close()
    assert (tmp_path / "X7").exists()  # the stale socket file of a dead server
    assert not pv.display_usable(":7")
