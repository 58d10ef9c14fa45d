"""An independent oracle for the tests: legacy VTK read with vtk's own ``vtkPolyDataReader``."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def vtk_module_arrays(path: Path) -> dict[str, np.ndarray]:
    """Points under ``pos`` and every point array under its name, in the file's order."""
    import vtk
    from vtk.util.numpy_support import vtk_to_numpy

    reader = vtk.vtkPolyDataReader()
    reader.SetFileName(str(path))
    reader.ReadAllScalarsOn()
    reader.ReadAllVectorsOn()
    reader.ReadAllFieldsOn()
    reader.Update()
    poly = reader.GetOutput()
    out = {"pos": vtk_to_numpy(poly.GetPoints().GetData())}
    data = poly.GetPointData()
    for i in range(data.GetNumberOfArrays()):
        arr = data.GetArray(i)
        out[arr.GetName()] = vtk_to_numpy(arr)
    return out
