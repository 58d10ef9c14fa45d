"""Check a ``dsph-post run`` output directory in the real ParaView (run with pvbatch).

    xvfb-run -a -s "-screen 0 1280x1024x24 -noreset" pvbatch .ci/pvcheck.py OUT [--png PATH] [--array NAME]

Everything expected comes from ``OUT/manifest.json``: the parts' physical times, their
particle counts, and the stage arrays (``"arrays"``), so each new stage is covered as soon as
the run lists it. Checks, with ParaView's own PVD reader:

1. ``OUT/<case>.pvd`` opens as ONE time series (one polydata, not a multiblock of parts)
   whose ``TimestepValues`` equal the manifest's times (1e-9 relative);
2. on every time step: the data's time, the ``TimeValue`` field, the number of points ==
   ``n_particles``, and every stage array present with that many tuples;
3. the integer code arrays hold only their codes on every step (``coherent`` and
   ``coherent_high``: 1 coherent, 0 incoherent, -1 not classified; ``disc_status``: -1..3);
4. a render of the last step coloured by ``disc_count`` (or ``--array``) is not blank: enough
   non-background pixels, and the colour map's colours of at least two of the values present
   in the data (when it holds two) appear in the image;
5. when the manifest lists them: the same non-blank render coloured by ``vorticity``, and the
   coherent threshold (ParaView's Threshold filter on ``coherent`` between 1 and 1, what
   ``dsph-post paraview --threshold coherent`` uses) keeps exactly the particles whose
   ``coherent`` is 1, at least one, and its render coloured by ``vorticity`` (or
   ``coherent``) is not blank.

Runs under pvbatch's Python (the system one): paraview.simple, ParaView's vtk modules, numpy
(a dependency of Debian's paraview) and the standard library only. Exits 1 with a message
naming what failed; prints one summary line on success.
"""

import argparse
import json
import math
import os
import sys
import tempfile

from paraview import servermanager
from paraview.simple import (
    ColorBy,
    CreateView,
    Delete,
    GetColorTransferFunction,
    PVDReader,
    Render,
    SaveScreenshot,
    Show,
    Threshold,
)
from vtkmodules.vtkCommonDataModel import vtkDataObject
from vtkmodules.vtkIOImage import vtkPNGReader

try:
    import numpy as np
    from vtkmodules.util.numpy_support import vtk_to_numpy
except ImportError as exc:  # Debian's paraview depends on python3-numpy; say so if not
    sys.exit(f"pvcheck: FAIL: numpy is not importable in pvbatch's Python ({exc})")

RESOLUTION = (800, 600)
BACKGROUND = (255, 255, 255)
INT_FILL = -1
#: The values an integer code array may hold (checked on every step).
CODES = {"coherent": {-1, 0, 1}, "coherent_high": {-1, 0, 1}, "disc_status": {-1, 0, 1, 2, 3}}


class CheckError(Exception):
    """A check failed; the message says which and why."""


def close(a, b):
    """Equal to 1e-9 relative (exactly, near zero)."""
    return math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-300)


def load_manifest(out):
    """Read ``OUT/manifest.json``; return it and its stage arrays (in order, no repeats)."""
    path = os.path.join(out, "manifest.json")
    if not os.path.isfile(path):
        raise CheckError(f"{out}: no manifest.json")
    with open(path, encoding="utf-8") as fh:
        manifest = json.load(fh)
    for key in ("case", "dim", "parts", "arrays"):
        if key not in manifest:
            raise CheckError(f"{path}: manifest has no {key!r}")
    if not manifest["parts"]:
        raise CheckError(f"{path}: manifest lists no parts")
    arrays = []
    for stage_arrays in manifest["arrays"].values():
        arrays.extend(a for a in stage_arrays if a not in arrays)
    if not arrays:
        raise CheckError(f"{path}: manifest lists no stage arrays")
    return manifest, arrays


def check_series(out, manifest, arrays):
    """Open the .pvd and check times, points and arrays on every step; return the reader."""
    pvd = os.path.join(out, manifest["case"] + ".pvd")
    if not os.path.isfile(pvd):
        raise CheckError(f"{pvd}: missing (named by the manifest's case)")
    reader = PVDReader(FileName=pvd)
    reader.UpdatePipelineInformation()
    got = [float(t) for t in (reader.TimestepValues or [])]
    want = [float(p["time"]) for p in manifest["parts"]]
    if len(got) != len(want):
        raise CheckError(
            f"{pvd}: ParaView sees {len(got)} time step(s), the manifest lists {len(want)} "
            "parts: not one time series with one step per part"
        )
    for i, (g, w) in enumerate(zip(got, want, strict=False)):
        if not close(g, w):
            raise CheckError(
                f"{pvd}: time step {i} is {g!r} in ParaView, the manifest's part "
                f"{manifest['parts'][i]['part']} has time {w!r}"
            )
    for part, t in zip(manifest["parts"], got, strict=False):
        where = f"{pvd} part {part['part']} (t={t!r})"
        reader.UpdatePipeline(t)
        data = reader.GetClientSideObject().GetOutputDataObject(0)
        if data is None or data.GetClassName() != "vtkPolyData":
            raise CheckError(
                f"{where}: ParaView reads {None if data is None else data.GetClassName()}, "
                'expected one vtkPolyData (one series, part="0")'
            )
        data_time = data.GetInformation().Get(vtkDataObject.DATA_TIME_STEP())
        if data_time is None or not close(data_time, t):
            raise CheckError(f"{where}: the data delivered has time {data_time!r}")
        n = int(part["n_particles"])
        if data.GetNumberOfPoints() != n:
            raise CheckError(
                f"{where}: {data.GetNumberOfPoints()} points, the manifest says n_particles={n}"
            )
        if data.GetNumberOfVerts() != n:
            raise CheckError(
                f"{where}: {data.GetNumberOfVerts()} vertex cells for {n} particles "
                "(particles without a vertex cell are not drawn)"
            )
        tv = data.GetFieldData().GetArray("TimeValue")
        if tv is None or tv.GetNumberOfTuples() != 1 or not close(tv.GetTuple1(0), t):
            raise CheckError(
                f"{where}: field TimeValue is {None if tv is None else [tv.GetTuple1(0)]}, "
                f"expected one tuple {t!r}"
            )
        pd = data.GetPointData()
        for name in arrays:
            arr = pd.GetArray(name)
            if arr is None:
                have = sorted(pd.GetArrayName(i) for i in range(pd.GetNumberOfArrays()))
                raise CheckError(f"{where}: stage array {name!r} missing; ParaView sees {have}")
            if arr.GetNumberOfTuples() != n:
                raise CheckError(
                    f"{where}: array {name!r} has {arr.GetNumberOfTuples()} tuples "
                    f"for {n} particles"
                )
            if name in CODES:
                bad = set(np.unique(vtk_to_numpy(arr)).tolist()) - CODES[name]
                if bad:
                    raise CheckError(
                        f"{where}: array {name!r} holds {sorted(bad)}, not one of its codes "
                        f"{sorted(CODES[name])}"
                    )
    return reader, got


def render_check(reader, manifest, array, t, png):
    """Render step ``t`` coloured by ``array`` to ``png`` and check the image is not blank.

    ``reader`` is any source: the series, or a filter on it (the coherent threshold).
    """
    reader.UpdatePipeline(t)
    data = reader.GetClientSideObject().GetOutputDataObject(0)
    if data is None or data.GetNumberOfPoints() == 0:
        raise CheckError(f"nothing to render at t={t!r}: the source has no points")
    values = vtk_to_numpy(data.GetPointData().GetArray(array)).astype(np.float64)
    if values.ndim > 1:
        values = np.linalg.norm(values, axis=1)
    values = values[np.isfinite(values) & (values != INT_FILL)]
    if values.size == 0:
        raise CheckError(f"{array!r} has no valid value at t={t!r} to colour by")
    distinct = np.unique(values)
    lo, hi = float(distinct[0]), float(distinct[-1])
    if hi <= lo:
        lo, hi = lo - 0.5, hi + 0.5

    view = CreateView("RenderView")
    view.ViewSize = list(RESOLUTION)
    view.Background = [c / 255.0 for c in BACKGROUND]
    try:
        view.UseColorPaletteForBackground = 0
    except AttributeError:
        pass
    view.OrientationAxesVisibility = 0
    view.ViewTime = t
    display = Show(reader, view)
    display.SetRepresentationType("Points")
    display.PointSize = 4
    display.Interpolation = "Flat"
    display.Ambient = 1.0
    display.Diffuse = 0.0
    display.Specular = 0.0
    ColorBy(display, ("POINTS", array))
    lut = GetColorTransferFunction(array)
    lut.ApplyPreset("Viridis (matplotlib)", True)
    lut.AutomaticRescaleRangeMode = "Never"
    lut.RescaleTransferFunction(lo, hi)
    lut.NanColor = [0.5, 0.5, 0.5]
    lut.UseBelowRangeColor = 1  # the -1 fill of boundary particles: grey, not a map colour
    lut.BelowRangeColor = [0.5, 0.5, 0.5]
    display.SetScalarBarVisibility(view, False)
    bounds = data.GetBounds()
    center = [0.5 * (bounds[2 * i] + bounds[2 * i + 1]) for i in range(3)]
    if int(manifest["dim"]) == 2:
        view.CameraParallelProjection = 1
        view.CameraFocalPoint = center
        view.CameraPosition = [center[0], center[1] - 10.0, center[2]]
        view.CameraViewUp = [0.0, 0.0, 1.0]
    view.ResetCamera(False)
    Render(view)
    SaveScreenshot(png, view, ImageResolution=list(RESOLUTION), TransparentBackground=0)
    Delete(view)

    image = vtkPNGReader()
    image.SetFileName(png)
    image.Update()
    img = image.GetOutput()
    w, h, _ = img.GetDimensions()
    if (w, h) != RESOLUTION:
        raise CheckError(f"{png}: image is {w}x{h}, asked for {RESOLUTION[0]}x{RESOLUTION[1]}")
    pix = vtk_to_numpy(img.GetPointData().GetScalars())[:, :3].astype(np.int32)
    background = np.all(pix == np.array(BACKGROUND), axis=1)
    fraction = 1.0 - background.mean()
    if fraction < 0.005:
        raise CheckError(f"{png}: blank render, {100.0 * fraction:.3f}% non-background pixels")
    # The colour of each value present, as the colour map gives it; count pixels showing it.
    ctf = lut.GetClientSideObject()
    probe = distinct if distinct.size <= 32 else np.quantile(distinct, np.linspace(0, 1, 9))
    seen = 0
    for v in probe:
        rgb = [0.0, 0.0, 0.0]
        ctf.GetColor(float(v), rgb)
        rgb = np.array([round(255 * c) for c in rgb])
        if np.count_nonzero(np.all(np.abs(pix - rgb) <= 3, axis=1)) >= 4:
            seen += 1
    need = min(2, len(probe))
    if seen < need:
        raise CheckError(
            f"{png}: coloured by {array!r} but only {seen} of the map's colours for the "
            f"{len(probe)} values present appear (need {need})"
        )
    spread = float(pix[~background].std(axis=0).max())
    return fraction, seen, len(probe), spread


def coherent_threshold_check(reader, manifest, arrays, t, png):
    """The coherent threshold keeps exactly the ``coherent == 1`` particles; render it."""
    reader.UpdatePipeline(t)
    full = reader.GetClientSideObject().GetOutputDataObject(0)
    want = int(np.count_nonzero(vtk_to_numpy(full.GetPointData().GetArray("coherent")) == 1))
    if want == 0:
        raise CheckError(f"no particle has coherent == 1 at t={t!r}: nothing to threshold")
    kept = Threshold(Input=reader)
    kept.Scalars = ["POINTS", "coherent"]
    kept.ThresholdMethod = "Between"
    kept.LowerThreshold, kept.UpperThreshold = 1.0, 1.0
    kept.UpdatePipeline(t)
    out = kept.GetClientSideObject().GetOutputDataObject(0)
    got = 0 if out is None else out.GetNumberOfPoints()
    if got != want:
        raise CheckError(
            f"coherent threshold at t={t!r} keeps {got} particles, the data has {want} with "
            "coherent == 1"
        )
    colour = "vorticity" if "vorticity" in arrays else "coherent"
    result = render_check(kept, manifest, colour, t, png)
    Delete(kept)
    return want, colour, result


def main(argv):
    """Check the output directory named on the command line."""
    parser = argparse.ArgumentParser(prog="pvcheck.py", description=__doc__.splitlines()[0])
    parser.add_argument("out", help="output directory of `dsph-post run -o OUT`")
    parser.add_argument("--png", help="where to save the check render (default: a temp file)")
    parser.add_argument("--array", default="disc_count", help="array to colour the render by")
    args = parser.parse_args(argv)
    manifest, arrays = load_manifest(args.out)
    if args.array not in arrays:
        raise CheckError(
            f"cannot colour by {args.array!r}: the manifest's stage arrays are {arrays}"
        )
    reader, times = check_series(args.out, manifest, arrays)
    png = args.png or os.path.join(tempfile.mkdtemp(prefix="pvcheck_"), "check.png")
    fraction, seen, probed, spread = render_check(reader, manifest, args.array, times[-1], png)
    extra = []
    stem = os.path.splitext(png)[0]
    if "vorticity" in arrays and args.array != "vorticity":
        vpng = f"{stem}_vorticity.png"
        f, k, m, _ = render_check(reader, manifest, "vorticity", times[-1], vpng)
        extra.append(f"vorticity render: {100.0 * f:.1f}% particle pixels, {k}/{m} colours")
    if "coherent" in arrays:
        cpng = f"{stem}_coherent.png"
        n_kept, colour, (f, k, m, _) = coherent_threshold_check(
            reader, manifest, arrays, times[-1], cpng
        )
        extra.append(
            f"coherent threshold keeps the {n_kept} coherent particles, its {colour} render: "
            f"{100.0 * f:.1f}% particle pixels, {k}/{m} colours"
        )
    version = servermanager.vtkSMProxyManager.GetParaViewSourceVersion().split()[-1]
    print(
        f"pvcheck: OK {manifest['case']}: ParaView {version} reads one series of {len(times)} "
        f"steps (t {times[0]:.6g}..{times[-1]:.6g}), {len(arrays)} stage arrays with one tuple "
        f"per particle on every step; {args.array} render: {100.0 * fraction:.1f}% particle "
        f"pixels, {seen}/{probed} map colours seen, pixel spread {spread:.0f} -> {png}"
        + "".join(f"; {e}" for e in extra)
    )


if __name__ == "__main__":
    try:
        main(sys.argv[1:])
    except CheckError as exc:
        sys.stderr.write(f"pvcheck: FAIL: {exc}\n")
        sys.exit(1)
