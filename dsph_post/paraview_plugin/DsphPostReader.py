"""ParaView reader plugin: a DualSPHysics run directory or a dsph-post output, as a time series.

Load it in the GUI with Tools > Manage Plugins > Load New (this file; ``dsph-post paraview
--plugin-path`` prints where it is), or in pvpython / pvbatch with
``LoadPlugin(path, ns=globals())``; then File > Open offers "DualSPHysics run (dsph-post)"
for

* a ``Part_XXXX.bi4`` or the case XML of a ``<Case>_out/`` directory: every bi4 part of the
  folder (or of its ``data/`` folder) as one time series whose times are the parts' physical
  times (the bi4 ``TimeStep``), every particle type, with the point arrays ``Idp``, ``Vel``,
  ``Rhop``, ``Press`` (from the equation of state where the part does not store it),
  ``Mass``, ``Type`` (0 fixed, 1 moving, 2 floating, 3 fluid) and ``Mk``, as ``dp.read``
  gives them;
* the ``manifest.json`` of a ``dsph-post run`` output folder: its parts' ``.vtp`` files with
  every stage array, at the manifest's times.

The reader runs in ParaView's own Python, which is not the project's environment: it needs
numpy and the standard library only. It imports the package's own pure-numpy readers
(``dsph_post.io.bi4``, ``dsph_post.io.casexml``, ``dsph_post.frame``) from the package this
file ships in, loaded by path so nothing else of the environment (numba, pandas) is needed.
When that fails (no numpy in ParaView's Python, a file that is not a part) the reason is
shown in ParaView's Output Messages window and the reader produces nothing.
"""

import os
import sys

from paraview.util.vtkAlgorithm import VTKPythonAlgorithmBase, smdomain, smhint, smproperty, smproxy
from vtkmodules.vtkCommonCore import vtkOutputWindow

#: This plugin's package: ``dsph_post`` is the folder above this file's folder.
PACKAGE_DIR = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


class ReaderError(Exception):
    """What the reader could not do, in a sentence naming the file."""


def _error(message):
    vtkOutputWindow.GetInstance().DisplayErrorText("dsph-post reader: " + message + "\n")


def _package():
    """``dsph_post.paraview_plugin.runfiles``, its package loaded by path if need be."""
    try:
        import numpy  # noqa: F401
    except ImportError as exc:
        raise ReaderError(
            f"numpy is not importable in ParaView's Python ({sys.executable}): {exc}; "
            "install numpy for that Python (Debian: python3-numpy)"
        ) from exc
    if "dsph_post" not in sys.modules:
        import importlib.util

        init = os.path.join(PACKAGE_DIR, "__init__.py")
        if not os.path.isfile(init):
            raise ReaderError(f"the dsph_post package is not at {PACKAGE_DIR} (no __init__.py)")
        spec = importlib.util.spec_from_file_location(
            "dsph_post", init, submodule_search_locations=[PACKAGE_DIR]
        )
        module = importlib.util.module_from_spec(spec)
        sys.modules["dsph_post"] = module
        try:
            spec.loader.exec_module(module)
        except Exception:
            del sys.modules["dsph_post"]
            raise
    from dsph_post.paraview_plugin import runfiles

    return runfiles


@smproxy.reader(
    name="DsphPostReader",
    label="DualSPHysics Run Reader",
    extensions="bi4 xml json",
    file_description="DualSPHysics run (Part_XXXX.bi4, case XML) or dsph-post manifest.json",
)
class DsphPostReader(VTKPythonAlgorithmBase):
    """Reads a DualSPHysics run's bi4 parts, or a dsph-post output, as one time series."""

    def __init__(self):
        VTKPythonAlgorithmBase.__init__(
            self, nInputPorts=0, nOutputPorts=1, outputType="vtkPolyData"
        )
        self._filename = None
        self._run = None
        self._failed = None

    @smproperty.stringvector(name="FileName")
    @smdomain.filelist()
    @smhint.filechooser(
        extensions="bi4 xml json",
        file_description="DualSPHysics run (Part_XXXX.bi4, case XML) or dsph-post manifest.json",
    )
    def SetFileName(self, name):
        """The part, case XML or manifest.json to open."""
        if name != self._filename:
            self._filename = name
            self._run = None
            self._failed = None
            self.Modified()

    def _open(self):
        if self._run is None and self._failed is None:
            try:
                self._run = _package().open_path(self._filename)
            except Exception as exc:  # shown in the Output Messages window, not a traceback
                self._failed = str(exc)
                _error(self._failed)
        return self._run

    @smproperty.doublevector(
        name="TimestepValues", information_only="1", si_class="vtkSITimeStepsProperty"
    )
    def GetTimestepValues(self):
        """The parts' physical times (s)."""
        run = self._open()
        return list(run["times"]) if run else None

    def RequestInformation(self, request, inInfoVec, outInfoVec):
        """Announce the time steps (the parts' times)."""
        executive = self.GetExecutive()
        info = outInfoVec.GetInformationObject(0)
        info.Remove(executive.TIME_STEPS())
        info.Remove(executive.TIME_RANGE())
        run = self._open()
        if run is None:
            return 1
        for t in run["times"]:
            info.Append(executive.TIME_STEPS(), t)
        info.Append(executive.TIME_RANGE(), run["times"][0])
        info.Append(executive.TIME_RANGE(), run["times"][-1])
        return 1

    def _index(self, info):
        run = self._run
        executive = self.GetExecutive()
        if not info.Has(executive.UPDATE_TIME_STEP()):
            return 0
        t = info.Get(executive.UPDATE_TIME_STEP())
        # the last part whose time is <= t (ParaView's own readers snap the same way)
        index = 0
        for i, ti in enumerate(run["times"]):
            if ti <= t * (1 + 1e-12) + 1e-300:
                index = i
        return index

    def RequestData(self, request, inInfoVec, outInfoVec):
        """Read the part at the requested time."""
        from vtkmodules.vtkCommonDataModel import vtkDataObject, vtkPolyData

        run = self._open()
        if run is None:
            return 0
        info = outInfoVec.GetInformationObject(0)
        index = self._index(info)
        path = run["files"][index]
        try:
            if run["kind"] == "bi4":
                files = _package()
                pos, arrays, _ = files.bi4_arrays(run, index)
                data = files.polydata(pos, arrays)
            else:
                from vtkmodules.vtkIOXML import vtkXMLPolyDataReader

                reader = vtkXMLPolyDataReader()
                reader.SetFileName(path)
                reader.Update()
                if reader.GetErrorCode() != 0:
                    raise ReaderError(f"{path}: VTK could not read this .vtp file")
                data = reader.GetOutput()
        except Exception as exc:
            _error(f"{path}: {exc}")
            return 0
        output = vtkPolyData.GetData(outInfoVec, 0)
        output.ShallowCopy(data)
        t = run["times"][index]
        output.GetInformation().Set(vtkDataObject.DATA_TIME_STEP(), t)
        return 1
