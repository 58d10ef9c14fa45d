"""Open a run with the dsph-post reader plugin in the real ParaView (run with pvbatch).

    xvfb-run -a -s "-screen 0 1280x1024x24 -noreset" pvbatch .ci/pvplugin.py FILE --plugin PLUGIN [--json OUT] [--steps all|first-last]
    xvfb-run -a -s "-screen 0 1280x1024x24 -noreset" pvbatch .ci/pvplugin.py FILE --reader xdmf|pvd [--json OUT]

Loads ``PLUGIN`` (``dsph-post paraview --plugin-path``) with ``LoadPlugin`` and opens ``FILE``
(a ``Part_XXXX.bi4``, a case XML or a dsph-post ``manifest.json``) with its reader
``DualSPHysicsRunReader``; or opens an exported ``.xdmf`` (ParaView's XDMF 3 reader) or
``.pvd`` of ``.vtu`` files (``dsph-post export``) with ParaView's own reader. Writes what
ParaView delivers as JSON: the time steps and, per step read, the data's time, class, point
and vertex counts, and every point array's number of components, tuple count and sum
(float64, NaN ignored), so a test compares them with ``dp.read`` or the ``.vtp`` files. Runs
under pvbatch's Python: paraview.simple, numpy, the standard library.
"""

import argparse
import inspect
import json
import sys

# Debian 12's ParaView 5.11.0 (Python 3.11) imports inspect.getargspec, which Python 3.11
# removed, in the module that loads Python plugins: give it the same function under its
# old name (it uses only .args) before the plugin is loaded.
if not hasattr(inspect, "getargspec"):
    inspect.getargspec = inspect.getfullargspec

import numpy as np  # noqa: E402
from paraview.simple import LoadPlugin, PVDReader, Xdmf3ReaderS  # noqa: E402
from vtkmodules.util.numpy_support import vtk_to_numpy  # noqa: E402
from vtkmodules.vtkCommonDataModel import vtkCompositeDataSet, vtkDataObject  # noqa: E402


def main():
    """Open FILE, dump what ParaView delivers."""
    ap = argparse.ArgumentParser()
    ap.add_argument("file")
    ap.add_argument("--plugin", default=None)
    ap.add_argument("--reader", default="plugin", choices=["plugin", "xdmf", "pvd"])
    ap.add_argument("--json", default=None)
    ap.add_argument("--steps", default="all", choices=["all", "first-last"])
    args = ap.parse_args()
    if args.reader == "xdmf":
        reader = Xdmf3ReaderS(FileName=[args.file])
    elif args.reader == "pvd":
        reader = PVDReader(FileName=args.file)
    else:
        ns = globals()
        LoadPlugin(args.plugin, ns=ns)
        if "DualSPHysicsRunReader" not in ns:
            sys.exit(f"pvplugin: FAIL: {args.plugin} defines no DualSPHysicsRunReader")
        reader = ns["DualSPHysicsRunReader"](FileName=args.file)
    reader.UpdatePipelineInformation()
    times = [float(t) for t in (reader.TimestepValues or [])]
    if not times:
        sys.exit(f"pvplugin: FAIL: {args.file}: the reader announces no time step")
    chosen = times if args.steps == "all" else sorted({times[0], times[-1]})
    steps = []
    for t in chosen:
        reader.UpdatePipeline(t)
        data = reader.GetClientSideObject().GetOutputDataObject(0)
        if isinstance(data, vtkCompositeDataSet):  # the XDMF reader's grids: the one leaf
            it = data.NewIterator()
            it.InitTraversal()
            leaves = []
            while not it.IsDoneWithTraversal():
                leaves.append(it.GetCurrentDataObject())
                it.GoToNextItem()
            if len(leaves) != 1:
                sys.exit(f"pvplugin: FAIL: {args.file} at t={t}: {len(leaves)} blocks, not one")
            data = leaves[0]
        pd = data.GetPointData()
        arrays = {}
        for i in range(pd.GetNumberOfArrays()):
            arr = pd.GetArray(i)
            values = vtk_to_numpy(arr).astype(np.float64)
            arrays[pd.GetArrayName(i)] = {
                "components": arr.GetNumberOfComponents(),
                "tuples": arr.GetNumberOfTuples(),
                "sum": float(np.nansum(values)),
            }
        pts = vtk_to_numpy(data.GetPoints().GetData()).astype(np.float64)
        steps.append(
            {
                "time": t,
                "data_time": data.GetInformation().Get(vtkDataObject.DATA_TIME_STEP()),
                "class": data.GetClassName(),
                "points": data.GetNumberOfPoints(),
                "verts": data.GetNumberOfCells(),  # one vertex cell per particle
                "points_sum": float(pts.sum()),
                "arrays": arrays,
            }
        )
    result = {"times": times, "steps": steps}
    text = json.dumps(result)
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            fh.write(text)
    n = steps[-1]["points"]
    print(
        f"pvplugin: OK {args.file}: {len(times)} time step(s) {times[0]:.6g}..{times[-1]:.6g} s, "
        f"{n} points, arrays {', '.join(steps[-1]['arrays'])}"
    )


if __name__ == "__main__":
    main()
