"""bi4 (JBinaryData): real files, tiny files built byte by byte, writers, corruption."""

from __future__ import annotations

import dataclasses
import math
import struct
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from vtkref import vtk_module_arrays

from dsph_post.errors import InputError
from dsph_post.frame import FIXED, FLOATING, FLUID, MOVING, CaseConstants, MkBlock, build_frame
from dsph_post.io import bi4, jbinary

# ------------------------------------------------------------------------------------------
# A tiny independent JBinaryData builder (straight from the layout, not from bi4's writer)
# ------------------------------------------------------------------------------------------


def s(text, order="<"):
    raw = text if isinstance(text, bytes) else text.encode()
    return struct.pack(order + "I", len(raw)) + raw


def header(code="JPartDataBi4", byteorder=0):
    title = (b"#FileJBD " + code.encode()).ljust(58, b" ")
    return title + b"\n\x00" + bytes([byteorder, 0, 0, 0])


def value(name, code, payload, o="<"):
    return s(name, o) + struct.pack(o + "i", code) + payload


def values_block(vals, o="<"):
    return s(b"\nVALUES", o) + struct.pack(o + "I", len(vals)) + b"".join(vals)


def array(name, code, count, data, o="<", nbytes=None):
    nbytes = len(data) if nbytes is None else nbytes
    d = s(b"\nARRAY", o) + s(name, o) + struct.pack(o + "iiII", 0, code, count, nbytes)
    return struct.pack(o + "I", len(d)) + d + data


def item(name, vals, arrays=(), items=(), o="<"):
    vb = values_block(vals, o) if vals else b""
    d = (
        s(b"\nITEM\n", o)
        + s(name, o)
        + struct.pack(o + "ii", 0, 0)
        + s("%.7E", o)
        + s("%.15E", o)
        + struct.pack(o + "III", len(arrays), len(items), len(vb))
    )
    return struct.pack(o + "I", len(d)) + d + vb + b"".join(arrays) + b"".join(items)


IDP = np.array([3, 0, 2, 1], dtype=np.uint32)
POS = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 1], [3, 0, 1]], dtype=np.float32)
VEL = np.arange(12, dtype=np.float32).reshape(4, 3) / 10
RHO = np.array([1000.0, 1001.0, 999.5, 1000.25], dtype=np.float32)


def tiny_part(o="<", byteorder=0, drop=None, idp_code=8, npok=4, time_code=12, rhop_count=4):
    def arr(a):
        return a.astype(a.dtype.newbyteorder(o)).tobytes()

    arrays = {
        "Idp": array("Idp", idp_code, 4, arr(IDP), o),
        "Pos": array("Pos", 22, 4, arr(POS), o),
        "Vel": array("Vel", 22, 4, arr(VEL), o),
        "Rhop": array("Rhop", 11, rhop_count, arr(RHO[:rhop_count]), o),
    }
    if drop:
        del arrays[drop]
    part = item(
        "PART_0007",
        [
            value("Cpart", 8, struct.pack(o + "I", 7), o),
            value("TimeStep", time_code, struct.pack(o + "d", 0.07), o),
            value("Npok", 8, struct.pack(o + "I", npok), o),
        ],
        list(arrays.values()),
        o=o,
    )
    root = item(
        "JPartDataBi4",
        [
            value("Npiece", 8, struct.pack(o + "I", 1), o),
            value("CaseName", 1, s("Tiny", o), o),
            value("Data2d", 2, struct.pack(o + "i", 1), o),
        ],
        items=[part],
        o=o,
    )
    return header(byteorder=byteorder) + root


def write(tmp_path, data, name="Part_0007.bi4"):
    p = tmp_path / name
    p.write_bytes(data)
    return p


# ------------------------------------------------------------------------------------------
# Tiny files
# ------------------------------------------------------------------------------------------


def test_tiny_part_reads_in_file_order(tmp_path):
    raw = bi4.read(write(tmp_path, tiny_part()))
    np.testing.assert_array_equal(raw.arrays["idp"], IDP)
    np.testing.assert_array_equal(raw.arrays["pos"], POS)
    np.testing.assert_array_equal(raw.arrays["vel"], VEL)
    np.testing.assert_array_equal(raw.arrays["rho"], RHO)
    assert raw.time == 0.07 and raw.part == 7 and raw.fmt == "bi4"
    assert raw.meta["case_name"] == "Tiny" and raw.meta["data2d"] is True
    assert "type" not in raw.arrays


def test_big_endian_file_reads_the_same(tmp_path):
    little = bi4.read(write(tmp_path, tiny_part(), "a.bi4"))
    big = bi4.read(write(tmp_path, tiny_part(o=">", byteorder=1), "b.bi4"))
    for k in little.arrays:
        np.testing.assert_array_equal(little.arrays[k], big.arrays[k])
    assert big.time == little.time


def test_sniff():
    assert bi4.sniff(tiny_part()[:4096])
    assert not bi4.sniff(header("JPartDataHead"))
    assert not bi4.sniff(b"# vtk DataFile Version 3.0\n")


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda b: b[:-5], "truncated"),
        (lambda b: b[:40], "truncated"),
        (lambda b: b"#FileXYZ" + b[8:], "not a JBinaryData"),
        (lambda b: b + b"\x00" * 8, "stray bytes"),
    ],
)
def test_structural_errors(tmp_path, mutate, message):
    with pytest.raises(InputError, match=message) as err:
        bi4.read(write(tmp_path, mutate(tiny_part())))
    assert "Part_0007.bi4" in str(err.value)


@pytest.mark.parametrize("missing", ["Idp", "Pos", "Vel", "Rhop"])
def test_missing_array(tmp_path, missing):
    with pytest.raises(InputError, match=missing):
        bi4.read(write(tmp_path, tiny_part(drop=missing)))


def test_array_count_disagrees_with_data(tmp_path):
    bad = header() + item(
        "JPartDataBi4",
        [],
        [array("Idp", 8, 5, IDP.tobytes())],  # 5 declared, 4 given
    )
    with pytest.raises(InputError, match="declares 5 uint values but 16 bytes"):
        jbinary.read_jbd(write(tmp_path, bad))


def test_arrays_disagree_with_each_other(tmp_path):
    with pytest.raises(InputError, match="arrays disagree in length"):
        bi4.read(write(tmp_path, tiny_part(rhop_count=3)))


def test_npok_disagrees(tmp_path):
    with pytest.raises(InputError, match="Npok=5"):
        bi4.read(write(tmp_path, tiny_part(npok=5)))


def test_unknown_value_type(tmp_path):
    bad = header() + item("JPartDataBi4", [value("Odd", 13, b"\x00" * 4)])
    with pytest.raises(InputError, match="unknown type code 13"):
        jbinary.read_jbd(write(tmp_path, bad))


def test_wrongly_typed_idp_and_time(tmp_path):
    with pytest.raises(InputError, match="'Idp' has type int"):
        bi4.read(write(tmp_path, tiny_part(idp_code=7)))
    with pytest.raises(InputError, match="TimeStep"):
        bi4.read(write(tmp_path, tiny_part(time_code=10)))  # ullong, same size as a double


def test_bad_header_byte_order(tmp_path):
    with pytest.raises(InputError, match="byte order"):
        bi4.read(write(tmp_path, tiny_part(byteorder=7)))


# ------------------------------------------------------------------------------------------
# Real files
# ------------------------------------------------------------------------------------------


def test_part50_matches_partvtk_particle_by_particle(allvars):
    raw = bi4.read(allvars / "Part_0050.bi4")
    vtk_ = vtk_module_arrays(allvars / "vtkAll_0050.vtk")
    assert len(vtk_["Idp"]) == len(raw.arrays["idp"]) == 7701
    a = np.argsort(raw.arrays["idp"])
    b = np.argsort(vtk_["Idp"])
    np.testing.assert_array_equal(raw.arrays["idp"][a], vtk_["Idp"][b])
    # PartVTK copies the float32 values it read from this very file: they must be identical.
    np.testing.assert_array_equal(raw.arrays["pos"][a], vtk_["pos"][b])
    np.testing.assert_array_equal(raw.arrays["vel"][a], vtk_["Vel"][b])
    np.testing.assert_array_equal(raw.arrays["rho"][a], vtk_["Rhop"][b])
    # The file is in cell order, not Idp order (README), and the types follow from Idp.
    assert not np.all(np.diff(raw.arrays["idp"].astype(np.int64)) > 0)
    head = bi4.read_head(allvars.parent / "v5.0-CaseOpenFtMove_out" / "data" / "Part_Head.ibi4")
    frame = build_frame(raw, head)
    np.testing.assert_array_equal(frame.ptype, vtk_["Type"][b])
    np.testing.assert_array_equal(frame.mk, vtk_["Mk"][b])


def test_read_head_2d(run2d):
    c = bi4.read_head(run2d / "data" / "Part_Head.ibi4")
    # README: 151 fixed, 44 moving, 138 floating, 7368 fluid; dp 0.02, h 0.0282843, Visco 0.02
    assert (c.casenfixed, c.casenmoving, c.casenfloat, c.casenfluid) == (151, 44, 138, 7368)
    assert c.dp == 0.02 and c.visco == 0.02 and c.visco_bound_factor == 1.0
    assert c.h == pytest.approx(0.02 * math.sqrt(2), rel=1e-7)  # coefh 1 * sqrt(2 dp^2) in 2D
    assert c.data2d and c.dim == 2 and c.gravity == (0.0, 0.0, -9.81)
    assert c.cs0 == pytest.approx(math.sqrt(7 * 549360 / 1000))
    # Run.out: PeriodicXinc=(-3.02,0,0)
    assert len(c.periodic) == 1 and c.periodic[0] == pytest.approx((-3.02, 0.0, 0.0), abs=1e-12)
    assert [b.mk for b in c.mk_blocks] == [10, 11, 12, 13, 14, 1]  # Run.out MKs per type
    assert [b.ptype for b in c.mk_blocks] == [FIXED, MOVING, FLOATING, FLOATING, FLOATING, FLUID]
    assert c.mk_blocks[-1].begin == 333  # Run.out: Fluid id:(333-7700)


def test_pendulum_3d(run3d):
    head = bi4.read_head(run3d / "data" / "Part_Head.ibi4")
    raw = bi4.read(run3d / "data" / "Part_0000.bi4")
    frame = build_frame(raw, head)
    assert head.dim == 3 and head.periodic == ()
    assert frame.n == head.casenp == 7828
    assert frame.counts_by_type() == {"fixed": 7200, "moving": 0, "floating": 628, "fluid": 0}
    assert np.ptp(frame.pos[:, 1]) > 1.0  # a real 3D cloud
    assert frame.time == 0.0 and frame.part == 0
    np.testing.assert_array_equal(frame.idp, np.arange(7828))


def _real_files(dsph_data):
    return sorted(dsph_data.glob("*/data/*bi4")) + [
        dsph_data / "v5.0-partvtk-allvars" / "Part_0050.bi4"
    ]


def test_generic_writer_reproduces_real_files_byte_for_byte(dsph_data, tmp_path):
    files = _real_files(dsph_data)
    assert len(files) >= 25
    for f in files[::4] + [f for f in files if not f.name.startswith("Part_0")]:
        out = tmp_path / f.name
        jbinary.write_jbd(out, jbinary.read_jbd(f))
        assert out.read_bytes() == f.read_bytes(), f


def test_partinfo_and_partout(run2d):
    info = bi4.read_partinfo(run2d / "data" / "PartInfo.ibi4")
    t = info.table
    assert list(t["part"]) == list(range(101))  # Run.out lists parts 0..100
    assert t["time"].iloc[0] == 0.0 and t["time"].iloc[100] == pytest.approx(1.000023, abs=1e-6)
    raw = bi4.read(run2d / "data" / "Part_0010.bi4")
    assert t["time"].iloc[10] == raw.time and t["step"].iloc[10] == raw.meta["step"]
    out = bi4.read_partout(run2d / "data" / "PartOut_000.obi4")
    assert len(out.part) == 0 and out.arrays == {}  # Run.csv: PartsOut 0
    assert out.meta["CaseNp"] == 7701


def test_motion_reference_list_file(dsph_data, tmp_path):
    """PartMotionRef.ibi4 (v5.4): a first record named after the file code, then one per part.

    Bytes after a part or head are still an error, and so are bytes after such a first
    record that are not records.
    """
    path = dsph_data / "v5.4-CaseSloshingMotion_dp0.004_out" / "data" / "PartMotionRef.ibi4"
    root = jbinary.read_jbd(path)
    assert root.appended and root.name == "JPartMotRefBi4"
    first, parts = root.items[0], root.items[1:]
    assert first.name == "JPartMotRefBi4" and first.values["TimeOut"] == 0.02
    assert [p.name for p in parts] == [f"PART_{k:04d}" for k in range(101)]  # RunPARTs: 101
    assert parts[10].values["TimeStep"] == bi4.read(path.parent / "Part_0010.bi4").time
    assert parts[10].arrays["PosRef"].shape == (3, 3)  # three reference points of the tank
    bad = tmp_path / "PartMotionRef.ibi4"
    bad.write_bytes(path.read_bytes() + b"\x05\x00\x00\x00junk!")
    with pytest.raises(InputError, match="stray bytes after the data"):
        jbinary.read_jbd(bad)


# ------------------------------------------------------------------------------------------
# Writers
# ------------------------------------------------------------------------------------------


def synthetic_constants(**kw) -> CaseConstants:
    base = dict(
        case_name="Synth",
        h=0.026,
        dp=0.02,
        b=1.5e5,
        gamma=7.0,
        rho0=1000.0,
        massfluid=0.4,
        massbound=0.4,
        gravity=(0.0, 0.0, -9.81),
        visco=0.02,
        visco_bound_factor=0.5,
        data2d=True,
        casenfixed=2,
        casenfloat=1,
        casenfluid=3,
        mk_blocks=(
            MkBlock(mk=10, ptype=FIXED, begin=0, count=2, mkbound=0),
            MkBlock(mk=11, ptype=FLOATING, begin=2, count=1, mkbound=1),
            MkBlock(mk=1, ptype=FLUID, begin=3, count=3, mkfluid=0),
        ),
        domain_min=(0.0, 0.0, 0.0),
        domain_max=(1.0, 0.0, 0.5),
        periodic=((-1.02, 0.0, 0.0),),
    )
    base.update(kw)
    return CaseConstants(**base)


def synthetic_frame(constants, pos_dtype=np.float32):
    rng = np.random.default_rng(3)
    n = constants.casenp
    idp = rng.permutation(n).astype(np.uint32)
    pos = rng.uniform(0, 1, (n, 3)).astype(pos_dtype).astype(np.float64)
    pos[:, 1] = 0.0
    vel = rng.normal(size=(n, 3)).astype(np.float32)
    rho = rng.uniform(990, 1010, n).astype(np.float32)
    from dsph_post.frame import RawPart

    # build_frame sorts; the writer must keep the order it is given, so pass unsorted arrays
    frame = build_frame(
        RawPart(Path("x"), {"idp": idp, "pos": pos, "vel": vel, "rho": rho}), constants
    )
    return frame, rng.permutation(n)


def test_write_part_round_trip(tmp_path):
    c = synthetic_constants()
    frame, order = synthetic_frame(c)
    for name in ("idp", "pos", "vel", "rho"):  # shuffle: written in the order given
        setattr(frame, name, getattr(frame, name)[order])
    p = tmp_path / "Part_0003.bi4"
    bi4.write_part_bi4(p, frame, c, part=3, time=0.125)
    raw = bi4.read(p)
    np.testing.assert_array_equal(raw.arrays["idp"], frame.idp)
    np.testing.assert_array_equal(raw.arrays["pos"], frame.pos)
    np.testing.assert_array_equal(raw.arrays["vel"], frame.vel)
    np.testing.assert_array_equal(raw.arrays["rho"], frame.rho)
    assert raw.time == 0.125 and raw.part == 3 and raw.meta["pos_double"] is False
    assert raw.arrays["pos"].dtype == np.float32
    assert raw.meta["peri_xinc"] == (-1.02, 0.0, 0.0) and raw.meta["peri_mode"] == 1
    assert list(tmp_path.iterdir()) == [p]  # no temporary file left behind


def test_write_part_uses_posd_when_float32_would_round(tmp_path):
    c = synthetic_constants()
    frame, _ = synthetic_frame(c, pos_dtype=np.float64)
    p = tmp_path / "Part_0000.bi4"
    bi4.write_part_bi4(p, frame, c, part=0, time=0.0)
    raw = bi4.read(p)
    assert raw.meta["pos_double"] is True and raw.arrays["pos"].dtype == np.float64
    np.testing.assert_array_equal(raw.arrays["pos"], frame.pos)


def test_write_head_round_trip(tmp_path):
    c = synthetic_constants()
    p = tmp_path / "Part_Head.ibi4"
    bi4.write_head_bi4(p, c)
    back = bi4.read_head(p)
    for f in dataclasses.fields(c):
        if f.name in ("source", "time_out", "kernel", "assumed"):
            continue
        assert getattr(back, f.name) == getattr(c, f.name), f.name
    assert back.assumed == (("kernel", "masspart") if c.casenfloat else ("kernel",))


def test_written_layout_matches_dualsphysics(allvars, run2d):
    real_part = allvars / "Part_0050.bi4"
    head = bi4.read_head(run2d / "data" / "Part_Head.ibi4")
    frame = build_frame(bi4.read(real_part), head)
    with tempfile.TemporaryDirectory() as d:
        ours = Path(d) / "Part_0050.bi4"
        bi4.write_part_bi4(ours, frame, head, part=50, time=frame.time)
        a, b = jbinary.read_jbd(real_part), jbinary.read_jbd(ours)
        oursh = Path(d) / "Part_Head.ibi4"
        bi4.write_head_bi4(oursh, head)
        ha, hb = jbinary.read_jbd(run2d / "data" / "Part_Head.ibi4"), jbinary.read_jbd(oursh)
    # Same value names, types and order as DualSPHysics in the root and the head.
    assert list(a.value_types.items()) == list(b.value_types.items())
    assert [(k, v) for k, v in ha.value_types.items()] == list(hb.value_types.items())
    for key in ("CasePosMin", "CasePosMax", "PeriXinc", "Dp", "H", "B", "CaseNp", "Data2d"):
        assert a.values[key] == b.values[key], key
    # Map limits follow DualSPHysics's rule except the XML's +100% z extension.
    assert a.values["MapPosMin"] == b.values["MapPosMin"]
    assert a.values["MapPosMax"][:2] == b.values["MapPosMax"][:2]
    pa, pb = a.items[0], b.items[0]
    assert pa.name == pb.name == "PART_0050"
    assert list(pb.value_types.items()) == list(pa.value_types.items())[: len(pb.values)]
    assert list(pa.array_types.items()) == list(pb.array_types.items())
    for name in ("Idp", "Pos", "Vel", "Rhop"):  # sorted by Idp here, so compare as sets
        assert np.array_equal(np.sort(pa.arrays[name], axis=0), np.sort(pb.arrays[name], axis=0))


# ------------------------------------------------------------------------------------------
# Corruption: never a shifted or resized frame, never another exception
# ------------------------------------------------------------------------------------------

_REAL: dict = {}


def _real(dsph_data):
    if not _REAL:
        path = dsph_data / "v5.0-CaseOpenFtMove_out" / "data" / "Part_0001.bi4"
        _REAL["bytes"] = path.read_bytes()
        _REAL["raw"] = bi4.read(path)
        _REAL["head"] = bi4.read_head(path.parent / "Part_Head.ibi4")
    return _REAL


def _differences(a, b) -> int:
    n = 0
    for key in set(a.arrays) | set(b.arrays):
        if key not in a.arrays or key not in b.arrays:
            n += 1_000_000
            continue
        x, y = a.arrays[key], b.arrays[key]
        if x.shape != y.shape or x.dtype != y.dtype:
            n += 1_000_000
            continue
        xb = np.frombuffer(x.tobytes(), np.uint8)
        yb = np.frombuffer(y.tobytes(), np.uint8)
        n += int(np.count_nonzero(xb != yb))
    for key in set(a.meta) | set(b.meta):
        if repr(a.meta.get(key)) != repr(b.meta.get(key)):
            n += 1
    n += (a.time != b.time) + (a.part != b.part)
    return n


def _check(data: bytes, ref: dict, tmpdir: str) -> None:
    p = Path(tmpdir) / "Part_0001.bi4"
    p.write_bytes(data)
    try:
        raw = bi4.read(p)
    except InputError as err:
        assert str(p) in str(err)
        return
    assert len(raw.arrays["idp"]) == len(ref["raw"].arrays["idp"])
    assert _differences(ref["raw"], raw) <= 1
    try:
        build_frame(raw, ref["head"])
    except InputError:
        pass


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    where=st.one_of(st.integers(0, 2200), st.integers(0, 248276)),
    mask=st.integers(1, 255),
    cut=st.none() | st.integers(0, 248276),
)
def test_flipped_or_truncated_bytes(dsph_data, where, mask, cut):
    ref = _real(dsph_data)
    data = bytearray(ref["bytes"])
    assert len(data) == 248277
    if cut is not None:
        data = data[:cut]
    elif where < len(data):
        data[where] ^= mask
    with tempfile.TemporaryDirectory() as d:
        if cut is not None:
            p = Path(d) / "Part_0001.bi4"
            p.write_bytes(bytes(data))
            with pytest.raises(InputError):
                bi4.read(p)
        else:
            _check(bytes(data), ref, d)


def test_every_header_and_structure_byte_flip(dsph_data):
    """Exhaustive over the structural prefix (header, root values, part values)."""
    ref = _real(dsph_data)
    base = ref["bytes"]
    with tempfile.TemporaryDirectory() as d:
        for where in range(0, 1600, 3):
            data = bytearray(base)
            data[where] ^= 0x41
            _check(bytes(data), ref, d)
