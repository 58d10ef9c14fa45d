"""The case XML checked against the constants the run's bi4 files store (issue 27, defect 8).

A wrong h, a 3D case XML for a 2D run or another case's XML beside the parts used to exit 0,
mostly without a warning. Each modified XML is a copy in ``tmp_path`` beside links to the
shared run's ``data/`` (the shared data is never written).
"""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import pytest
from click.testing import CliRunner

from dsph_post.cli import EXIT_BAD_INPUT, main
from dsph_post.errors import InputError
from dsph_post.io import bi4, casexml
from dsph_post.io.discover import discover

V50 = "v5.0-CaseOpenFtMove_out"
V54 = "v5.4-CaseSloshingMotion_dp0.004_out"


def _run_with_xml(tmp_path: Path, run: Path, xml_text: str, name: str | None = None) -> Path:
    """A run folder in ``tmp_path``: a link to ``run/data`` and the given case XML."""
    out = tmp_path / run.name
    out.mkdir()
    (out / "data").symlink_to(run / "data")
    xml = next(p for p in run.glob("*.xml"))
    (out / (name or xml.name)).write_text(xml_text)
    return out


def _xml_text(run: Path) -> str:
    return next(p for p in run.glob("*.xml")).read_text()


def _set(text: str, tag: str, value: str) -> str:
    """``text`` with ``<tag value="...">`` in execution/constants set to ``value``."""
    head, sep, execution = text.partition("<execution>")
    pattern = re.compile(rf'(<{tag} value=")[^"]*(")')
    assert sep and len(pattern.findall(execution)) == 1, tag
    return head + sep + pattern.sub(rf"\g<1>{value}\g<2>", execution)


@pytest.mark.parametrize("folder", [V50, V54, "v5.0-CasePendulum_out-3d"])
def test_the_runs_own_xml_agrees_with_its_parts(dsph_data: Path, folder: str):
    from dsph_post.io import crosscheck

    run = dsph_data / folder
    rd = discover(run)
    assert rd.constants_source.suffix == ".xml"
    xml = casexml.read_case_xml(rd.constants_source)
    part = bi4.read_part_constants(sorted((run / "data").glob("Part_0*.bi4"))[0])
    head = bi4.read_head(run / "data" / "Part_Head.ibi4")
    assert crosscheck.differences(xml, part) == [] and crosscheck.differences(xml, head) == []


def test_a_wrong_h_is_refused_naming_both_files(dsph_data: Path, tmp_path: Path):
    run = dsph_data / V50
    out = _run_with_xml(tmp_path, run, _set(_xml_text(run), "h", "0.03"))
    with pytest.raises(InputError) as err:
        discover(out)
    message = str(err.value)
    assert str(out / "CaseOpenFtMove.xml") in message
    assert "Part_0000.bi4" in message
    assert "h 0.03 against 0.02828427032" in message
    assert "dp" not in message.split("stores: ")[1].split("(this file")[0]


def test_h_within_round_off_is_accepted(dsph_data: Path, tmp_path: Path):
    run = dsph_data / V50
    out = _run_with_xml(tmp_path, run, _set(_xml_text(run), "h", "0.0282842715"))
    rd = discover(out)
    assert rd.constants.h == 0.0282842715


def test_a_3d_xml_for_a_2d_run_is_refused(dsph_data: Path, tmp_path: Path):
    run = dsph_data / V54
    out = _run_with_xml(tmp_path, run, _set(_xml_text(run), "data2d", "false"))
    with pytest.raises(InputError, match=r"dimension 3D against 2D"):
        discover(out)


def test_another_cases_xml_is_refused(dsph_data: Path, tmp_path: Path):
    """The v5.4 tank's XML beside the v5.0 run's parts: counts, h, dp, B and masses differ."""
    out = _run_with_xml(
        tmp_path, dsph_data / V50, _xml_text(dsph_data / V54), name="CaseOpenFtMove.xml"
    )
    with pytest.raises(InputError) as err:
        discover(out)
    message = str(err.value)
    assert "particle counts (fixed 0 against 151, moving 704 against 44" in message
    assert "h 0.0052000067 against 0.02828427032" in message
    assert "dp 0.004 against 0.02" in message
    assert "period vectors none against (-3.02, 0, 0)" in message


def test_case_option_with_another_cases_xml_is_refused(dsph_data: Path, tmp_path: Path):
    """``--case`` is checked the same way, against Part_Head.ibi4 for a PartVTK folder."""
    wrong = tmp_path / "Other.xml"
    shutil.copy(next((dsph_data / V54).glob("*.xml")), wrong)
    with pytest.raises(InputError, match=r"Part_0000\.bi4 stores: .*particle counts"):
        discover(dsph_data / V50, case=wrong)
    # the PartVTK folder alone: the head of its run is the reference
    with pytest.raises(InputError, match=r"Part_Head\.ibi4 stores: .*particle counts"):
        discover(dsph_data / V50 / "particles", case=wrong)


def test_the_cli_exits_2_with_one_line(dsph_data: Path, tmp_path: Path):
    run = dsph_data / V50
    out = _run_with_xml(tmp_path, run, _set(_xml_text(run), "rhop0", "1025"))
    result = CliRunner().invoke(main, ["info", str(out)])
    assert result.exit_code == EXIT_BAD_INPUT, result.output
    assert "rho0 1025 against 1000" in result.output
    assert "Traceback" not in result.output
