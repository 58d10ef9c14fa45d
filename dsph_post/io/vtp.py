"""VTK XML PolyData (.vtp) per part and the ParaView .pvd collection (METHOD.md section 7)."""

from __future__ import annotations

from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from ..errors import InputError
from .atomic import atomic_path, write_text_atomic


def _vtk_array(name: str, values: np.ndarray):
    from vtkmodules.util.numpy_support import numpy_to_vtk

    values = np.ascontiguousarray(values)
    if values.dtype == np.bool_:
        values = values.astype(np.uint8)
    arr = numpy_to_vtk(values, deep=True)
    arr.SetName(name)
    return arr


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


def read_vtp(path: str | Path) -> tuple[np.ndarray, dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Read a .vtp written by :func:`write_vtp`: points, point arrays, field arrays."""
    from vtkmodules.util.numpy_support import vtk_to_numpy
    from vtkmodules.vtkIOXML import vtkXMLPolyDataReader

    path = Path(path)
    if not path.is_file():
        raise InputError(path, "no such file")
    reader = vtkXMLPolyDataReader()
    reader.SetFileName(str(path))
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
