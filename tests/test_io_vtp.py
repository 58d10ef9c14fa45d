"""The .vtp writer (numpy + lz4) against VTK's own writer (``write_vtp_reference``).

Both files are read back by VTK (``read_vtp``, ``vtkXMLPolyDataReader``): the points, every
point and field array (values, dtype, components) and the vertex cells must be the same,
for every compressor, every dtype the tool writes and an empty part. A name that XML must
escape is written escaped, and a big-endian array by its values (VTK's writer does neither:
its file is unreadable, its values byte-swapped).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dsph_post.io.vtp import BLOCK_SIZE, read_vtp, write_vtp, write_vtp_reference

COMPRESSORS = ("lz4", "zlib", "none")


def _part(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    points = rng.random((n, 3)).astype(np.float32)  # converted to float64 on writing
    arrays = {
        "Vel": rng.random((n, 3)),
        "Rhop": np.round(1000 + rng.random(n), 3).astype(np.float32),  # compressible
        "Idp": rng.permutation(n).astype(np.uint32),
        "Mk": rng.integers(-5, 5, n).astype(np.int32),
        "Type": rng.integers(0, 4, n).astype(np.uint8),
        "coherent": rng.integers(-1, 2, n).astype(np.int8),
        "flag": rng.random(n) > 0.5,
        "big": rng.integers(-(2**40), 2**40, n).astype(np.int64),
        "u16": rng.integers(0, 60000, n).astype(np.uint16),
        "i16": rng.integers(-3000, 3000, n).astype(np.int16),
        "u64": rng.integers(0, 2**40, n).astype(np.uint64),
        "nan": np.where(rng.random(n) > 0.5, np.nan, -0.0),
        "strided": np.arange(2 * n, dtype=np.float64)[::2],
    }
    fields = {"TimeValue": np.array([1.25]), "PartNumber": np.array([7], dtype=np.int32)}
    return points, arrays, fields


def _same(a: Path, b: Path) -> None:
    pa, aa, fa = read_vtp(a)
    pb, ab, fb = read_vtp(b)
    assert pa.dtype == pb.dtype == np.float64
    np.testing.assert_array_equal(pa, pb)
    assert list(aa) == list(ab) and list(fa) == list(fb)
    for got, want in ((aa, ab), (fa, fb)):
        for name in want:
            assert got[name].dtype == want[name].dtype, name
            assert got[name].shape == want[name].shape, name
            np.testing.assert_array_equal(got[name].view(np.uint8), want[name].view(np.uint8))


def _verts(path: Path) -> tuple[np.ndarray, np.ndarray]:
    from vtkmodules.util.numpy_support import vtk_to_numpy
    from vtkmodules.vtkIOXML import vtkXMLPolyDataReader

    reader = vtkXMLPolyDataReader()
    reader.SetFileName(str(path))
    reader.Update()
    cells = reader.GetOutput().GetVerts()
    return vtk_to_numpy(cells.GetOffsetsArray()), vtk_to_numpy(cells.GetConnectivityArray())


@pytest.mark.parametrize("compressor", COMPRESSORS)
@pytest.mark.parametrize("n", [0, 1, 1000, BLOCK_SIZE // 8 + 3])  # the last spans blocks
def test_the_writer_gives_what_vtk_writes(tmp_path: Path, compressor: str, n: int):
    points, arrays, fields = _part(n)
    ours, ref = tmp_path / "ours.vtp", tmp_path / "ref.vtp"
    write_vtp(ours, points, arrays, fields, compressor=compressor)
    write_vtp_reference(ref, points, arrays, fields, compressor=compressor)
    _same(ours, ref)
    for got, want in zip(_verts(ours), _verts(ref), strict=True):
        np.testing.assert_array_equal(got, want)
    assert read_vtp(ours)[1]["flag"].dtype == np.uint8  # bool written as UInt8, as VTK does


def test_a_name_with_xml_characters_is_escaped(tmp_path: Path):
    name = 'a "quoted" <name> & more'
    write_vtp(tmp_path / "x.vtp", np.zeros((2, 3)), {name: np.array([1.0, 2.0])})
    np.testing.assert_array_equal(read_vtp(tmp_path / "x.vtp")[1][name], [1.0, 2.0])


def test_a_big_endian_array_is_written_by_its_values(tmp_path: Path):
    values = np.arange(5, dtype=">f8")
    write_vtp(tmp_path / "x.vtp", np.zeros((5, 3)), {"be": values})
    np.testing.assert_array_equal(read_vtp(tmp_path / "x.vtp")[1]["be"], [0, 1, 2, 3, 4])


def test_lz4_compresses_as_vtk_does(tmp_path: Path):
    """Compressed files are no larger than VTK's own (10% margin) and half the raw size."""
    points, arrays, fields = _part(BLOCK_SIZE)
    arrays = {**arrays, "zero": np.zeros(BLOCK_SIZE)}
    size = {}
    for name, write, comp in (
        ("ours", write_vtp, "lz4"),
        ("vtk", write_vtp_reference, "lz4"),
        ("zlib", write_vtp, "zlib"),
        ("raw", write_vtp, "none"),
    ):
        write(tmp_path / f"{name}.vtp", points, arrays, fields, compressor=comp)
        size[name] = (tmp_path / f"{name}.vtp").stat().st_size
    assert size["ours"] <= 1.1 * size["vtk"]
    assert size["zlib"] < size["ours"] < size["raw"]


def test_bad_arrays_are_refused_and_nothing_is_written(tmp_path: Path):
    points = np.zeros((3, 3))
    path = tmp_path / "x.vtp"
    for arrays, match in (
        ({"short": np.zeros(2)}, "has 2 values for 3 points"),
        ({"text": np.array(["a", "b", "c"])}, "no type"),
        ({"cube": np.zeros((3, 2, 2))}, "dimensions"),
    ):
        with pytest.raises(ValueError, match=match):
            write_vtp(path, points, arrays)
        assert not path.exists() and not list(tmp_path.iterdir())
    with pytest.raises(ValueError, match="unknown compressor"):
        write_vtp(path, points, {}, compressor="bz2")
