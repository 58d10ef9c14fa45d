"""The ParaView reader plugin (dsph_post/paraview_plugin): a run directory opened directly.

The reading half (``runfiles``) is checked against ``dp.read`` in the project's Python; the
plugin itself in the real ParaView through ``.ci/pvplugin.py`` under pvbatch (skips without
pvbatch on a developer's machine, FAILS in CI, where .ci/paraview_check.sh installs it).
"""

# ruff: noqa: F811  (pvbatch: the fixture imported from test_paraview)

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from test_paraview import make_output, pvbatch  # noqa: F401 (fixture)

import dsph_post as dp
from dsph_post import paraview as pv
from dsph_post.paraview_plugin import runfiles

ROOT = Path(__file__).resolve().parents[1]
PVPLUGIN = ROOT / ".ci" / "pvplugin.py"
TANK = "v5.4-CaseSloshingMotion_dp0.004_out"
DAMBREAK = "v5.4-CaseDambreak3D_dp0.02_out"
INPUTS = ["Idp", "Vel", "Rhop", "Press", "Mass", "Type", "Mk"]


def _pvplugin(command, target: Path, tmp_path: Path, steps: str = "all") -> dict:
    out = tmp_path / "plugin.json"
    cmd = [
        *command,
        str(PVPLUGIN),
        str(target),
        "--plugin",
        str(pv.plugin_file()),
        "--json",
        str(out),
    ]
    cmd += ["--steps", steps]
    proc = pv.run_pvbatch(cmd, timeout=600)
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-3000:]
    return json.loads(out.read_text())


def _reference(run_dir: Path, number: int) -> tuple[float, np.ndarray, dict]:
    """``dp.read`` of the part's bi4 file: the series the plugin reads.

    (``dp.read(run_dir, part=...)`` also merges the PartVTK files beside the bi4 parts, whose
    float32 ``Press`` replaces the equation of state's; the plugin reads the bi4 parts only.)
    """
    entry = dp.open_run(run_dir).entry(number)
    assert entry.path.suffix == ".bi4"
    part = dp.read(entry.path)
    return part.time, part.pos, part.arrays()


def test_plugin_path_is_printed_and_is_the_shipped_file():
    proc = subprocess.run(
        [sys.executable, "-m", "dsph_post.cli", "paraview", "--plugin-path"],
        capture_output=True,
        text=True,
        check=False,
    )
    if proc.returncode != 0 or not proc.stdout.strip():  # the module may have no __main__
        from click.testing import CliRunner

        from dsph_post.cli import main

        res = CliRunner().invoke(main, ["paraview", "--plugin-path"])
        assert res.exit_code == 0, res.output
        printed = res.output.strip()
    else:
        printed = proc.stdout.strip()
    path = Path(printed)
    assert path == pv.plugin_file()
    assert path.is_file() and path.suffix == ".py"
    text = path.read_text()
    assert "smproxy.reader" in text and "DsphPostReader" in text


def test_paraview_without_out_dir_or_plugin_path_is_a_usage_error():
    from click.testing import CliRunner

    from dsph_post.cli import main

    res = CliRunner().invoke(main, ["paraview"])
    assert res.exit_code == 2
    assert "OUT_DIR" in res.output


@pytest.mark.realdata
@pytest.mark.parametrize(
    "name, opener", [(TANK, "CaseSloshingMotion.xml"), (DAMBREAK, "data/Part_0010.bi4")]
)
def test_runfiles_equal_dp_read(dsph_data: Path, name: str, opener: str):
    run_dir = dsph_data / name
    run = runfiles.open_path(str(run_dir / opener))
    listed = dp.open_run(run_dir)
    assert run["numbers"] == list(listed.parts)
    assert run["times"] == [float(t) for t in listed.times]
    for index in (0, len(run["numbers"]) - 1):
        pos, arrays, time = runfiles.bi4_arrays(run, index)
        t_ref, pos_ref, ref = _reference(run_dir, run["numbers"][index])
        assert time == t_ref == run["times"][index]
        np.testing.assert_array_equal(pos, pos_ref)
        assert list(arrays) == INPUTS
        for key in INPUTS:
            np.testing.assert_array_equal(arrays[key], ref[key], err_msg=key)


def test_runfiles_names_what_is_wrong(tmp_path: Path):
    with pytest.raises(runfiles.ReaderError, match="no such file"):
        runfiles.open_path(str(tmp_path / "nothing.bi4"))
    (tmp_path / "Case.xml").write_text("<case/>")
    with pytest.raises(runfiles.ReaderError, match="no Part_XXXX.bi4"):
        runfiles.open_path(str(tmp_path / "Case.xml"))
    (tmp_path / "manifest.json").write_text("{}")
    with pytest.raises(runfiles.ReaderError, match="not a dsph-post manifest"):
        runfiles.open_path(str(tmp_path / "manifest.json"))


@pytest.mark.slow
@pytest.mark.realdata
@pytest.mark.parametrize(
    "name, opener", [(TANK, "CaseSloshingMotion.xml"), (DAMBREAK, "CaseDambreak.xml")]
)
def test_pvbatch_plugin_opens_a_run_directory(
    dsph_data: Path, pvbatch, tmp_path: Path, name: str, opener: str
):
    """Times equal the run's part times; points, arrays and values equal dp.read."""
    run_dir = dsph_data / name
    got = _pvplugin(pvbatch, run_dir / opener, tmp_path, steps="first-last")
    listed = dp.open_run(run_dir)
    assert got["times"] == [float(t) for t in listed.times]  # exact: the same doubles
    numbers = list(listed.parts)
    for step in got["steps"]:
        number = numbers[got["times"].index(step["time"])]
        t_ref, pos_ref, ref = _reference(run_dir, number)
        assert step["class"] == "vtkPolyData"
        assert step["data_time"] == t_ref
        assert step["points"] == step["verts"] == pos_ref.shape[0]
        assert step["points_sum"] == pytest.approx(float(pos_ref.sum()), rel=1e-12)
        assert list(step["arrays"]) == INPUTS
        for key in INPUTS:
            values = np.asarray(ref[key], dtype=np.float64)
            arr = step["arrays"][key]
            assert arr["tuples"] == values.shape[0], key
            assert arr["components"] == (1 if values.ndim == 1 else values.shape[1]), key
            assert arr["sum"] == pytest.approx(float(np.nansum(values)), rel=1e-12), key


@pytest.mark.slow
def test_pvbatch_plugin_opens_an_output_folder_with_its_stage_arrays(tmp_path: Path, pvbatch):
    out = make_output(tmp_path / "out", coherent=True)
    manifest = json.loads((out / "manifest.json").read_text())
    got = _pvplugin(pvbatch, out / "manifest.json", tmp_path)
    assert got["times"] == [p["time"] for p in manifest["parts"]]
    stage = [a for names in manifest["arrays"].values() for a in names]
    for step, part in zip(got["steps"], manifest["parts"], strict=True):
        assert step["points"] == part["n_particles"]
        assert step["data_time"] == part["time"]
        for name in stage:
            assert step["arrays"][name]["tuples"] == part["n_particles"], name


@pytest.mark.slow
def test_pvbatch_plugin_reports_a_bad_file_in_the_output_window(tmp_path: Path, pvbatch):
    bad = tmp_path / "Part_0000.bi4"
    bad.write_bytes(b"not a part at all")
    cmd = [*pvbatch, str(PVPLUGIN), str(bad), "--plugin", str(pv.plugin_file())]
    proc = pv.run_pvbatch(cmd, timeout=600)
    text = proc.stdout + proc.stderr
    assert proc.returncode != 0
    assert "dsph-post reader:" in text and str(bad) in text
    assert "Traceback" not in text.split("dsph-post reader:")[0][-200:]
