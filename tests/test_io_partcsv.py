"""PartVTK CSV reader and writer: real files against the VTK, tiny files, bad input."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dsph_post.errors import InputError
from dsph_post.frame import RawPart, build_frame
from dsph_post.io import partcsv, partvtk

TINY = (
    "TimeStep [s];Np;Nbound;Nfixed;Nmoving;Nfloat;Nfluid\n"
    "0.250000;3;1;1;0;0;2\n"
    "\n"
    "Pos.x [m];Pos.y [m];Pos.z [m];Idp;Vel.x [m/s];Vel.y [m/s];Vel.z [m/s];Rhop [kg/m^3];Type;\n"
    "  1.0000000E-02;  0.0000000E+00;  2.0000000E-02;7;  1.5000000E+00;  0.0000000E+00; "
    "-2.5000000E-01;  1.0001000E+03;3;\n"
    "  3.0000000E-02;  0.0000000E+00;  4.0000000E-02;2;  0.0000000E+00;  0.0000000E+00;  "
    "0.0000000E+00;  9.9990000E+02;0;\n"
    "  5.0000000E-02;  0.0000000E+00;  6.0000000E-02;5; -1.0000000E+00;  0.0000000E+00;  "
    "3.0000000E+00;  1.0000000E+03;3;\n"
)


def write(tmp_path: Path, text: str, name: str = "csv_0042.csv") -> Path:
    path = tmp_path / name
    path.write_bytes(text.encode())
    return path


@pytest.mark.parametrize("sep", [";", ","])
def test_tiny_partvtk_csv(tmp_path, sep):
    raw = partcsv.read(write(tmp_path, TINY.replace(";", sep)))
    assert raw.fmt == "partcsv" and raw.part == 42 and raw.time == 0.25
    np.testing.assert_array_equal(
        raw.arrays["pos"], [[0.01, 0, 0.02], [0.03, 0, 0.04], [0.05, 0, 0.06]]
    )
    np.testing.assert_array_equal(raw.arrays["idp"], [7, 2, 5])
    np.testing.assert_array_equal(raw.arrays["vel"], [[1.5, 0, -0.25], [0, 0, 0], [-1, 0, 3]])
    np.testing.assert_array_equal(raw.arrays["rho"], [1000.1, 999.9, 1000.0])
    np.testing.assert_array_equal(raw.arrays["type"], [3, 0, 3])
    assert raw.arrays["idp"].dtype == np.uint32 and raw.arrays["type"].dtype == np.uint8
    assert raw.meta["sep"] == sep
    assert raw.meta["names"] == ["Pos", "Idp", "Vel", "Rhop", "Type"]
    assert raw.meta["units"] == {
        "Pos": "m", "Idp": None, "Vel": "m/s", "Rhop": "kg/m^3", "Type": None
    }  # fmt: skip
    hdr = partcsv.read_header(write(tmp_path, TINY.replace(";", sep)))
    assert hdr.sep == sep and hdr.time == 0.25 and hdr.data_line == 5
    assert hdr.units["Vel.z"] == "m/s" and hdr.summary["Nfluid"] == "2"


def test_solver_csv_without_summary(tmp_path):
    text = (
        "Pos.x [m];Pos.y [m];Pos.z [m];Idp;Vel.x [m/s];Vel.y [m/s];Vel.z [m/s];Rho [kg/m^3];"
        "Mk;Ace.x [m/s^2];Ace.y [m/s^2];Ace.z [m/s^2];\n"
        "1.0;2.0;3.0;11;0.5;0;0;1000.25;12;1;2;3;\n"
        "4.0;5.0;6.0;10;0;0;-0.5;999.75;13;4;5;6;\n"
    )
    raw = partcsv.read(write(tmp_path, text, "Part.csv"))
    assert raw.time is None and raw.part is None
    np.testing.assert_array_equal(raw.arrays["rho"], [1000.25, 999.75])
    np.testing.assert_array_equal(raw.arrays["mk"], [12, 13])
    np.testing.assert_array_equal(raw.arrays["Ace"], [[1, 2, 3], [4, 5, 6]])
    assert raw.meta["units"]["Ace"] == "m/s^2"
    assert partcsv.sniff(text.encode())


def test_sniff(run2d, allvars):
    assert partcsv.sniff(TINY.encode())
    assert partcsv.sniff((allvars / "csvFull_0050.csv").read_bytes()[:4096])
    assert not partcsv.sniff((run2d / "Run.csv").read_bytes()[:4096])
    assert not partcsv.sniff(b"#RunName;Np;\nx;1\n")
    assert not partcsv.sniff((run2d / "particles" / "PartFluid_0000.vtk").read_bytes()[:4096])
    assert not partcsv.sniff(b"a;b;c\n1;2;3\n")


# ---------------------------------------------------------------------------------------------
# Bad input
# ---------------------------------------------------------------------------------------------

LINES = TINY.split("\n")


def with_line(k: int, new: str) -> str:
    lines = list(LINES)
    lines[k] = new
    return "\n".join(lines)


BAD = [
    ("", "empty"),
    ("x y z\n1 2 3\n", "no ';' or ','"),
    (with_line(5, LINES[5] + "1;"), r"line 6: 10 fields, the header has 9 columns"),
    (with_line(5, LINES[5].replace(";0;", ";")), r"line 6: 8 fields"),
    (with_line(5, LINES[5].replace("9.9990000E+02", "  abc")), r"line 6, column 'Rhop': 'abc'"),
    (with_line(4, LINES[4].replace("-2.5000000E-01", "")), r"line 5, column 'Vel.z': empty"),
    (with_line(4, LINES[4].replace(";7;", ";7.5;")), r"line 5, column 'Idp': 7.5 is not an integ"),
    (with_line(4, LINES[4].replace(";7;", ";-7;")), r"line 5, column 'Idp': -7 is outside"),
    (with_line(3, LINES[3].replace("Vel.z [m/s];", "Foo;")), r"'Vel' is incomplete"),
    (with_line(3, LINES[3].replace("Idp", "Type")), "appears twice"),
    (with_line(1, "0.25;4;1;1;0;0;2"), "Np = 4 but the file has 3 rows"),
    (with_line(1, "0.25;3;1;1;0;0;1"), "Nfluid = 1 but the rows hold 2"),
    (with_line(1, "zero;3;1;1;0;0;2"), "TimeStep 'zero' is not a number"),
    (with_line(1, "0.25;3;1"), "3 summary values for the 7 names"),
    (with_line(5, ""), "blank line among the data rows"),
    ("\n".join(LINES[:2]), "ends before the column header"),
]


@pytest.mark.parametrize(("text", "message"), BAD)
def test_bad_input(tmp_path, text, message):
    path = write(tmp_path, text)
    with pytest.raises(InputError, match=message) as info:
        partcsv.read(path)
    assert info.value.path == path and str(path) in str(info.value)


def test_truncated_real_file_is_caught(allvars, tmp_path):
    data = (allvars / "csvFull_0050.csv").read_bytes()
    cut = data.rindex(b"\n", 0, len(data) // 2) + 1  # whole rows missing: Np disagrees
    with pytest.raises(InputError, match="Np = 7701 but the file has"):
        partcsv.read(write(tmp_path, data[:cut].decode()))
    with pytest.raises(InputError, match="fields, the header has 19 columns"):
        partcsv.read(write(tmp_path, data[: cut - 30].decode()))  # a row cut in the middle


# ---------------------------------------------------------------------------------------------
# Real files: CSV against the VTK of the same part
# ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def vtk_all(allvars):
    return partvtk.read(allvars / "vtkAll_0050.vtk")


def semicolon_copy(path: Path, tmp_path: Path) -> Path:
    # PartVTK's ';' output differs from its ',' output only in the separator (no value or
    # header holds either character), so the ';' file is the ',' file with them swapped.
    text = path.read_text()
    assert ";" not in text
    return write(tmp_path, text.replace(",", ";"), path.name)


def as_csv_digits(values: np.ndarray) -> np.ndarray:
    """Values as PartVTK prints them (%15.7E, 8 significant digits), parsed back."""
    flat = np.asarray(values, dtype=np.float64).ravel()
    text = (("%15.7E\n" * flat.size) % tuple(flat.tolist())).split()
    return np.array(text, dtype=np.float64).reshape(np.shape(values))


@pytest.mark.realdata
@pytest.mark.parametrize("sep", [",", ";"])
@pytest.mark.parametrize("name", ["csvFull_0050.csv", "csvComma_0050.csv"])
def test_csv_agrees_with_vtk_particle_by_particle(allvars, vtk_all, tmp_path, name, sep):
    path = allvars / name
    if sep == ";":
        path = semicolon_copy(path, tmp_path)
    raw = partcsv.read(path)
    assert raw.meta["sep"] == sep and raw.time == pytest.approx(0.500056) and raw.part == 50
    vtk = vtk_all.arrays
    if name.startswith("csvComma"):  # fluid only
        keep = vtk["type"] == 3
        vtk = {key: values[keep] for key, values in vtk.items()}
    order_vtk = np.argsort(vtk["idp"])
    order_csv = np.argsort(raw.arrays["idp"])
    np.testing.assert_array_equal(raw.arrays["idp"][order_csv], vtk["idp"][order_vtk])
    assert set(raw.arrays) <= set(vtk)
    for key, values in raw.arrays.items():
        expect = vtk[key][order_vtk]
        got = values[order_csv]
        if expect.dtype.kind == "f":
            np.testing.assert_array_equal(got, as_csv_digits(expect), err_msg=key)
            # ... and so within half a unit of the 8th significant digit of the float32.
            big = np.maximum(np.abs(expect), np.abs(got))
            scale = 10.0 ** np.floor(np.log10(np.maximum(big, 1e-300)))
            assert np.all(np.abs(got - expect) <= 0.5e-7 * scale * (1 + 1e-6)), key
        else:
            np.testing.assert_array_equal(got, expect, err_msg=key)
            assert got.dtype == expect.dtype, key


@pytest.mark.realdata
@pytest.mark.parametrize("name", ["csvFull_0050.csv", "csvComma_0050.csv"])
@pytest.mark.parametrize("sep", [",", ";"])
def test_rewrite_reproduces_real_csv_bytes(allvars, tmp_path, name, sep):
    path = allvars / name
    if sep == ";":
        path = semicolon_copy(path, tmp_path)
    raw = partcsv.read(path)
    from dsph_post.frame import CaseConstants

    constants = CaseConstants(
        case_name="t", h=0.0282843, dp=0.02, b=1e5, gamma=7, rho0=1000, massfluid=0.4,
        massbound=0.4,
    )  # fmt: skip
    frame = build_frame(raw, constants)
    out = tmp_path / "out.csv"
    partcsv.write_partcsv(out, frame, sep=sep, order=np.searchsorted(frame.idp, raw.arrays["idp"]))
    assert out.read_bytes() == path.read_bytes()


@pytest.mark.realdata
def test_vtk_frame_written_as_csv_matches_partvtk_csv(allvars, vtk_all, tmp_path):
    # PartVTK's CSV from PartVTK's VTK of the same part: the row order of both files is the
    # same (the solver's cell order), so the whole file must come out byte for byte.
    frame = build_frame(vtk_all)
    frame.time = 0.500056
    out = tmp_path / "csvFull_0050.csv"
    order = np.searchsorted(frame.idp, vtk_all.arrays["idp"])
    partcsv.write_partcsv(out, frame, sep=",", order=order)
    assert out.read_bytes() == (allvars / "csvFull_0050.csv").read_bytes()


# ---------------------------------------------------------------------------------------------
# Writer round trips
# ---------------------------------------------------------------------------------------------


def synthetic_frame(n=40, seed=1):
    rng = np.random.default_rng(seed)
    raw = RawPart(
        Path("synthetic"),
        {
            "idp": rng.permutation(n).astype(np.uint32),
            "pos": rng.uniform(-1, 1, (n, 3)),
            "vel": rng.normal(0, 1, (n, 3)),
            "rho": rng.uniform(990, 1010, n),
            "press": rng.uniform(-10, 1e4, n),
            "mass": np.full(n, 0.4),
            "type": rng.integers(0, 4, n).astype(np.uint8),
            "Vor": rng.normal(0, 1e-3, (n, 3)),
            "disc_count": rng.integers(0, 5, n).astype(np.int32),
        },
        time=1.5,
    )
    return build_frame(raw)


@pytest.mark.parametrize("summary", [True, False])
@pytest.mark.parametrize("sep", [";", ","])
def test_writer_round_trip(tmp_path, sep, summary):
    frame = synthetic_frame()
    path = tmp_path / "rt_0007.csv"
    partcsv.write_partcsv(path, frame, sep=sep, summary=summary, units={"disc_count": "-"})
    raw = partcsv.read(path)
    assert raw.meta["names"] == [
        "Pos", "Idp", "Vel", "Rhop", "Mass", "Press", "Vor", "disc_count", "Type"
    ]  # fmt: skip
    assert raw.meta["units"]["Press"] == "Pa" and raw.meta["units"]["disc_count"] == "-"
    assert raw.time == (1.5 if summary else None)
    back = build_frame(raw)
    np.testing.assert_array_equal(back.idp, frame.idp)
    for name in ("pos", "vel", "rho", "press"):
        np.testing.assert_array_equal(getattr(back, name), as_csv_digits(getattr(frame, name)))
    np.testing.assert_array_equal(back.extra["disc_count"], frame.extra["disc_count"])
    np.testing.assert_array_equal(back.ptype, frame.ptype)
    assert list(tmp_path.iterdir()) == [path]
    lines = path.read_text().splitlines()
    header = lines[3] if summary else lines[0]
    assert header.endswith(sep) and lines[-1].endswith(sep)
    if summary:
        counts = np.bincount(frame.ptype, minlength=4)
        assert lines[1].split(sep)[1:] == [
            str(frame.n), str(counts[:3].sum()), *map(str, counts)
        ]  # fmt: skip


def test_writer_rejects_bad_arguments(tmp_path):
    frame = synthetic_frame(n=3)
    with pytest.raises(ValueError, match="separator"):
        partcsv.write_partcsv(tmp_path / "x.csv", frame, sep="\t")
    with pytest.raises(ValueError, match="no array"):
        partcsv.write_partcsv(tmp_path / "x.csv", frame, arrays=["Ace"])
    assert not list(tmp_path.iterdir())
