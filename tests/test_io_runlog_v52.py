"""Logs of a v5.2 GPU run (another project's files): Run.csv with ';' inside a field, Run.out."""

from __future__ import annotations

import shutil

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dsph_post.errors import InputError
from dsph_post.io import casexml, runlog

CONFIGURATION = (
    "CaseKfric46 - 3D - mDBC(DBC vel=0 - FastSingle) - Symplectic - Wendland - "
    "Visco_Laminar+SPS(1e-06b1) - DDT3(0.1) - Shifting(NoFixed;-2;2.75;Full) - Ft-CHRONO - "
    "RhopOut(700-1300)"
)


@pytest.fixture(scope="module")
def v52(dsph_data):
    return dsph_data / "v5.2-pydsphtools-files"


def test_v52_run_csv_with_the_separator_inside_configuration(v52):
    header = (v52 / "Run.csv").read_text().splitlines()[0].lstrip("#").split(";")
    row = (v52 / "Run.csv").read_text().splitlines()[1].split(";")
    assert (len(header), len(row)) == (45, 48)  # what the issue saw
    values = runlog.read_run_csv(v52 / "Run.csv").values
    assert list(values) == header
    assert values["Configuration"] == CONFIGURATION
    # Fields before Configuration are matched from the start of the row...
    assert values["RunName"] == "CaseKfric46"
    assert values["Rcode-VersionInfo"] == "ivflp27j-DualSPHysics5 v5.2.254 beta (04-10-2022)"
    assert values["Np"] == 17291434
    assert values["Steps"] == 312331
    assert values["GPIPS"] is None  # empty in this GPU run
    assert values["PhysicalTime"] == 7.500006
    assert values["PartFiles"] == 501
    assert values["Hardware"] == 'Gpu_0?="Tesla V100-PCIE-16GB"'
    assert values["RunMode"] == "CellsFull - Pos-Cell - Single-GPU"
    # ... and those after it from the end.
    assert values["Nbound"] == 7391434 and values["Nfixed"] == 7391084
    assert values["Dp"] == 0.003 and values["H"] == 0.005196
    assert values["CF-Forces"] == 85493.3
    assert values["SU-Chrono"] == 2361.72
    assert values["SU-InOut"] == 0


def test_v52_gpu_run_out(v52):
    log = runlog.read_run_out(v52 / "Run.out")
    t = log.table
    assert list(t["part"]) == list(range(501))
    assert t["np"].iloc[0] == 17291434 and t["time"].iloc[0] == 0.0
    assert t["time"].iloc[1] == 0.015004 and t["total_steps"].iloc[1] == 492
    assert t["steps"].iloc[1] == 492 and t["run_seconds_per_second"].iloc[1] == 9984.92
    assert t["time"].iloc[500] == 7.500006 and t["total_steps"].iloc[500] == 312331
    m = log.meta
    assert m["Kernel"] == "Wendland" and m["Viscosity"] == "Laminar+SPS"
    assert m["Visco"] == 1e-06 and m["ViscoBoundFactor"] == 1
    assert m["Gravity"] == (0.0, 0.0, -9.81)
    assert (m["CaseNp"], m["CaseNfixed"], m["CaseNfloat"], m["CaseNfluid"]) == (
        17291434,
        7391084,
        350,
        9900000,
    )
    assert m["Dp"] == 0.003 and m["KernelH"] == 0.005196 and m["CteB"] == 166489.7
    assert m["TimePart"] == 0.015 and m["SlipMode"] == "DBC vel=0"
    assert m["Wendland.awen"] == 2977845
    assert m["PART files"] == 501 and m["Steps of simulation"] == 312331
    assert m["Total Runtime"] == 100871.765625
    # The log and the summary row describe the same run.
    summary = runlog.read_run_csv(v52 / "Run.csv").values
    assert summary["PhysicalTime"] == t["time"].iloc[-1]
    assert summary["Steps"] == t["total_steps"].iloc[-1] == m["Steps of simulation"]
    assert summary["PartFiles"] == len(t) == m["PART files"]
    assert summary["Np"] == m["CaseNp"] and summary["TTotal"] == m["Total Runtime"]


def test_run_out_values_agree_with_the_case_xml(run2d):
    """The v5.0 run's log prints the parameters its case XML holds."""
    m = runlog.read_run_out(run2d / "Run.out").meta
    c = casexml.read_case_xml(run2d / "CaseOpenFtMove.xml")
    assert m["Visco"] == c.visco and m["ViscoBoundFactor"] == c.visco_bound_factor
    assert m["Gravity"] == c.gravity and m["Kernel"] == c.kernel_name.capitalize()
    assert m["CaseNp"] == c.casenp and m["CaseNfloat"] == c.casenfloat
    assert m["PeriodicXinc"] == pytest.approx(c.periodic[0]) and m["PeriodicXinc"][0] == -3.02
    assert m["TimePart"] == c.time_out
    assert m["Symmetry"] is False and m["PART files"] == 101


HEADER = "#RunName;Np;Hardware;Configuration;Dp;H\n"


@pytest.mark.parametrize(
    "row, expect",
    [
        ("A;5;CPU;x - y;0.1;0.2\n", "x - y"),
        ("A;5;CPU;x(1;2) - y(3;4;5);0.1;0.2\n", "x(1;2) - y(3;4;5)"),
        ("A;5;CPU;x(1;2);0.1;0.2;\n", "x(1;2)"),  # a trailing separator is not a field
    ],
)
def test_run_csv_fields_anchored_from_both_ends(tmp_path, row, expect):
    p = tmp_path / "Run.csv"
    p.write_text(HEADER + row)
    values = runlog.read_run_csv(p).values
    assert values == {
        "RunName": "A",
        "Np": 5,
        "Hardware": "CPU",
        "Configuration": expect,
        "Dp": 0.1,
        "H": 0.2,
    }


@pytest.mark.parametrize(
    "text, message",
    [
        (HEADER + "A;5;CPU;x;0.1\n", "line 2 has 5 fields, the header 6"),
        ("#A;B\n1;2;3\n", "line 2 has 3 fields, the header 2 .and no Configuration"),
        (HEADER + "A;5;CPU;x;0.1;0.2\nB;5;CPU;x;0.1;0.2\n", "one row of values, found 2"),
        ("", "empty"),
        ("just text\n", "no ';'-separated header"),
    ],
)
def test_run_csv_that_cannot_be_read(tmp_path, text, message):
    p = tmp_path / "Run.csv"
    p.write_text(text)
    with pytest.raises(InputError, match=message) as err:
        runlog.read_run_csv(p)
    assert "Run.csv" in str(err.value)


@settings(max_examples=150, deadline=None)
@given(
    text=st.text(alphabet=st.sampled_from(list('Part_0123456789;.,=:()"# -\nabcEe')), max_size=300)
)
def test_any_text_reads_or_fails_with_a_named_error(tmp_path_factory, text):
    """Whatever a log holds, the readers return or raise InputError naming the file."""
    folder = tmp_path_factory.mktemp("log")
    for name, reader in (("Run.csv", runlog.read_run_csv), ("Run.out", runlog.read_run_out)):
        p = folder / name
        p.write_text(text)
        try:
            reader(p)
        except InputError as exc:
            assert name in str(exc)


def test_unreadable_logs_do_not_stop_info_or_run(dsph_data, tmp_path):
    """A Run.out / Run.csv that cannot be read beside the parts: info and run still work."""
    from click.testing import CliRunner

    from dsph_post.cli import main

    folder = tmp_path / "run"
    folder.mkdir()
    shutil.copy(dsph_data / "v5.2-pydsphtools-files" / "Part_0000.bi4", folder)
    (folder / "Run.out").write_bytes(b"\x00\x01 not a log")
    (folder / "Run.csv").write_text("#A;B\n1;2;3\n")
    info = CliRunner().invoke(main, ["info", str(folder)])
    assert info.exit_code == 0, info.output
    assert "times from file" in info.output
    run = CliRunner().invoke(main, ["run", str(folder), "-o", str(tmp_path / "out")])
    assert run.exit_code == 0, run.output
    assert "1 part(s) processed" in run.output
