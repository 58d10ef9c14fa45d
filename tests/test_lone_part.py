"""A bi4 part on its own: constants from the part itself, extra arrays carried to the .vtp.

The parts are copied alone into ``tmp_path`` (no case XML, no Part_Head.ibi4 beside them),
as a user does who keeps only ``data/Part_XXXX.bi4`` of a run.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from dsph_post.batch import process_part
from dsph_post.cli import main
from dsph_post.errors import InputError
from dsph_post.io import bi4, casexml, jbinary
from dsph_post.io.discover import discover
from dsph_post.io.vtp import read_vtp
from dsph_post.settings import Settings
from dsph_post.stages import plan

#: (run folder, part, case XML) of the real runs whose part is tested alone.
REAL = {
    "v5.0": ("v5.0-CaseOpenFtMove_out", "data/Part_0005.bi4", "CaseOpenFtMove.xml"),
    "v5.4": ("v5.4-CaseSloshingMotion_dp0.004_out", "data/Part_0010.bi4", "CaseSloshingMotion.xml"),
}
V52_PART = "v5.2-pydsphtools-files/Part_0000.bi4"

#: What the part holds, under its bi4 names.
HELD = ("H", "Dp", "B", "Gamma", "Rhop0", "MassFluid", "MassBound", "CaseNfixed", "CaseNmoving")
HELD += ("CaseNfloat", "CaseNfluid", "Data2d", "Data2dPosY", "PeriMode", "PeriXinc")
HELD += ("CasePosMin", "CasePosMax", "CaseName")
#: What a case XML or Part_Head.ibi4 holds and a part does not (the head's names).
NOT_HELD = ("Kernel", "ViscoType", "ViscoValue", "ViscoBoundFactor", "Gravity", "TimeOut")

#: Constants a part and a case XML both give.
SHARED = ("h", "dp", "b", "gamma", "rho0", "massfluid", "massbound")
SAME = ("casenfixed", "casenmoving", "casenfloat", "casenfluid", "data2d", "data2d_posy")
SAME += ("periodic", "domain_min", "domain_max", "case_name")

DISC_INT = ("disc_count", "disc_first", "disc_status")
DISC_FLOAT = ("disc_sigma", "disc_threshold")


def invoke(*args):
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


def lone_copy(src: Path, folder: Path) -> Path:
    folder.mkdir()
    shutil.copy(src, folder)
    return folder / src.name


@pytest.mark.parametrize("name", [*REAL, "v5.2"])
def test_what_a_part_holds(dsph_data, name):
    """The part's root values: the case constants, but no kernel, viscosity, gravity, mk."""
    path = dsph_data / (V52_PART if name == "v5.2" else "/".join(REAL[name][:2]))
    root = jbinary.read_jbd(path)
    step = root.items[0]
    assert set(HELD) <= set(root.values)
    for absent in NOT_HELD:
        assert absent not in root.values and absent not in step.values, absent
    assert [it.name for it in root.items] == [step.name]  # no MkBlocks item
    assert not any("visco" in k.lower() or "kernel" in k.lower() for k in root.values)
    # peek_jbd reads the same values without the particles.
    assert jbinary.peek_jbd(path, "JPartDataBi4").values == root.values


@pytest.mark.parametrize("name", list(REAL))
def test_constants_from_the_part_equal_the_case_xml(dsph_data, name):
    run, part, xml = REAL[name]
    from_part = bi4.read_part_constants(dsph_data / run / part)
    from_xml = casexml.read_case_xml(dsph_data / run / xml)
    for key in SHARED:
        got, want = getattr(from_part, key), getattr(from_xml, key)
        # The part stores what the solver used: the XML's value, or its float32 rounding
        # (h 0.02828427031636238 for 0.028284271247, MassBound 0.4000000059604645 for 0.4).
        assert got in (want, float(np.float32(want))), (key, got, want)
    for key in SAME:
        got, want = getattr(from_part, key), getattr(from_xml, key)
        if key.startswith("domain_"):  # the solver's limits, to the last bit or so
            assert got == pytest.approx(want, rel=1e-15, abs=1e-15), key
        else:
            assert got == want, key
    assert from_part.casenp == from_xml.casenp
    idp = np.arange(from_xml.casenp)
    assert np.array_equal(from_part.type_from_idp(idp), from_xml.type_from_idp(idp))
    assert from_part.mk_blocks == () and from_part.time_out is None
    floating = ("masspart",) if from_xml.casenfloat else ()
    assert from_part.assumed == bi4.PART_ASSUMED + floating
    assert from_part.source == dsph_data / run / part


def test_constants_from_the_part_equal_part_head(run2d):
    """Head and part are both written by the solver: every shared constant is equal."""
    head = bi4.read_head(run2d / "data" / "Part_Head.ibi4")
    part = bi4.read_part_constants(run2d / "data" / "Part_0005.bi4")
    for key in SHARED + SAME:
        assert getattr(part, key) == getattr(head, key), key
    assert head.periodic == ((-3.0199999999999996, 0.0, 0.0),)


@pytest.mark.parametrize("name", list(REAL))
def test_run_on_a_lone_part_gives_the_case_xml_results(dsph_data, tmp_path, name):
    """The discontinuities of a lone part are those found with the case XML.

    They need only h, the masses and the equation of state (the kernel, viscosity and
    gravity matter to later stages). Two differences are expected and checked: sigma and
    the threshold scale with the masses, which the part holds float32-rounded (relative
    1.5e-8 in v5.0, 4.7e-8 in v5.4); and a neighbour at exactly 2h in the case XML's h
    (the lattice diagonal 2 sqrt(2) dp = 2h of the v5.0 run, h = sqrt(2) dp) is beyond 2h
    of the part's float32 h, so its particle's sequence is one shorter.
    """
    run, part, xml = REAL[name]
    lone = lone_copy(dsph_data / run / part, tmp_path / "lone")
    alone = discover(lone.parent)
    assert alone.constants_source == lone
    assert any("--case FILE" in w and "kernel" in w for w in alone.warnings)
    with_xml = discover(lone.parent, case=dsph_data / run / xml)
    assert with_xml.constants_source == dsph_data / run / xml
    assert not any("--case FILE" in w for w in with_xml.warnings)
    stages = plan(None)
    paper = Settings().update({"discontinuities": {"method": "paper"}})  # sigma scales exactly
    a = process_part(alone, alone.parts[0], paper, stages)
    b = process_part(with_xml, with_xml.parts[0], paper, stages)
    assert np.array_equal(a.frame.ptype, b.frame.ptype)
    assert np.array_equal(a.frame.press, b.frame.press)  # B, gamma, rho0 equal
    ratio = alone.constants.massfluid / with_xml.constants.massfluid
    assert 0 < abs(ratio - 1) < 6e-8  # float32 rounding: 0.4 -> 0.4000000059604645
    assert np.allclose(a.frame.mass, b.frame.mass * ratio, rtol=1e-15, atol=0)
    for key in DISC_INT:
        assert np.array_equal(a.arrays[key], b.arrays[key]), key
    same_sequence = a.arrays["seq_len"] == b.arrays["seq_len"]
    for key in DISC_FLOAT:  # they scale with the masses, exactly where the sequences agree
        x, y = a.arrays[key], b.arrays[key]
        assert np.array_equal(np.isnan(x), np.isnan(y)), key
        assert np.allclose(
            x[same_sequence], y[same_sequence] * ratio, rtol=1e-12, atol=0, equal_nan=True
        ), key
    # seq_len: shorter exactly by the case-XML neighbours beyond the part's 2h.
    neigh = b.results["neighbours"]
    beyond = neigh.distances > 2 * alone.constants.h
    per_centre = np.add.reduceat(beyond, neigh.offsets[:-1]) if beyond.size else 0
    shorter = np.zeros(b.frame.n, dtype=np.int64)
    shorter[neigh.centres] = per_centre
    assert np.array_equal(b.arrays["seq_len"] - a.arrays["seq_len"], shorter)
    assert shorter.sum() == {"v5.0": 2, "v5.4": 0}[name]


@pytest.fixture()
def v52_alone(dsph_data, tmp_path) -> Path:
    """The shared v5.2 part alone in a folder."""
    return lone_copy(dsph_data / V52_PART, tmp_path / "v52").parent


def test_info_on_the_lone_v52_part(v52_alone):
    result = invoke("info", v52_alone)
    assert result.exit_code == 0, result.output
    out = result.output
    assert "case        Hydrostatic" in out
    assert f"constants   from {v52_alone / 'Part_0000.bi4'}" in out
    assert "15844 particles: 10144 fixed, 0 moving, 0 floating, 5700 fluid" in out
    assert "GradPres" in out.split("fields")[1].splitlines()[0]
    warning = [ln for ln in out.splitlines() if "Part_0000.bi4 itself" in ln]
    assert len(warning) == 1, out
    for needle in ("no kernel", "Visco", "ViscoBoundFactor", "gravity", "kernel Wendland"):
        assert needle in warning[0], needle
    assert "the accelerations" in warning[0] and "--case FILE" in warning[0]
    assert "input.case" in warning[0]


def test_run_on_the_lone_v52_part(dsph_data, v52_alone, tmp_path):
    out = tmp_path / "out"
    result = invoke("run", v52_alone, "-o", out)
    assert result.exit_code == 0, result.output
    assert "1 part(s) processed" in result.output
    assert "dsph-post: warning: constants from the bi4 part Part_0000.bi4 itself" in result.output
    points, arrays, _ = read_vtp(out / "vtp" / "Hydrostatic_0000.vtp")
    assert len(points) == 15844
    assert int(np.count_nonzero(arrays["Type"] == 3)) == 5700
    raw = bi4.read(dsph_data / V52_PART)
    order = np.argsort(raw.arrays["idp"])
    assert arrays["GradPres"].shape == (15844, 3) and arrays["GradPres"].dtype == np.float32
    assert np.array_equal(arrays["GradPres"], raw.arrays["GradPres"][order])
    assert "disc_count" in arrays and "Mk" not in arrays  # no mk blocks in a part
    manifest = json.loads((out / "manifest.json").read_text())
    assert any("Part_0000.bi4 itself" in w for w in manifest["warnings"])
    assert manifest["constants"]["kernel"] == "wendland"
    assert manifest["constants"]["h"] == raw.meta["h"]


def test_extra_arrays_reach_the_vtp_by_idp(dsph_data, tmp_path):
    """Extra arrays of a bi4 part (any numeric type) land in the .vtp, sorted by Idp."""
    run, part, _ = REAL["v5.4"]
    root = jbinary.read_jbd(dsph_data / run / part)
    item = root.items[0]
    idp = item.arrays["Idp"]
    ids = idp.astype(np.float64)
    grad = np.stack([ids * 1.5, -ids * 0.25, ids + 0.5], axis=1).astype(np.float32)
    item.set_array("GradPres", jbinary.T_FLOAT3, grad)
    item.set_array("Flag", jbinary.T_USHORT, (idp % 7).astype(np.uint16))
    folder = tmp_path / "extra"
    folder.mkdir()
    jbinary.write_jbd(folder / "Part_0010.bi4", root)
    out = tmp_path / "out"
    result = invoke("run", folder, "-o", out, "--stages", "neighbours")
    assert result.exit_code == 0, result.output
    _, arrays, _ = read_vtp(out / "vtp" / "CaseSloshingMotion_0010.vtp")
    ids = arrays["Idp"].astype(np.float64)
    assert np.array_equal(arrays["GradPres"], np.stack([ids * 1.5, -ids * 0.25, ids + 0.5], 1))
    assert arrays["Flag"].dtype == np.uint16
    assert np.array_equal(arrays["Flag"], arrays["Idp"] % 7)


def test_case_option_takes_a_part(dsph_data, allvars, tmp_path):
    """--case PART.bi4 gives a folder of PartVTK files the constants of that part."""
    folder = tmp_path / "vtk"
    folder.mkdir()
    shutil.copy(allvars / "vtkAll_0050.vtk", folder)
    assert discover(folder).constants is None
    run = discover(folder, case=allvars / "Part_0050.bi4")
    assert run.constants_source == allvars / "Part_0050.bi4"
    assert run.constants.h == bi4.read(allvars / "Part_0050.bi4").meta["h"]
    assert any("Part_0050.bi4 itself" in w for w in run.warnings)


def test_sources_keep_their_order(run2d, tmp_path):
    """The case XML before Part_Head.ibi4 before the part, whatever sits beside them."""
    folder = tmp_path / "run"
    (folder / "data").mkdir(parents=True)
    shutil.copy(run2d / "data" / "Part_0005.bi4", folder / "data")
    assert discover(folder).constants_source == folder / "data" / "Part_0005.bi4"
    shutil.copy(run2d / "data" / "Part_Head.ibi4", folder / "data")
    run = discover(folder)
    assert run.constants_source == folder / "data" / "Part_Head.ibi4"
    head_warning = [w for w in run.warnings if "Part_Head.ibi4, which holds no" in w]
    assert len(head_warning) == 1 and "kernel" in head_warning[0]
    assert "floating masspart" in head_warning[0]  # the case has floating bodies
    shutil.copy(run2d / "CaseOpenFtMove.xml", folder)
    run = discover(folder)
    assert run.constants_source == folder / "CaseOpenFtMove.xml"
    assert not any("holds no" in w for w in run.warnings)


def test_a_part_that_cannot_give_constants(run2d, tmp_path):
    """A part cut inside its case values: no constants, named in the warnings and the error."""
    blob = (run2d / "data" / "Part_0005.bi4").read_bytes()
    folder = tmp_path / "cut"
    folder.mkdir()
    (folder / "Part_0005.bi4").write_bytes(blob[:300])
    with pytest.raises(InputError, match="more content than the file holds"):
        jbinary.peek_jbd(folder / "Part_0005.bi4")
    run = discover(folder)
    assert run.constants is None
    assert any(w.startswith("no constants from the bi4 parts:") for w in run.warnings)
    result = invoke("run", folder, "-o", tmp_path / "out")
    assert result.exit_code == 2
    assert "no case constants" in result.output and "Traceback" not in result.output
