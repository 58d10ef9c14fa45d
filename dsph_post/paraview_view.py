"""The ParaView view script that :func:`dsph_post.paraview.write_view_script` writes.

A real Python file, linted with the package, instead of a string: ``write_view_script``
writes the settings it chose from the data (the block below, whose values here are
placeholders) and copies everything after the block. The script runs in ParaView's own
Python (``paraview --script=...`` sets up the view; ``pvbatch ... --png DIR`` saves one PNG
per part), needs only ``paraview.simple``, and is never imported by dsph-post.
"""

# The settings come first so a user can edit them at the top of the written script; the
# names come from ``paraview.simple``'s star import, as in ParaView's own traces.
# ruff: noqa: E402, F403, F405

# --- settings (dsph-post writes this block) ---
PNG_DIR = None
CASE = "Case"
PVD_NAME = "Case.pvd"
PVD_PATH = "Case.pvd"
ARRAY = "disc_count"
COMPONENT = None
TITLE = "disc_count"
COLORMAP = "Viridis (matplotlib)"
KIND = "sequential"
RANGE = [0.0, 1.0]
N_VALUES = None
ANNOTATIONS = []
BELOW_RANGE_GREY = False
THRESHOLD = None
THRESHOLD_LABEL = None
NAN_LABEL = None
FLUID_FIRST = False
FOCUS_BOUNDS = None
DIM = 2
POINT_RADIUS = 0.005
PARTS = []
RESOLUTION = [1600, 900]
PNG_PREFIX = "Case_disc_count"
# --- end of settings ---

import os
import sys

import paraview.simple
from paraview.simple import *  # noqa: F401,F403

paraview.simple._DisableFirstRenderCameraReset()


def _png_dir():
    argv = list(getattr(sys, "argv", []) or [])
    if "--png" in argv:
        i = argv.index("--png")
        if i + 1 >= len(argv):
            raise SystemExit("--png needs a directory")
        return argv[i + 1]
    return PNG_DIR


def _is_batch():
    try:
        from paraview.modules.vtkRemotingCore import vtkProcessModule
    except ImportError:
        return False
    pm = vtkProcessModule.GetProcessModule()
    return pm is not None and pm.GetProcessType() == vtkProcessModule.PROCESS_BATCH


def _pvd():
    # Prefer the series beside this script, so the output directory can be moved.
    here = globals().get("__file__")
    if here:
        candidate = os.path.join(os.path.dirname(os.path.abspath(here)), PVD_NAME)
        if os.path.isfile(candidate):
            return candidate
    if os.path.isfile(PVD_PATH):
        return PVD_PATH
    raise SystemExit(f"cannot find {PVD_NAME} next to this script nor at {PVD_PATH}")


reader = PVDReader(registrationName=PVD_NAME, FileName=_pvd())
times = list(reader.TimestepValues) if reader.TimestepValues else [0.0]
scene = GetAnimationScene()
scene.UpdateAnimationUsingDataTimeSteps()
view = GetActiveViewOrCreate("RenderView")
view.Background = [1.0, 1.0, 1.0]
try:
    view.UseColorPaletteForBackground = 0
except AttributeError:
    pass
view.OrientationAxesVisibility = 1
view.OrientationAxesLabelColor = [0.1, 0.1, 0.1]


def _particles(source, radius):
    display = Show(source, view)
    display.SetRepresentationType("Point Gaussian")
    display.ShaderPreset = "Plain circle"
    display.GaussianRadius = radius
    display.ScaleByArray = 0
    return display


def _threshold(name, invert):
    out = Threshold(registrationName=name, Input=reader)
    out.Scalars = ["POINTS", THRESHOLD[0]]
    if THRESHOLD[2] is None:
        out.ThresholdMethod = "Above Upper Threshold"
        out.UpperThreshold = THRESHOLD[1]
    else:
        out.ThresholdMethod = "Between"
        out.LowerThreshold, out.UpperThreshold = THRESHOLD[1], THRESHOLD[2]
    out.Invert = 1 if invert else 0
    return out


def _type_threshold(name, invert):
    # Type 3 is fluid; the others are walls, moving boundaries and floating bodies.
    out = Threshold(registrationName=name, Input=reader)
    out.Scalars = ["POINTS", "Type"]
    out.ThresholdMethod = "Between"
    out.LowerThreshold = out.UpperThreshold = 3
    out.Invert = 1 if invert else 0
    return out


def _context(source, radius):
    # Particles shown for context only: small, pale, uncoloured; in 3D nearly transparent,
    # so the walls in front of the fluid do not hide it.
    context = _particles(source, radius)
    context.ColorArrayName = ["POINTS", ""]
    context.AmbientColor = context.DiffuseColor = [0.93, 0.93, 0.93]
    if DIM == 3:
        context.AmbientColor = context.DiffuseColor = [0.55, 0.55, 0.55]
        context.Opacity = 0.08
    return context


if THRESHOLD:
    # The other particles stay visible, small and paler than the middle of any colour map
    # (Cool to Warm is 0.87 grey at 0), as context (not drawn under the kept); the kept
    # particles get a dark edge, so a kept one of value near 0 never looks like the others.
    context = _context(_threshold("others", True), POINT_RADIUS * 0.6)
    shown = _threshold(f"{THRESHOLD[0]} kept", False)
elif FLUID_FIRST:
    # 3D: the fluid coloured, the boundary particles as a faint context around it
    context = _context(_type_threshold("boundary", True), POINT_RADIUS * 0.6)
    shown = _type_threshold("fluid", False)
else:
    shown = reader
display = _particles(shown, POINT_RADIUS)
if THRESHOLD:
    display.ShaderPreset = "Black-edged circle"
    # A caption on a frame where the threshold keeps nothing (instead of a silent blank).
    empty = PythonAnnotation(registrationName="empty frame", Input=shown)
    empty.ArrayAssociation = "Point Data"
    empty.Expression = (
        f"'no particle with {THRESHOLD_LABEL} in this part' "
        "if input.GetNumberOfPoints() == 0 else ''"
    )
    empty_display = Show(empty, view)
    empty_display.Color = [0.75, 0.1, 0.1]
    empty_display.FontSize = 20
    empty_display.WindowLocation = "Upper Center"
if COMPONENT is None:
    ColorBy(display, ("POINTS", ARRAY))
else:
    ColorBy(display, ("POINTS", ARRAY, COMPONENT))
lut = GetColorTransferFunction(ARRAY)
if not lut.ApplyPreset(COLORMAP, True):
    raise SystemExit(f"ParaView has no colour map preset named {COLORMAP!r}")
lut.AutomaticRescaleRangeMode = "Never"
lut.RescaleTransferFunction(RANGE[0], RANGE[1])
lut.NanColor = [0.6, 0.6, 0.6]
lut.UseBelowRangeColor = 1 if BELOW_RANGE_GREY else 0
lut.BelowRangeColor = [0.6, 0.6, 0.6]
if KIND == "categorical":
    lut.InterpretValuesAsCategories = 1
    lut.Annotations = [str(x) for pair in ANNOTATIONS for x in (repr(int(pair[0])), pair[1])]
    lut.IndexedColors = [c for pair in ANNOTATIONS for c in pair[2]]
elif KIND == "discrete":
    lut.Discretize = 1
    lut.NumberOfTableValues = N_VALUES
GetOpacityTransferFunction(ARRAY).RescaleTransferFunction(RANGE[0], RANGE[1])
display.SetScalarBarVisibility(view, True)
bar = GetScalarBar(lut, view)
bar.Title = TITLE
bar.ComponentTitle = ""
if NAN_LABEL:
    # the grey swatch labelled: NaN and the -1 fill below the range are the same grey
    bar.DrawNanAnnotation = 1
    bar.NanAnnotation = NAN_LABEL
bar.TitleColor = bar.LabelColor = [0.1, 0.1, 0.1]
bar.TitleFontSize = 18
bar.LabelFontSize = 16
bar.WindowLocation = "Any Location"
bar.Orientation = "Vertical"
bar.Position = [0.90, 0.12]
bar.ScalarBarLength = 0.7
if KIND == "discrete":
    bar.AutomaticLabelFormat = 0
    bar.LabelFormat = "%.0f"
    bar.RangeLabelFormat = "%.0f"
    bar.AddRangeLabels = 0
    bar.UseCustomLabels = 1
    step = max(1, N_VALUES // 8)
    bar.CustomLabels = [RANGE[0] + 0.5 + i for i in range(0, N_VALUES, step)]

clock = AnnotateTime(registrationName="time")
clock.Format = CASE + "   t = {time:.4f} s" + ("   (x-z plane)" if DIM == 2 else "")
clock_display = Show(clock, view)
clock_display.Color = [0.1, 0.1, 0.1]
clock_display.FontSize = 16
clock_display.WindowLocation = "Upper Left Corner"

scene.AnimationTime = times[0]
if _is_batch():
    view.ViewSize = RESOLUTION  # the GUI keeps its window's size
view.Update()
info = reader.GetDataInformation().GetBounds()
center = [0.5 * (info[0] + info[1]), 0.5 * (info[2] + info[3]), 0.5 * (info[4] + info[5])]
size = max(info[1] - info[0], info[3] - info[2], info[5] - info[4], 1e-9)
if DIM == 2:
    # Look along +y at the x-z plane: x to the right, z up, no perspective.
    view.CameraParallelProjection = 1
    view.CameraFocalPoint = center
    view.CameraPosition = [center[0], center[1] - 5.0 * size, center[2]]
    view.CameraViewUp = [0.0, 0.0, 1.0]
    view.InteractionMode = "2D"
    view.OrientationAxesVisibility = 0  # it would sit on the tank; the title says x-z
else:
    view.CameraFocalPoint = center
    view.CameraPosition = [center[0] + 1.2 * size, center[1] - 1.8 * size, center[2] + 1.0 * size]
    view.CameraViewUp = [0.0, 0.0, 1.0]
if DIM == 2:
    # Fit the x-z extent in the left 85 % of the image; the colour bar takes the rest.
    width, height = view.ViewSize if min(view.ViewSize) > 0 else RESOLUTION
    aspect = float(width) / height
    dx, dz = info[1] - info[0], info[5] - info[4]
    scale = 0.5 * max(dz, dx / (0.85 * aspect), 1e-9) * 1.08 + POINT_RADIUS
    view.CameraParallelScale = scale
    shift = 0.075 * 2.0 * scale * aspect
    view.CameraFocalPoint = [center[0] + shift, center[1], center[2]]
    view.CameraPosition = [center[0] + shift, center[1] - 5.0 * size, center[2]]
elif FOCUS_BOUNDS:
    view.ResetCamera(*FOCUS_BOUNDS)  # frame the fluid of every part, not the whole tank
else:
    view.ResetCamera(False)
Render(view)

png_dir = _png_dir()
if png_dir and _is_batch():
    os.makedirs(png_dir, exist_ok=True)
    for i, t in enumerate(times):
        scene.AnimationTime = t
        part = PARTS[i] if i < len(PARTS) else i
        name = os.path.join(png_dir, f"{PNG_PREFIX}_{part:04d}.png")
        SaveScreenshot(name, view, ImageResolution=RESOLUTION, TransparentBackground=0)
    print(f"wrote {len(times)} PNG(s) to {png_dir}")
elif png_dir:
    print("PNG output needs pvbatch; the view is set up, not saved")
