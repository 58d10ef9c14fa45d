"""PartVTK legacy VTK reader and writer: real files, tiny hand-built files, bad input."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from vtkref import vtk_module_arrays

from dsph_post.errors import InputError
from dsph_post.frame import CaseConstants, build_frame
from dsph_post.io import partvtk

CONSTANTS = CaseConstants(
    case_name="test", h=0.0282843, dp=0.02, b=1.0e5, gamma=7.0, rho0=1000.0,
    massfluid=0.4, massbound=0.4, casenfixed=151, casenmoving=44, casenfloat=138,
    casenfluid=7368,
)  # fmt: skip


# ---------------------------------------------------------------------------------------------
# Tiny files built byte by byte (independent of the writer)
# ---------------------------------------------------------------------------------------------

BE = {
    "unsigned_char": ">u1", "char": ">i1", "short": ">i2", "unsigned_short": ">u2",
    "int": ">i4", "unsigned_int": ">u4", "long": ">i8", "unsigned_long": ">u8",
    "float": ">f4", "double": ">f8",
}  # fmt: skip


def vtk_bytes(points, entries, binary=True, points_type="float", header=None):
    """A legacy VTK file. ``entries``: list of (kind, name, vtk_type, values) where kind is
    'SCALARS', 'VECTORS', 'NORMALS' or 'FIELD' (consecutive FIELD entries form one block)."""
    points = np.asarray(points)
    n = points.shape[0]

    def block(values, vtk_type):
        values = np.asarray(values)
        if binary:
            return values.astype(BE[vtk_type]).tobytes() + b"\n"
        return (" ".join(str(v) for v in values.ravel().tolist()) + "\n").encode()

    enc = "BINARY" if binary else "ASCII"
    out = [header or f"# vtk DataFile Version 3.0\nvtk output\n{enc}\nDATASET POLYDATA\n".encode()]
    out += [f"POINTS {n} {points_type}\n".encode(), block(points, points_type)]
    cells = np.column_stack([np.ones(n, int), np.arange(n)])
    out += [f"VERTICES {n} {2 * n}\n".encode(), block(cells, "int"), f"POINT_DATA {n}\n".encode()]
    i = 0
    while i < len(entries):
        kind, name, vtk_type, values = entries[i]
        values = np.asarray(values)
        if kind == "SCALARS":
            out.append(f"SCALARS {name} {vtk_type}\nLOOKUP_TABLE default\n".encode())
            out.append(block(values, vtk_type))
            i += 1
        elif kind in ("VECTORS", "NORMALS"):
            out += [f"{kind} {name} {vtk_type}\n".encode(), block(values, vtk_type)]
            i += 1
        else:
            group = []
            while i < len(entries) and entries[i][0] == "FIELD":
                group.append(entries[i])
                i += 1
            out.append(f"FIELD FieldData {len(group)}\n".encode())
            for _, gname, gtype, gvalues in group:
                gvalues = np.asarray(gvalues)
                ncomp = 1 if gvalues.ndim == 1 else gvalues.shape[1]
                out += [f"{gname} {ncomp} {n} {gtype}\n".encode(), block(gvalues, gtype)]
    return b"".join(out)


@pytest.fixture
def small():
    rng = np.random.default_rng(3)
    n = 5
    return {
        "n": n,
        "pos": rng.uniform(0, 1, (n, 3)).astype(np.float32),
        "idp": np.array([4, 0, 3, 1, 2], np.uint32),
        "vel": rng.normal(0, 1, (n, 3)).astype(np.float32),
        "rho": rng.uniform(990, 1010, n).astype(np.float32),
        "type": np.array([3, 0, 3, 1, 3], np.uint8),
    }


def partvtk_like(s, binary=True):
    return vtk_bytes(
        s["pos"],
        [
            ("SCALARS", "Idp", "unsigned_int", s["idp"]),
            ("FIELD", "Vel", "float", s["vel"]),
            ("FIELD", "Rhop", "float", s["rho"]),
            ("FIELD", "Type", "unsigned_char", s["type"]),
        ],
        binary=binary,
    )


def write(tmp_path, data, name="Part_0012.vtk"):
    path = tmp_path / name
    path.write_bytes(data)
    return path


def check_small(raw, s):
    assert raw.fmt == "partvtk"
    np.testing.assert_array_equal(raw.arrays["pos"], s["pos"])
    np.testing.assert_array_equal(raw.arrays["idp"], s["idp"])
    np.testing.assert_array_equal(raw.arrays["vel"], s["vel"])
    np.testing.assert_array_equal(raw.arrays["rho"], s["rho"])
    np.testing.assert_array_equal(raw.arrays["type"], s["type"])
    assert raw.arrays["pos"].dtype == np.float32 and raw.arrays["idp"].dtype == np.uint32


@pytest.mark.parametrize("binary", [True, False])
def test_tiny_partvtk_file(tmp_path, small, binary):
    raw = partvtk.read(write(tmp_path, partvtk_like(small, binary)))
    check_small(raw, small)
    assert raw.part == 12 and raw.time is None
    assert raw.meta["encoding"] == ("binary" if binary else "ascii")
    assert raw.meta["names"] == ["Idp", "Vel", "Rhop", "Type"]


def test_ascii_free_layout(tmp_path):
    # ASCII VTK allows values spread over lines freely, and SCALARS without a LOOKUP_TABLE.
    text = (
        "# vtk DataFile Version 2.0\nhand made\nascii\nDATASET POLYDATA\n"
        "POINTS 2 double\n0 0.5 1\n  2 3\n4\n"
        "POINT_DATA 2\nSCALARS Rho float 1\n1000.5 999.25\n"
        "FIELD f 2\nIdp 1 2 int\n7 9\nVel 3 2 double\n1 2 3 4 5 6\n"
    )
    raw = partvtk.read(write(tmp_path, text.encode(), "x.vtk"))
    np.testing.assert_array_equal(raw.arrays["pos"], [[0, 0.5, 1], [2, 3, 4]])
    assert raw.arrays["pos"].dtype == np.float64
    np.testing.assert_array_equal(raw.arrays["rho"], np.float32([1000.5, 999.25]))
    np.testing.assert_array_equal(raw.arrays["idp"], [7, 9])
    assert raw.arrays["idp"].dtype == np.int32
    np.testing.assert_array_equal(raw.arrays["vel"], [[1, 2, 3], [4, 5, 6]])
    assert raw.part is None


def test_solver_dialect_and_extra_arrays(tmp_path, small):
    # The solver's -sv:vtk style: density 'Rho', int / short types, first array not Idp,
    # and arrays PartVTK has no canonical name for, plus VECTORS / NORMALS entries.
    n = small["n"]
    ace = np.arange(3 * n, dtype=np.float32).reshape(n, 3)
    nor = -ace
    data = vtk_bytes(
        small["pos"],
        [
            ("SCALARS", "Rho", "float", small["rho"]),
            ("VECTORS", "Ace", "float", ace),
            ("NORMALS", "Nor", "double", nor),
            ("FIELD", "Idp", "int", small["idp"]),
            ("FIELD", "Vel", "float", small["vel"]),
            ("FIELD", "Type", "short", small["type"]),
            ("FIELD", "Mk", "short", np.array([-1, 0, 5, 300, 7])),
            ("FIELD", "Vol", "float", np.full(n, 4e-4)),
        ],
    )
    raw = partvtk.read(write(tmp_path, data))
    np.testing.assert_array_equal(raw.arrays["rho"], small["rho"])
    np.testing.assert_array_equal(raw.arrays["idp"], small["idp"])
    assert raw.arrays["idp"].dtype == np.int32 and raw.arrays["type"].dtype == np.int16
    np.testing.assert_array_equal(raw.arrays["mk"], [-1, 0, 5, 300, 7])
    np.testing.assert_array_equal(raw.arrays["Ace"], ace)
    np.testing.assert_array_equal(raw.arrays["Nor"], nor)
    np.testing.assert_array_equal(raw.arrays["Vol"], np.float32(np.full(n, 4e-4)))
    assert raw.meta["scalars"] == ["Rho", "Ace", "Nor"]
    frame = build_frame(raw, CONSTANTS)
    np.testing.assert_array_equal(frame.idp, np.sort(small["idp"]))
    assert set(frame.extra) == {"Ace", "Nor", "Vol"}


TYPE_VALUES = {
    "unsigned_char": [0, 1, 255],
    "char": [-128, 0, 127],
    "short": [-32768, 1, 32767],
    "unsigned_short": [0, 2, 65535],
    "int": [-(2**31), 3, 2**31 - 1],
    "unsigned_int": [0, 4, 2**32 - 1],
    "long": [-(2**63), 5, 2**63 - 1],
    "unsigned_long": [0, 6, 2**64 - 1],
    "float": [-1.5, 3.25e-30, 1e38],
    "double": [-1.5e-300, 0.1, 1e300],
}


@pytest.mark.parametrize("binary", [True, False])
@pytest.mark.parametrize("vtk_type", sorted(TYPE_VALUES))
def test_every_array_type(tmp_path, vtk_type, binary):
    values = np.array(TYPE_VALUES[vtk_type], dtype=BE[vtk_type])
    if not binary and vtk_type == "float":
        values = values.astype(np.float64).astype(">f4")
    data = vtk_bytes(
        np.zeros((3, 3), np.float32),
        [("SCALARS", "Idp", "unsigned_int", [0, 1, 2]), ("FIELD", "X", vtk_type, values)],
        binary=binary,
    )
    raw = partvtk.read(write(tmp_path, data))
    got = raw.arrays["X"]
    assert got.dtype == np.dtype(BE[vtk_type]).newbyteorder("=")
    if not binary and vtk_type in ("float", "double"):
        np.testing.assert_allclose(got, values, rtol=1e-15 if vtk_type == "double" else 1e-7)
    else:
        np.testing.assert_array_equal(got, values)
    assert raw.meta["vtk_types"]["X"] == vtk_type


# ---------------------------------------------------------------------------------------------
# Bad input
# ---------------------------------------------------------------------------------------------


def replace_once(data: bytes, old: bytes, new: bytes) -> bytes:
    assert data.count(old) == 1, old
    return data.replace(old, new)


BAD_HEADERS = [
    (lambda d: b"", "empty"),
    (lambda d: b"# not vtk\n" + d[27:], "not a legacy VTK file"),
    (lambda d: replace_once(d, b"BINARY\n", b"BINARI\n"), "ASCII or BINARY"),
    (lambda d: replace_once(d, b"POLYDATA", b"UNSTRUCTURED_GRID"), "not supported"),
    (lambda d: replace_once(d, b"POINT_DATA 5", b"POINT_DATA 6"), "disagrees with POINTS"),
    (lambda d: replace_once(d, b"Rhop 1 5 float", b"Rhop 1 4 float"), "POINT_DATA declares"),
    (lambda d: replace_once(d, b"Rhop 1 5 float", b"Rhop 1 5 quad"), "unknown VTK data type"),
    (lambda d: replace_once(d, b"Rhop 1 5 float", b"Rhop 2 5 float"), "byte"),
    (lambda d: replace_once(d, b"FieldData 3", b"FieldData 4"), "truncated"),
    (lambda d: replace_once(d, b"FieldData 3", b"FieldData 2"), "where a keyword was expected"),
    (lambda d: replace_once(d, b"POINTS 5 float", b"POINTS five float"), "not an integer"),
    (lambda d: replace_once(d, b"Vel 3", b"Idp 3"), "appears twice"),
    (lambda d: d[: d.index(b"POINT_DATA")], "no POINT_DATA"),
    (lambda d: d[: d.index(b"SCALARS")], "no arrays"),
    (lambda d: d[:-3], "truncated"),
    (lambda d: d[: d.index(b"VERTICES") - 7], "byte"),
]


@pytest.mark.parametrize(("mutate", "message"), BAD_HEADERS)
def test_bad_binary_input(tmp_path, small, mutate, message):
    path = write(tmp_path, mutate(partvtk_like(small)))
    with pytest.raises(InputError) as info:
        partvtk.read(path)
    assert info.value.path == path
    assert message in str(info.value)
    assert str(path) in str(info.value)


def test_truncated_payload_names_offset(tmp_path, small):
    data = partvtk_like(small)
    cut = data.index(b"Rhop 1 5 float\n") + len(b"Rhop 1 5 float\n") + 6
    with pytest.raises(InputError, match=r"array 'Rhop'.*needs 20 bytes.*after 6.*at byte \d+"):
        partvtk.read(write(tmp_path, data[:cut]))


def test_bad_ascii_value_names_line(tmp_path, small):
    data = partvtk_like(small, binary=False)
    lines = data.split(b"\n")
    k = next(i for i, line in enumerate(lines) if line.startswith(b"Rhop")) + 1
    lines[k] = b"1000 abc 1 2 3"
    with pytest.raises(InputError, match=rf"array 'Rhop': value 1 is 'abc'.*line {k + 1}\)"):
        partvtk.read(write(tmp_path, b"\n".join(lines)))


def test_sniff(small):
    assert partvtk.sniff(partvtk_like(small)[:200])
    assert not partvtk.sniff(b"TimeStep [s];Np;\n")
    assert not partvtk.sniff(b"# vtk DataFile Version 3.0\nx\nASCII\nDATASET STRUCTURED_POINTS\nx")


# ---------------------------------------------------------------------------------------------
# Writer round trips
# ---------------------------------------------------------------------------------------------


def synthetic_frame(n=50, seed=0):
    rng = np.random.default_rng(seed)
    idp = rng.permutation(np.arange(1000, 1000 + n)).astype(np.uint32)
    raw_arrays = {
        "idp": idp,
        "pos": rng.uniform(0, 1, (n, 3)),
        "vel": rng.normal(0, 1, (n, 3)),
        "rho": rng.uniform(990, 1010, n),
        "press": rng.uniform(0, 1e4, n),
        "mass": np.full(n, 0.4),
        "type": rng.integers(0, 4, n).astype(np.uint8),
        "mk": rng.integers(0, 20, n).astype(np.int32),
        "Vor": rng.normal(0, 1, (n, 3)),
        "coherent": rng.integers(0, 2, n).astype(bool),
        "Flag": rng.integers(-5, 5, n).astype(np.int16),
    }
    from dsph_post.frame import RawPart

    return build_frame(RawPart(Path("synthetic"), raw_arrays, time=0.25, part=3))


@pytest.mark.parametrize("binary", [True, False])
def test_writer_round_trip(tmp_path, binary):
    frame = synthetic_frame()
    path = tmp_path / "out_0003.vtk"
    partvtk.write_partvtk(path, frame, binary=binary)
    raw = partvtk.read(path)
    assert raw.meta["names"] == [
        "Idp", "Vel", "Rhop", "Mass", "Press", "Vor", "coherent", "Flag", "Type", "Mk"
    ]  # fmt: skip
    assert raw.meta["vtk_types"] == {
        "pos": "float", "Idp": "unsigned_int", "Vel": "float", "Rhop": "float", "Mass": "float",
        "Press": "float", "Vor": "float", "coherent": "unsigned_char", "Flag": "short",
        "Type": "unsigned_char", "Mk": "unsigned_short",
    }  # fmt: skip
    back = build_frame(raw)
    np.testing.assert_array_equal(back.idp, frame.idp)
    for name in ("pos", "vel", "rho", "press", "mass"):
        np.testing.assert_array_equal(getattr(back, name), getattr(frame, name).astype(np.float32))
    np.testing.assert_array_equal(back.ptype, frame.ptype)
    np.testing.assert_array_equal(back.mk, frame.mk)
    np.testing.assert_array_equal(back.extra["Vor"], frame.extra["Vor"].astype(np.float32))
    np.testing.assert_array_equal(back.extra["coherent"], frame.extra["coherent"])
    np.testing.assert_array_equal(back.extra["Flag"], frame.extra["Flag"])
    assert list(tmp_path.iterdir()) == [path]  # no temporary file left behind


def test_writer_order_and_subset(tmp_path):
    frame = synthetic_frame(n=7)
    order = np.arange(7)[::-1]
    path = tmp_path / "o.vtk"
    partvtk.write_partvtk(path, frame, arrays=["Rhop", "Idp"], order=order)
    raw = partvtk.read(path)
    assert raw.meta["names"] == ["Rhop", "Idp"] and raw.meta["scalars"] == ["Rhop"]
    np.testing.assert_array_equal(raw.arrays["idp"], frame.idp[::-1])
    with pytest.raises(ValueError, match="no array"):
        partvtk.write_partvtk(path, frame, arrays=["Nope"])
    with pytest.raises(ValueError, match="order"):
        partvtk.write_partvtk(path, frame, order=np.array([0, 7]))


# ---------------------------------------------------------------------------------------------
# Real PartVTK files
# ---------------------------------------------------------------------------------------------

REAL = [f"PartFluid_{i:04d}" for i in range(21)] + ["vtkAll_0050"]


def real_path(run2d: Path, allvars: Path, name: str) -> Path:
    if name.startswith("vtkAll"):
        return allvars / f"{name}.vtk"
    return run2d / "particles" / f"{name}.vtk"


@pytest.mark.realdata
@pytest.mark.parametrize("name", REAL)
def test_real_file_agrees_with_vtk_module(run2d, allvars, name):
    path = real_path(run2d, allvars, name)
    raw = partvtk.read(path)
    ref = vtk_module_arrays(path)
    n = 7701 if name.startswith("vtkAll") else 7368
    assert raw.arrays["pos"].shape == (n, 3)
    assert raw.part == int(name[-4:])
    np.testing.assert_array_equal(raw.arrays["pos"], ref.pop("pos"))
    assert sorted(raw.meta["names"]) == sorted(ref)
    for file_name, values in ref.items():
        key = partvtk.CANONICAL_NAMES.get(file_name, file_name)
        assert raw.arrays[key].dtype == values.dtype, file_name
        np.testing.assert_array_equal(raw.arrays[key], values, err_msg=file_name)


@pytest.mark.realdata
@pytest.mark.parametrize("name", ["PartFluid_0000", "PartFluid_0020", "vtkAll_0050"])
def test_rewrite_reproduces_real_file_bytes(run2d, allvars, tmp_path, name):
    path = real_path(run2d, allvars, name)
    raw = partvtk.read(path)
    frame = build_frame(raw, CONSTANTS)
    out = tmp_path / path.name
    partvtk.write_partvtk(out, frame, order=np.searchsorted(frame.idp, raw.arrays["idp"]))
    assert out.read_bytes() == path.read_bytes()
    # In Idp order (the default) the same particles come back.
    partvtk.write_partvtk(out, frame)
    again = build_frame(partvtk.read(out), CONSTANTS)
    np.testing.assert_array_equal(again.idp, frame.idp)
    np.testing.assert_array_equal(again.pos, frame.pos)
    np.testing.assert_array_equal(again.vel, frame.vel)


# ---------------------------------------------------------------------------------------------
# Corruption: truncated or flipped bytes of a real file
# ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def corrupt_case(run2d, tmp_path_factory):
    path = run2d / "particles" / "PartFluid_0003.vtk"
    data = path.read_bytes()
    raw = partvtk.read(path)
    spans = {}
    for name, offset in raw.meta["offsets"].items():
        key = "pos" if name == "pos" else partvtk.CANONICAL_NAMES.get(name, name)
        arr = raw.arrays[key]
        spans[name] = (offset, offset + arr.nbytes, arr.dtype.itemsize, key)
    return data, raw, spans, tmp_path_factory.mktemp("corrupt") / "PartFluid_0003.vtk"


def element_view(arr: np.ndarray) -> np.ndarray:
    flat = np.ascontiguousarray(arr).reshape(-1)
    return flat.view(np.dtype(f"V{flat.dtype.itemsize}"))


def check_corrupt(corrupt_case, data: bytes, flipped: dict[int, int]):
    _, raw, spans, path = corrupt_case
    path.write_bytes(data)
    try:
        got = partvtk.read(path)
    except InputError as exc:
        assert exc.path == path
        return "error"
    names = ["pos", *raw.meta["names"]]
    got_names = ["pos", *got.meta["names"]]
    if len(got_names) < len(names):
        # Only a cut exactly at the end of a payload can leave a valid shorter file.
        assert not flipped
        assert got_names == names[: len(got_names)]
        assert len(data) in {spans[n][1] for n in names} | {spans[n][1] + 1 for n in names}
    else:
        assert len(got_names) == len(names)
    for old, new in zip(names, got_names, strict=False):
        start, end, itemsize, key = spans[old]
        if new != old:  # a flip inside the array's header line renamed it
            assert any(pos < start for pos in flipped)
        new_key = "pos" if new == "pos" else partvtk.CANONICAL_NAMES.get(new, new)
        a, b = raw.arrays[key], got.arrays[new_key]
        assert a.shape == b.shape and a.dtype == b.dtype, old
        changed = np.flatnonzero(element_view(a) != element_view(b))
        expected = sorted({(pos - start) // itemsize for pos in flipped if start <= pos < end})
        assert changed.tolist() == expected, old
    return "ok"


@pytest.mark.realdata
@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(cut=st.integers(min_value=0, max_value=302334))
def test_truncated_real_file(corrupt_case, cut):
    data = corrupt_case[0]
    assert len(data) == 302335
    check_corrupt(corrupt_case, data[:cut], {})


@pytest.mark.realdata
@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    flips=st.dictionaries(
        st.one_of(st.integers(0, 302334), st.integers(0, 200), st.integers(147400, 177100)),
        st.integers(1, 255),
        min_size=1,
        max_size=4,
    )
)
def test_flipped_bytes_real_file(corrupt_case, flips):
    data = bytearray(corrupt_case[0])
    for pos, mask in flips.items():
        data[pos] ^= mask
    check_corrupt(corrupt_case, bytes(data), flips)


def test_boundary_cut_is_the_only_silent_truncation(tmp_path, small):
    # Documented limitation, pinned: legacy VTK has no total length, so a cut right after the
    # SCALARS payload leaves a valid file with one array. Inside the FIELD block the declared
    # array count catches every cut.
    data = partvtk_like(small)
    cut = data.index(b"FIELD")
    raw = partvtk.read(write(tmp_path, data[:cut]))
    assert raw.meta["names"] == ["Idp"]
    for short in (data[: data.index(b"Type 1 5")], data[: data.index(b"Rhop 1 5")]):
        with pytest.raises(InputError, match="truncated"):
            partvtk.read(write(tmp_path, short))
    with pytest.raises(InputError, match="no line break after the binary payload"):
        partvtk.read(write(tmp_path, data[: cut - 1] + b"X" + data[cut:]))
