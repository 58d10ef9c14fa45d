"""What the ParaView reader plugin (``DsphPostReader.py`` beside it) reads, in plain Python.

Runs in ParaView's own Python as well as in the project's: numpy, the standard library and the
package's pure-numpy readers only (``dsph_post.io.bi4``, ``dsph_post.io.casexml``,
``dsph_post.frame``), never numba or pandas. :func:`open_path` names the parts of what a file
designates and their times; :func:`bi4_arrays` reads one bi4 part as ``dp.read`` does;
:func:`polydata` makes the vtkPolyData ParaView shows.
"""

import json
import os
import re

PART_RE = re.compile(r"^Part_(\d{4,})\.bi4$")


class ReaderError(Exception):
    """What the reader could not do, in a sentence naming the file."""


def _package():
    from ..frame import build_frame
    from ..io import bi4, casexml

    return bi4, casexml, build_frame


def _bi4_folder(path):
    """The folder of bi4 parts that ``path`` (a part, the case XML or a folder) names."""
    folder = path if os.path.isdir(path) else os.path.dirname(path)
    for candidate in (folder, os.path.join(folder, "data")):
        if os.path.isdir(candidate) and any(PART_RE.match(n) for n in os.listdir(candidate)):
            return candidate
    raise ReaderError(f"{path}: no Part_XXXX.bi4 beside it (nor in its data/ folder)")


def _case_xml(folders):
    for folder in folders:
        if not os.path.isdir(folder):
            continue
        for name in sorted(os.listdir(folder)):
            if not name.endswith(".xml") or name.endswith("_Def.xml"):
                continue
            full = os.path.join(folder, name)
            try:
                with open(full, "rb") as fh:
                    if b"<case" in fh.read(4096):
                        return full
            except OSError:
                continue
    return None


def open_bi4_run(path):
    """The parts of the run that ``path`` names: a dict of ``times``, ``files``, ``constants``.

    Constants as ``dsph_post.io.discover`` finds them: the case XML, else ``Part_Head.ibi4``,
    else the first part. Times: each part's ``TimeStep`` (what ``dp.read`` gives for bi4).
    """
    bi4, casexml, _ = _package()
    folder = _bi4_folder(path)
    numbers = sorted(int(m.group(1)) for m in map(PART_RE.match, os.listdir(folder)) if m)
    files = [os.path.join(folder, f"Part_{n:04d}.bi4") for n in numbers]
    parent = os.path.dirname(folder) if os.path.basename(folder) == "data" else folder
    given = path if path.lower().endswith(".xml") else None
    xml = given or _case_xml([parent, folder])
    if xml is not None:
        constants = casexml.read_case_xml(xml)
    else:
        heads = [os.path.join(f, "Part_Head.ibi4") for f in (folder, parent)]
        head = next((h for h in heads if os.path.isfile(h)), None)
        constants = bi4.read_head(head) if head else bi4.read_part_constants(files[0])
    times = []
    for f in files:
        peek = bi4.peek(f)
        times.append(float(peek.time))
    return {"kind": "bi4", "files": files, "numbers": numbers, "times": times, "const": constants}


def open_output(path):
    """The parts of a dsph-post output folder (its ``manifest.json``): times and ``.vtp``."""
    manifest = path if os.path.isfile(path) else os.path.join(path, "manifest.json")
    try:
        with open(manifest, encoding="utf-8") as fh:
            data = json.load(fh)
    except (OSError, ValueError) as exc:
        raise ReaderError(f"{manifest}: cannot read it as a manifest ({exc})") from exc
    parts = data.get("parts") if isinstance(data, dict) else None
    if not parts:
        raise ReaderError(f"{manifest}: not a dsph-post manifest (no parts)")
    root = os.path.dirname(os.path.abspath(manifest))
    files, times, numbers = [], [], []
    for rec in parts:
        if not rec.get("vtp"):
            raise ReaderError(f"{manifest}: part {rec.get('part')} has no .vtp (output.vtp off)")
        files.append(os.path.join(root, rec["vtp"]))
        times.append(float(rec["time"]))
        numbers.append(int(rec["part"]))
    return {"kind": "output", "files": files, "numbers": numbers, "times": times}


def open_path(path):
    """Dispatch on what ``path`` is: a manifest / output folder, or a bi4 run."""
    if not path or not os.path.exists(path):
        raise ReaderError(f"{path}: no such file or directory")
    name = os.path.basename(path)
    if name.endswith(".json") or (
        os.path.isdir(path) and os.path.isfile(os.path.join(path, "manifest.json"))
    ):
        return open_output(path)
    if name.endswith(".pvd"):
        return open_output(os.path.dirname(os.path.abspath(path)))
    return open_bi4_run(path)


def bi4_arrays(run, index):
    """Positions and the named point arrays of one bi4 part (as ``Frame.arrays()``)."""
    bi4, _, build_frame = _package()
    frame = build_frame(bi4.read(run["files"][index]), run["const"])
    return frame.pos, frame.arrays(), frame.time


def polydata(pos, arrays):
    """A vtkPolyData of one vertex per particle with ``arrays`` as point data."""
    import numpy as np
    from vtkmodules.util.numpy_support import numpy_to_vtk, numpy_to_vtkIdTypeArray
    from vtkmodules.vtkCommonCore import vtkPoints
    from vtkmodules.vtkCommonDataModel import vtkCellArray, vtkPolyData

    n = pos.shape[0]
    out = vtkPolyData()
    points = vtkPoints()
    points.SetData(numpy_to_vtk(np.ascontiguousarray(pos, dtype=np.float64), deep=True))
    out.SetPoints(points)
    cells = vtkCellArray()
    offsets = numpy_to_vtkIdTypeArray(np.arange(n + 1, dtype=np.int64), deep=True)
    conn = numpy_to_vtkIdTypeArray(np.arange(n, dtype=np.int64), deep=True)
    cells.SetData(offsets, conn)
    out.SetVerts(cells)
    pd = out.GetPointData()
    for name, values in arrays.items():
        values = np.ascontiguousarray(values)
        if values.dtype == np.bool_:
            values = values.astype(np.int8)
        arr = numpy_to_vtk(values, deep=True)
        arr.SetName(name)
        pd.AddArray(arr)
    return out
