"""VTK XML PolyData (.vtp) per part and the ParaView .pvd collection (METHOD.md section 7)."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from ..errors import InputError
from .atomic import atomic_path, write_atomic, write_text_atomic


def _vtk_array(name: str, values: np.ndarray):
    from vtkmodules.util.numpy_support import numpy_to_vtk

    values = np.ascontiguousarray(values)
    if values.dtype == np.bool_:
        values = values.astype(np.uint8)
    arr = numpy_to_vtk(values, deep=True)
    arr.SetName(name)
    return arr


#: VTK XML type names of the array dtypes :func:`write_vtp` writes (bool as UInt8).
_VTK_TYPES = {
    "f8": "Float64", "f4": "Float32", "i8": "Int64", "i4": "Int32", "i2": "Int16",
    "i1": "Int8", "u8": "UInt64", "u4": "UInt32", "u2": "UInt16", "u1": "UInt8",
}  # fmt: skip

#: Uncompressed bytes per compressed block (VTK's reader takes any size from the header).
BLOCK_SIZE = 1 << 16

_COMPRESSORS = {"lz4": "vtkLZ4DataCompressor", "zlib": "vtkZLibDataCompressor", "none": None}


def _le_array(name: str, values: np.ndarray, n: int | None) -> np.ndarray:
    """``values`` as a C-contiguous little-endian array of a VTK type (bool as uint8)."""
    values = np.asarray(values)
    if values.dtype == np.bool_:
        values = values.astype(np.uint8)
    if values.dtype.kind not in "fiu" or values.dtype.str[1:] not in _VTK_TYPES:
        raise ValueError(f"array {name}: VTK has no type for dtype {values.dtype}")
    if values.ndim not in (1, 2):
        raise ValueError(f"array {name} has {values.ndim} dimensions (1 or 2 allowed)")
    if n is not None and values.shape[0] != n:
        raise ValueError(f"array {name} has {values.shape[0]} values for {n} points")
    return np.ascontiguousarray(values, dtype=values.dtype.newbyteorder("<"))


def _blocks(raw: memoryview, compressor: str) -> list:
    """One array's appended data: the UInt64 header, then the (compressed) bytes.

    Uncompressed: ``[nbytes]``. Compressed, VTK's layout: ``[blocks, block size, size of
    the last block, compressed size of each block]``, then each block compressed alone
    (an LZ4 raw block, or a zlib stream).
    """
    size = raw.nbytes
    if compressor == "none":
        return [np.array([size], dtype="<u8").tobytes(), raw]
    if compressor == "lz4":
        import lz4.block

        def pack(chunk):
            return lz4.block.compress(chunk, store_size=False)
    else:
        import zlib

        def pack(chunk):
            return zlib.compress(chunk, 5)

    count = -(-size // BLOCK_SIZE)
    parts = [pack(raw[k * BLOCK_SIZE : (k + 1) * BLOCK_SIZE]) for k in range(count)]
    last = size - (count - 1) * BLOCK_SIZE if count else 0
    head = [count, BLOCK_SIZE, last] + [len(part) for part in parts]
    return [np.array(head, dtype="<u8").tobytes(), *parts]


def write_vtp(
    path: str | Path,
    points: np.ndarray,
    point_arrays: dict[str, np.ndarray],
    field_arrays: dict[str, np.ndarray] | None = None,
    compressor: str = "lz4",
) -> None:
    """Write one part: a vertex cell per particle, ``point_arrays`` as point data.

    ``field_arrays`` (e.g. ``TimeValue``) go to the field data. ``compressor`` is ``lz4``
    (default: fast, read by ParaView 5.2 and newer), ``zlib`` (smaller, slower) or
    ``none``. Written atomically.

    The VTK XML file (version 1.0, UInt64 headers, raw appended data) is written here
    with numpy and the ``lz4`` package, not by VTK's ``vtkXMLPolyDataWriter``
    (:func:`write_vtp_reference`), whose copies into VTK arrays and own writes made it
    1.4-1.7 times slower for the same content (docs/outputs.md).
    """
    if compressor not in _COMPRESSORS:
        raise ValueError(f"unknown compressor {compressor!r}: lz4, zlib or none")
    points = _le_array("Points", np.asarray(points, dtype=np.float64), None)
    n = points.shape[0]
    sections: dict[str, list[str]] = {"field": [], "point": [], "points": [], "verts": []}
    chunks: list = []
    offset = 0

    def add(section: str, name: str, values: np.ndarray) -> None:
        nonlocal offset
        attrs = f'type="{_VTK_TYPES[values.dtype.str[1:]]}" Name={quoteattr(name)}'
        if section == "field":
            attrs += f' NumberOfTuples="{values.shape[0]}"'
        if values.ndim == 2:
            attrs += f' NumberOfComponents="{values.shape[1]}"'
        line = f'        <DataArray {attrs} format="appended" offset="{offset}"/>'
        sections[section].append(line)
        for chunk in _blocks(memoryview(values.reshape(-1).view(np.uint8)), compressor):
            chunks.append(chunk)
            offset += len(chunk) if isinstance(chunk, bytes) else chunk.nbytes

    for name, values in (field_arrays or {}).items():
        add("field", name, _le_array(name, np.atleast_1d(values), None))
    for name, values in point_arrays.items():
        add("point", name, _le_array(name, values, n))
    add("points", "Points", points)
    add("verts", "connectivity", np.arange(n, dtype="<i8"))
    add("verts", "offsets", np.arange(1, n + 1, dtype="<i8"))  # each cell's end
    compressed = f' compressor="{_COMPRESSORS[compressor]}"' if _COMPRESSORS[compressor] else ""
    head = [
        '<?xml version="1.0"?>',
        '<VTKFile type="PolyData" version="1.0" byte_order="LittleEndian" '
        f'header_type="UInt64"{compressed}>',
        "  <PolyData>",
        "    <FieldData>", *sections["field"], "    </FieldData>",
        f'    <Piece NumberOfPoints="{n}" NumberOfVerts="{n}" NumberOfLines="0" '
        'NumberOfStrips="0" NumberOfPolys="0">',
        "      <PointData>", *sections["point"], "      </PointData>",
        "      <CellData>", "      </CellData>",
        "      <Points>", *sections["points"], "      </Points>",
        "      <Verts>", *sections["verts"], "      </Verts>",
        "    </Piece>",
        "  </PolyData>",
        '  <AppendedData encoding="raw">',
        "   _",
    ]  # fmt: skip
    chunks.insert(0, "\n".join(head).encode("utf-8"))
    chunks.append(b"\n  </AppendedData>\n</VTKFile>\n")
    write_atomic(path, chunks)


def write_vtp_reference(
    path: str | Path,
    points: np.ndarray,
    point_arrays: dict[str, np.ndarray],
    field_arrays: dict[str, np.ndarray] | None = None,
    compressor: str = "lz4",
) -> None:
    """:func:`write_vtp` by VTK's own ``vtkXMLPolyDataWriter`` (the reference; tests).

    The same file content as far as a VTK reader can tell (tests/test_vtp.py compares what
    it reads from both), 1.4-1.7 times slower on a scene-6 part (docs/outputs.md).
    """
    from vtkmodules.util.numpy_support import numpy_to_vtk
    from vtkmodules.vtkCommonCore import vtkPoints
    from vtkmodules.vtkCommonDataModel import vtkCellArray, vtkPolyData
    from vtkmodules.vtkIOXML import vtkXMLPolyDataWriter

    points = np.ascontiguousarray(points, dtype=np.float64)
    n = points.shape[0]
    poly = vtkPolyData()
    vpts = vtkPoints()
    vpts.SetData(numpy_to_vtk(points, deep=True))
    poly.SetPoints(vpts)
    cells = vtkCellArray()
    offsets = np.arange(n + 1, dtype=np.int64)
    conn = np.arange(n, dtype=np.int64)
    cells.SetData(numpy_to_vtk(offsets, deep=True), numpy_to_vtk(conn, deep=True))
    poly.SetVerts(cells)
    pdata = poly.GetPointData()
    for name, values in point_arrays.items():
        if values.shape[0] != n:
            raise ValueError(f"array {name} has {values.shape[0]} values for {n} points")
        pdata.AddArray(_vtk_array(name, values))
    fdata = poly.GetFieldData()
    for name, values in (field_arrays or {}).items():
        fdata.AddArray(_vtk_array(name, np.atleast_1d(values)))
    with atomic_path(path) as tmp:
        writer = vtkXMLPolyDataWriter()
        writer.SetFileName(str(tmp))
        writer.SetInputData(poly)
        writer.SetDataModeToAppended()
        writer.EncodeAppendedDataOff()
        if compressor == "lz4":
            writer.SetCompressorTypeToLZ4()
        elif compressor == "zlib":
            writer.SetCompressorTypeToZLib()
        elif compressor == "none":
            writer.SetCompressorTypeToNone()
        else:
            raise ValueError(f"unknown compressor {compressor!r}: lz4, zlib or none")
        if writer.Write() != 1:
            raise OSError(f"{path}: VTK failed to write the file")


@contextmanager
def vtk_quiet() -> Iterator[None]:
    """VTK's own error and warning lines off (a damaged file is said by our message only).

    A cut ``.vtp`` made VTK's reader print some 20 red lines (the XML parser's error, its
    pipeline's request dump) above the one line dsph-post says about the file.
    """
    from vtkmodules.vtkCommonCore import vtkObject

    before = vtkObject.GetGlobalWarningDisplay()
    vtkObject.GlobalWarningDisplayOff()
    try:
        yield
    finally:
        vtkObject.SetGlobalWarningDisplay(before)


def read_vtp(path: str | Path) -> tuple[np.ndarray, dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Read a .vtp written by :func:`write_vtp`: points, point arrays, field arrays."""
    from vtkmodules.util.numpy_support import vtk_to_numpy
    from vtkmodules.vtkIOXML import vtkXMLPolyDataReader

    path = Path(path)
    if not path.is_file():
        raise InputError(path, "no such file")
    reader = vtkXMLPolyDataReader()
    reader.SetFileName(str(path))
    with vtk_quiet():
        reader.Update()
    poly = reader.GetOutput()
    if poly is None or poly.GetPoints() is None:
        raise InputError(path, "not a readable VTK XML PolyData file")
    points = vtk_to_numpy(poly.GetPoints().GetData())
    pd, fd = poly.GetPointData(), poly.GetFieldData()
    parrays = {
        pd.GetArrayName(i): vtk_to_numpy(pd.GetArray(i)) for i in range(pd.GetNumberOfArrays())
    }
    farrays = {
        fd.GetArrayName(i): vtk_to_numpy(fd.GetArray(i)) for i in range(fd.GetNumberOfArrays())
    }
    return points, parrays, farrays


def write_pvd(path: str | Path, datasets: list[tuple[float, str]]) -> None:
    """Write a ParaView collection: ``datasets`` are (physical time, relative file path)."""
    lines = [
        '<?xml version="1.0"?>',
        '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">',
        "  <Collection>",
    ]
    for time, file in datasets:
        lines.append(f'    <DataSet timestep="{time!r}" group="" part="0" file={quoteattr(file)}/>')
    lines += ["  </Collection>", "</VTKFile>", ""]
    write_text_atomic(path, "\n".join(lines))
