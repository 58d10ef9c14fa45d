"""A ready-made ParaView view of a ``dsph-post run`` output directory.

:func:`write_view_script` writes ``OUT/view_<stem>.py`` (``<stem>`` =
``<case>_<array>[_<component>][_<threshold>]``; its PNGs are ``<stem>_NNNN.png``), a ParaView
Python script that uses only ``paraview.simple``. It opens ``OUT/<case>.pvd`` as one time
series, colours the particles by an array with a colour map and range chosen from the data
(over every part, ignoring NaN and the ``-1`` fill of stage arrays on boundary particles),
optionally keeps only flagged or coherent particles, and for 2D runs looks along the y axis
at the x-z plane. The same script runs in the GUI (``paraview --script=view_....py``: it
only sets up the view) and in ``pvbatch`` (``pvbatch view_....py --png DIR``: one PNG per
part). The script is the real Python file ``dsph_post/paraview_view.py`` (linted with the
package) below a settings block written here.
:func:`run_view_script` runs it with ``pvbatch``, through ``xvfb-run -a`` when there is no
display.

Everything the script needs is decided here, at generation time, from ``OUT/manifest.json``
and the ``.vtp`` files, so a bad request (unknown array, ``coherent`` threshold on a run
without a ``coherent`` array, no manifest) fails here with a clear message, not later inside
ParaView.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import os
import random
import re
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import __version__
from .errors import DsphPostError, InputError, SettingsError
from .frame import FLUID
from .outputs import OutputFolder, open_output
from .stages import labels as stage_labels

# The coded arrays' categories (``disc_status``, ``coherent``, ...) are their stages'
# (``Stage.labels``): :func:`color_spec` shows those labels and colours.
#: Arrays that hold a magnitude (never negative) in a 3D run though named like vorticity.
_MAGNITUDE_3D = ("vorticity",)
#: Integer arrays with at most this many distinct values in their range get a discrete map.
MAX_DISCRETE_VALUES = 16
#: Fill value of integer stage arrays on particles a stage does not cover.
INT_FILL = -1

_SEQUENTIAL = "Viridis (matplotlib)"
_DISCRETE = "Viridis (matplotlib)"
_DIVERGING = "Cool to Warm"
_CATEGORICAL = "Brewer Qualitative Set1"
_COMPONENTS = {"x": 0, "y": 1, "z": 2}
_SIGNED_NAMES = ("vor", "vort", "omega")


#: What a ``dsph-post run`` output folder holds: the one model of it (dsph_post/outputs.py).
RunOutput = OutputFolder

#: The unit of every per-particle array a run writes ("-": a count, code or ratio), as
#: docs/outputs.md's table gives them (tests/test_outputs_doc.py checks the two agree); the
#: view's colour bar is titled ``NAME [unit]``.
ARRAY_UNITS = {
    "Idp": "-",
    "Vel": "m/s",
    "Rhop": "kg/m^3",
    "Press": "Pa",
    "Mass": "kg",
    "Type": "-",
    "Mk": "-",
    "seq_len": "-",
    "disc_count": "-",
    "disc_first": "-",
    "disc_sigma": "m p / rho^2",
    "disc_threshold": "m p / rho^2",
    "disc_pvalue": "-",
    "disc_step": "m p / rho^2",
    "disc_spikes": "-",
    "disc_status": "-",
    "Vor": "1/s",
    "vorticity": "1/s",
    "wavelet_coeff": "1/s",
    "coherent": "-",
    "coherent_high": "-",
    "vorticity_coherent": "1/s",
    "vorticity_incoherent": "1/s",
    "acc": "m/s^2",
    "acc_segment": "m/s^2",
    "movement_delta": "m",
    "movement_rel": "-",
    "region": "-",
    "disc_parts": "-",
    "movement_cumulative": "m",
}
#: The input arrays (``Frame.arrays()``), which have a value on every particle.
_INPUT_ARRAYS = ("Idp", "Vel", "Rhop", "Press", "Mass", "Type", "Mk")
#: Units of the PartVTK arrays an input may hold besides those above (kept unchanged).
INPUT_UNITS = {"Ace": "m/s^2", "Vor": "1/s", "Press": "Pa"}


def array_unit(name: str) -> str | None:
    """The unit of a point array (``Vor_input``: as ``Vor``), None when unknown."""
    if name in ARRAY_UNITS:
        return ARRAY_UNITS[name]
    base = name[: -len("_input")] if name.endswith("_input") else name
    return ARRAY_UNITS.get(base, INPUT_UNITS.get(base))


def bar_title(name: str, component: str | None) -> str:
    """The colour bar's title: ``NAME [COMPONENT] [unit]`` (no unit for codes and counts)."""
    title = name if component is None else f"{name} {component}"
    unit = array_unit(name)
    return title if unit in (None, "-") else f"{title} [{unit}]"


#: At most this many values per part go into the series' pooled percentiles (a fixed-seed
#: sample of a larger part), so the colour range costs the same whatever the part size.
POOL_PER_PART = 200_000
#: The pooled percentiles of the colour range: [LOW, HIGH] for a sequential map; for a
#: diverging one, ABS of |value| (signed fields such as vorticity are heavy-tailed: on the
#: v5.4 sloshing tank |vorticity| has median 0.73, 95th percentile 6.4, 99th 21.6 1/s over
#: its 11 parts; +-21.6 left nearly every particle the map's pale middle).
RANGE_PERCENTILES = (1.0, 99.0)
ABS_PERCENTILE = 95.0


def pooled_range(samples: list[np.ndarray]) -> tuple[float, float, float]:
    """Robust range of a series: (LOW, HIGH percentile, ABS percentile of |v|) over all parts.

    The percentiles are taken over every part's values together (a per-part sample of at most
    :data:`POOL_PER_PART`), not per part: a few parts with spikes no longer set the range of
    the whole series.
    """
    values = np.concatenate([np.asarray(v, dtype=np.float64).ravel() for v in samples])
    values = values[np.isfinite(values)]
    if values.size == 0:
        return 0.0, 1.0, 1.0
    lo, hi = np.percentile(values, RANGE_PERCENTILES)
    amax = float(np.percentile(np.abs(values), ABS_PERCENTILE))
    return float(lo), float(hi), amax


def _pool_sample(values: np.ndarray, seed: int) -> np.ndarray:
    if values.size <= POOL_PER_PART:
        return values
    rng = np.random.default_rng(seed)
    return values[rng.choice(values.size, POOL_PER_PART, replace=False)]


def read_output(out_dir: str | Path) -> OutputFolder:
    """Open a ``dsph-post run`` output folder and check its series is complete.

    Parameters
    ----------
    out_dir : str or Path
        Directory written by ``dsph-post run PATH -o OUT``.

    Returns
    -------
    OutputFolder

    Raises
    ------
    InputError
        When the directory, its ``manifest.json``, the ``.pvd`` or a part's ``.vtp`` is
        missing, or the manifest lacks a required key
        (:func:`dsph_post.outputs.open_output`, :meth:`OutputFolder.check_series`).
    """
    return open_output(out_dir).check_series()


def _vtp_reader(path: Path, arrays: list[str]):
    """Return a VTK reader of ``path`` that has loaded only the point arrays ``arrays``."""
    from vtkmodules.vtkIOXML import vtkXMLPolyDataReader

    from .io.vtp import vtk_quiet
    from .outputs import REPAIR

    reader = vtkXMLPolyDataReader()
    reader.SetFileName(str(path))
    with vtk_quiet():
        reader.UpdateInformation()
        selection = reader.GetPointDataArraySelection()
        selection.DisableAllArrays()
        for name in arrays:
            selection.EnableArray(name)
        reader.Update()
    out = reader.GetOutput()
    if reader.GetErrorCode() != 0 or out is None or out.GetPoints() is None:
        raise InputError(path, f"not a readable VTK XML PolyData file (damaged?); {REPAIR}")
    return reader


def point_arrays(run: RunOutput) -> dict[str, tuple[int, str]]:
    """Map the first part's point arrays to (number of components, numpy dtype name)."""
    from vtkmodules.util.numpy_support import get_numpy_array_type

    path = run.vtp(run.parts[0])
    reader = _vtp_reader(path, [])
    names = [reader.GetPointArrayName(i) for i in range(reader.GetNumberOfPointArrays())]
    reader = _vtp_reader(path, names)
    pd = reader.GetOutput().GetPointData()
    out = {}
    for name in names:
        arr = pd.GetArray(name)
        if arr is None:
            continue
        dtype = np.dtype(get_numpy_array_type(arr.GetDataType())).name
        out[name] = (arr.GetNumberOfComponents(), dtype)
    return out


def _values(run: RunOutput, part: dict, name: str, component: int | None) -> np.ndarray:
    """Return one array of one part as flat float64 values (a component or the magnitude)."""
    from vtkmodules.util.numpy_support import vtk_to_numpy

    path = run.vtp(part)
    arr = _vtp_reader(path, [name]).GetOutput().GetPointData().GetArray(name)
    if arr is None:
        raise InputError(path, f"point array {name!r} missing (present in the first part)")
    values = np.asarray(vtk_to_numpy(arr), dtype=np.float64)
    if values.ndim == 2:
        values = values[:, component] if component is not None else np.linalg.norm(values, axis=1)
    return values


def _parse_array(spec: str, arrays: dict[str, tuple[int, str]]) -> tuple[str, int | None]:
    """Split ``NAME`` or ``NAME:X|Y|Z|0..n-1|Magnitude`` into the name and a component."""
    name, _, comp = spec.partition(":")
    if name not in arrays:
        raise SettingsError(
            f"unknown array {name!r}; the outputs have: {', '.join(sorted(arrays))}"
        )
    ncomp = arrays[name][0]
    if not comp:
        return name, None
    if ncomp == 1:
        raise SettingsError(f"array {name!r} has one component; drop ':{comp}'")
    key = comp.strip().lower()
    if key in ("magnitude", "mag"):
        return name, None
    index = _COMPONENTS.get(key, int(key) if key.isdigit() else None)
    if index is None or index >= ncomp:
        raise SettingsError(
            f"component {comp!r} of {name!r}: use X, Y, Z, 0..{ncomp - 1} or Magnitude"
        )
    return name, index


def _estimate_spacing(run: RunOutput) -> float:
    """Estimate the particle spacing: median nearest-neighbour distance in the first part."""
    from scipy.spatial import cKDTree
    from vtkmodules.util.numpy_support import vtk_to_numpy

    extra = run.data
    for dp in (extra.get("dp"), (extra.get("constants") or {}).get("dp")):
        if isinstance(dp, (int, float)) and dp > 0:
            return float(dp)
    out = _vtp_reader(run.vtp(run.parts[0]), []).GetOutput()
    if out.GetNumberOfPoints() < 2:
        return 1.0
    pts = vtk_to_numpy(out.GetPoints().GetData()).astype(np.float64)
    rng = np.random.default_rng(0)
    sample = pts if len(pts) <= 5000 else pts[rng.choice(len(pts), 5000, replace=False)]
    dist, _ = cKDTree(pts).query(sample, k=2)
    d = dist[:, 1]
    d = d[d > 0]
    return float(np.median(d)) if d.size else 1.0


def _bounds(run: RunOutput) -> list[float]:
    """Bounds (xmin, xmax, ymin, ymax, zmin, zmax) of the first part."""
    out = _vtp_reader(run.vtp(run.parts[0]), []).GetOutput()
    return [float(b) for b in out.GetBounds()]


def _fluid_bounds(run: RunOutput) -> list[float] | None:
    """Bounds of the fluid particles over every part (a 3D view frames them, not the tank)."""
    from vtkmodules.util.numpy_support import vtk_to_numpy

    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for part in run.parts:
        out = _vtp_reader(run.vtp(part), ["Type"]).GetOutput()
        kind = out.GetPointData().GetArray("Type")
        if kind is None or out.GetNumberOfPoints() == 0:
            continue
        pts = vtk_to_numpy(out.GetPoints().GetData())[vtk_to_numpy(kind) == FLUID]
        if len(pts):
            lo, hi = np.minimum(lo, pts.min(axis=0)), np.maximum(hi, pts.max(axis=0))
    if not np.all(np.isfinite(lo)):
        return None
    return [float(v) for pair in zip(lo, hi, strict=True) for v in pair]


@dataclass(frozen=True)
class ColorSpec:
    """How the script colours the particles.

    Attributes
    ----------
    kind : str
        ``"categorical"``, ``"discrete"``, ``"diverging"`` or ``"sequential"``.
    preset : str
        ParaView colour map preset name.
    vmin, vmax : float
        Colour range.
    n_values : int or None
        Number of colour bands of a discrete map.
    annotations : tuple of (float, str, (r, g, b))
        Values, labels and colours of a categorical map.
    below_range_grey : bool
        Draw values below the range grey (the ``-1`` fill of integer stage arrays).
    """

    kind: str
    preset: str
    vmin: float
    vmax: float
    n_values: int | None = None
    annotations: tuple[tuple[float, str, tuple[float, float, float]], ...] = ()
    below_range_grey: bool = False


def color_spec(
    run: RunOutput, name: str, component: int | None, colormap: str | None = None
) -> ColorSpec:
    """Choose colour map kind, preset and range for an array from its values over all parts.

    NaN values are ignored, and so is the ``-1`` fill of integer stage arrays (those
    particles are drawn grey). ``disc_status`` is categorical with its code labels; other
    integer arrays spanning at most :data:`MAX_DISCRETE_VALUES` values are discrete; arrays
    with values of both signs (or named like vorticity) get a diverging map symmetric about
    zero to the 95th percentile of |value|; everything else a sequential map from the 1st to
    the 99th percentile; the percentiles are over the values of every part together
    (:func:`pooled_range`), so the range suits the whole series.
    ``coherent`` and ``coherent_high`` (1 coherent, 0 incoherent, -1 not classified) are
    categorical with those labels; ``vorticity`` of a 3D run is a magnitude, so sequential.

    Parameters
    ----------
    run : RunOutput
    name : str
        Point array name.
    component : int or None
        Component of a vector array, None for its magnitude.
    colormap : str, optional
        ParaView preset to use instead of the chosen one.

    Returns
    -------
    ColorSpec
    """
    arrays = point_arrays(run)
    ncomp, dtype = arrays[name]
    is_int = np.issubdtype(np.dtype(dtype), np.integer) and (ncomp == 1 or component is not None)
    is_stage = name in run.all_stage_arrays()
    coded = stage_labels().get(name) if is_int else None
    lo, hi, plo, phi, amax = math.inf, -math.inf, math.inf, -math.inf, 0.0
    pool = []
    for i, part in enumerate(run.parts):
        v = _values(run, part, name, component)
        v = v[np.isfinite(v)]
        if is_int and is_stage and coded is None:
            v = v[v != INT_FILL]
        if v.size == 0:
            continue
        lo, hi = min(lo, float(v.min())), max(hi, float(v.max()))
        if not is_int:
            pool.append(_pool_sample(v, i))
    if pool:
        plo, phi, amax = pooled_range(pool)
    if not math.isfinite(lo):  # no valid value anywhere: any range will do
        lo, hi, plo, phi, amax = 0.0, 1.0, 0.0, 1.0, 1.0
    if coded:
        labels = tuple((float(k), text, rgb) for k, (text, rgb) in coded.items())
        spec = ColorSpec(
            "categorical", _CATEGORICAL, float(min(coded)), float(max(coded)), None, labels
        )
    elif is_int and hi - lo + 1 <= MAX_DISCRETE_VALUES:
        n = int(hi - lo) + 1
        spec = ColorSpec("discrete", _DISCRETE, lo - 0.5, hi + 0.5, n, (), is_stage)
    elif is_int:
        spec = ColorSpec("sequential", _SEQUENTIAL, lo, hi, None, (), is_stage)
    elif (ncomp == 1 or component is not None) and (
        (lo < 0.0 < hi)
        or (name.lower().startswith(_SIGNED_NAMES) and not (run.dim == 3 and name in _MAGNITUDE_3D))
    ):
        a = amax if amax > 0 else max(abs(lo), abs(hi), 1e-30)
        spec = ColorSpec("diverging", _DIVERGING, -a, a)
    else:
        if not phi > plo:
            plo, phi = (lo, hi) if hi > lo else (lo - 0.5, lo + 0.5)
        spec = ColorSpec("sequential", _SEQUENTIAL, plo, phi)
    if colormap:
        spec = dataclasses.replace(spec, preset=colormap)
    return spec


def _threshold(run: RunOutput, threshold: str | None, arrays: dict) -> tuple | None:
    """Check a threshold request against the manifest; return (array, lower, upper) kept."""
    if threshold is None:
        return None
    from .stages import thresholds

    known = thresholds()  # the stages' own selections (Stage.thresholds)
    if threshold not in known:
        raise SettingsError(f"threshold {threshold!r}: use one of {', '.join(known)}")
    name, lower, upper = known[threshold]
    if name not in run.all_stage_arrays():
        have = ", ".join(run.all_stage_arrays()) or "none"
        raise SettingsError(
            f"threshold {threshold!r} needs the stage array {name!r}, which this run did not "
            f"produce (manifest {run.manifest} lists: {have})"
        )
    if name not in arrays:
        raise InputError(run.vtp(run.parts[0]), f"stage array {name!r} missing from the file")
    return (name, lower, upper)


_PRESETS_SCRIPT = """
from paraview import servermanager
p = servermanager.vtkSMTransferFunctionPresets.GetInstance()
for i in range(p.GetNumberOfPresets()):
    print("PRESET:" + p.GetPresetName(i))
"""


@functools.lru_cache(maxsize=1)
def paraview_presets() -> tuple[str, ...] | None:
    """The colour map presets of the ParaView installed here, or None when it is not found.

    Asked once per process from ``pvbatch`` (a few seconds).
    """
    try:
        cmd = _pvbatch_command()
    except DsphPostError:
        return None
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        script = Path(tmp) / "presets.py"
        script.write_text(_PRESETS_SCRIPT, encoding="utf-8")
        try:
            proc = subprocess.run(
                [*cmd, str(script)], capture_output=True, text=True, timeout=120, check=False
            )
        except (OSError, subprocess.TimeoutExpired):
            return None
    names = tuple(
        ln[len("PRESET:") :].strip() for ln in proc.stdout.splitlines() if ln.startswith("PRESET:")
    )
    return names or None


def check_colormap(name: str) -> None:
    """Raise :class:`SettingsError` when ParaView here has no colour map preset ``name``.

    Without ParaView (no ``pvbatch``) the name cannot be checked here; the view script
    refuses it when it runs.
    """
    presets = paraview_presets()
    if presets is None or name in presets:
        return
    import difflib

    same_case = [p for p in presets if p.lower() == name.lower()]
    close = same_case or difflib.get_close_matches(name, presets, n=4, cutoff=0.5)
    if not close:
        close = [p for p in presets if name.lower() in p.lower()][:4]
    hint = f"; did you mean {', '.join(repr(c) for c in close)}?" if close else ""
    raise SettingsError(
        f"unknown colour map {name!r}: ParaView has no such preset ({len(presets)} presets, "
        f"e.g. {_SEQUENTIAL!r}, {_DIVERGING!r}, 'Turbo'){hint}"
    )


def write_view_script(
    out_dir: str | Path,
    array: str = "disc_count",
    colormap: str | None = None,
    threshold: str | None = None,
    png_dir: str | Path | None = None,
) -> Path:
    """Write ``OUT/view_<case>_<array>...py``, a ParaView script showing the run's particles.

    Parameters
    ----------
    out_dir : str or Path
        Output directory of ``dsph-post run``.
    array : str
        Point array to colour by; ``NAME:X`` (``Y``, ``Z``, an index or ``Magnitude``) picks a
        component of a vector array, whose magnitude is used otherwise.
    colormap : str, optional
        ParaView colour map preset name; by default chosen from the array (see
        :func:`color_spec`). Checked against the presets of the ParaView installed here
        (:func:`check_colormap`).
    threshold : {None, "flagged", "coherent"}
        Keep only particles with ``disc_count >= 1`` or ``coherent == 1``; the others are
        drawn light grey for context.
    png_dir : str or Path, optional
        Written into the script as its default PNG directory; under ``pvbatch`` it then saves
        one PNG per part there (``--png DIR`` on the script's command line overrides it).

    Returns
    -------
    Path
        The script written.

    Raises
    ------
    InputError
        When ``out_dir`` is not a complete ``dsph-post run`` output.
    SettingsError
        For an unknown array or component, an unknown colour map, an unknown threshold, or
        a threshold whose array the run did not produce.
    """
    run = read_output(out_dir)
    arrays = point_arrays(run)
    name, component = _parse_array(array, arrays)
    thr = _threshold(run, threshold, arrays)
    if colormap:
        check_colormap(colormap)
    spec = color_spec(run, name, component, colormap)
    ncomp = arrays[name][0]
    comp_label = None
    if ncomp > 1:
        comp_label = "Magnitude" if component is None else ("X", "Y", "Z")[component]
        if component is not None and ncomp != 3:
            comp_label = str(component)
    bounds = _bounds(run)
    spacing = _estimate_spacing(run)
    if run.dim == 2:
        w, h = bounds[1] - bounds[0], bounds[5] - bounds[4]
    else:
        w, h = 4.0, 3.0
    aspect = w / h if w > 0 and h > 0 else 16 / 9
    width = 1600
    height = int(min(1600, max(500, round(width / (aspect * 1.15) + 120))))
    height += height % 2  # even sizes suit video encoders
    title = bar_title(name, comp_label)
    settings = {
        "CASE": run.case,
        "PVD_NAME": run.pvd.name,
        "PVD_PATH": str(run.pvd),
        "ARRAY": name,
        "COMPONENT": comp_label,
        "TITLE": title,
        "COLORMAP": spec.preset,
        "KIND": spec.kind,
        "RANGE": [spec.vmin, spec.vmax],
        "N_VALUES": spec.n_values,
        "ANNOTATIONS": [[v, label, list(rgb)] for v, label, rgb in spec.annotations],
        "BELOW_RANGE_GREY": spec.below_range_grey,
        "THRESHOLD": list(thr) if thr else None,
        "THRESHOLD_LABEL": _threshold_label(thr),
        "NAN_LABEL": _nan_label(name, spec),
        "FLUID_FIRST": run.dim == 3 and "Type" in arrays,
        "FOCUS_BOUNDS": _fluid_bounds(run) if run.dim == 3 and "Type" in arrays else None,
        "DIM": run.dim,
        "POINT_RADIUS": 0.5 * spacing,
        "PARTS": [int(p["part"]) for p in run.parts],
        "RESOLUTION": [width, height],
        "PNG_PREFIX": _output_stem(run.case, name, comp_label, threshold),
    }
    png = None if png_dir is None else str(Path(png_dir).resolve())
    lines = [
        f"# ParaView view of dsph-post run {run.case!r}, written by dsph-post {__version__}.",
        "#   GUI:  paraview --script=THIS_FILE",
        "#   PNGs: pvbatch THIS_FILE --png DIR   (xvfb-run -a pvbatch ... without a display)",
        "# Edit the settings below freely; they were chosen from the data when written.",
        f"PNG_DIR = {png!r}",
    ]
    lines += [f"{k} = {v!r}" for k, v in settings.items()]
    text = "\n".join(lines) + "\n" + _script_body()
    compile(text, "view script", "exec")  # a bug here must never reach the user's ParaView
    path = run.out_dir / f"view_{settings['PNG_PREFIX']}.py"
    path.write_text(text, encoding="utf-8")
    return path


def _threshold_label(thr: tuple | None) -> str | None:
    """How the caption of an empty frame names the threshold: ``coherent == 1``."""
    if not thr:
        return None
    name, lower, upper = thr
    if upper is None:
        return f"{name} >= {lower:g}"
    return f"{name} == {lower:g}" if lower == upper else f"{lower:g} <= {name} <= {upper:g}"


def _nan_label(name: str, spec: ColorSpec) -> str | None:
    """The label of the colour bar's grey swatch (NaN, or the -1 fill below the range).

    Stage arrays are NaN / -1 on the particles the stage does not compute, which are the
    boundary particles (and fluid particles a stage leaves out); input arrays have no NaN.
    """
    if spec.kind == "categorical":
        return None  # its -1 category carries its own label
    if name not in ARRAY_UNITS or name in _INPUT_ARRAYS:
        return None  # an input array: no NaN, no fill
    return "not fluid / not computed"


def _output_stem(case: str, name: str, component: str | None, threshold: str | None) -> str:
    """``<case>_<array>[_<component>][_<threshold>]``: the stem of the script and its PNGs."""
    parts = [case, name]
    if component is not None:
        parts.append(component.lower())
    if threshold:
        parts.append(threshold)
    return "_".join(parts)


#: The view script's file; everything after this line of it is copied into each script.
VIEW_TEMPLATE = Path(__file__).with_name("paraview_view.py")
_END_OF_SETTINGS = "# --- end of settings ---\n"


def _script_body() -> str:
    """The view script after its settings block (dsph_post/paraview_view.py)."""
    text = VIEW_TEMPLATE.read_text(encoding="utf-8")
    return text.split(_END_OF_SETTINGS, 1)[1]


#: Xvfb's arguments under xvfb-run. ``-noreset``: by default Xvfb resets when its last client
#: disconnects, and pvbatch disconnects after probing OpenGL and connects again to render;
#: a connection during the reset fails ("bad X server connection", SIGABRT, exit 134). On
#: this machine, right after a ``dsph-post run``, pvbatch under plain ``xvfb-run -a``
#: aborted in 4 of 10 starts (and in CI, twice in a row); with ``-noreset`` in 0 of 12.
XVFB_ARGS = "-screen 0 1280x1024x24 -noreset"

#: Where local X servers put their sockets (``X<N>`` for display ``:N``).
X11_SOCKET_DIR = "/tmp/.X11-unix"


def display_usable(display: str | None, timeout: float = 2.0) -> bool:
    """Whether an X server accepts connections on ``display`` (``:N``, ``:N.S``, ``host:N``).

    A DISPLAY can be left set with no server behind it (a closed ssh -X session, a killed
    Xvfb), and pvbatch then aborts with "bad X server connection" (exit 134), so the
    variable alone is not trusted: a local display is tried on its socket
    ``/tmp/.X11-unix/XN`` (and Linux's abstract one), a remote one on TCP port 6000 + N.
    """
    import socket

    if not display:
        return False
    match = re.fullmatch(r"(?P<host>[^:]*):(?P<num>\d+)(?:\.\d+)?", display.strip())
    if match is None:
        return False
    host, num = match["host"], int(match["num"])
    if host in ("", "unix"):
        paths = [f"{X11_SOCKET_DIR}/X{num}"]
        if sys.platform.startswith("linux"):
            paths.insert(0, f"\0{X11_SOCKET_DIR}/X{num}")
        for path in paths:
            try:
                with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as sock:
                    sock.settimeout(timeout)
                    sock.connect(path)
                return True
            except OSError:
                continue
        return False
    try:
        with socket.create_connection((host, 6000 + num), timeout=timeout):
            return True
    except OSError:
        return False


def _pvbatch_command() -> list[str]:
    """Return the command that runs ``pvbatch`` here (via ``xvfb-run -a`` when headless)."""
    pvbatch = shutil.which("pvbatch")
    if pvbatch is None:
        raise DsphPostError(
            "pvbatch (ParaView's batch renderer) is not installed or not on PATH; "
            "on Debian/Ubuntu: apt-get install --no-install-recommends paraview "
            "python3-paraview xvfb"
        )
    if sys.platform in ("win32", "darwin") or display_usable(os.environ.get("DISPLAY")):
        return [pvbatch]
    display = os.environ.get("DISPLAY")
    why = "DISPLAY is unset" if not display else f"no X server answers on DISPLAY={display}"
    xvfb = shutil.which("xvfb-run")
    if xvfb is None:
        raise DsphPostError(
            f"no display ({why}) and xvfb-run is missing, so pvbatch cannot render; "
            "install xvfb (apt-get install xvfb) or run under a display"
        )
    # xvfb-run -a takes the first free display from 99 on, and two starting at once can
    # race for the same one; a random starting number makes that unlikely.
    start = random.randint(100, 30000)
    return [xvfb, "-a", "-n", str(start), "-s", XVFB_ARGS, pvbatch]


#: pvbatch's exit codes when it aborts or crashes (SIGABRT, SIGSEGV; by the shell or not).
_CRASH_CODES = (134, 139, -6, -11)


def run_pvbatch(cmd: list[str], timeout: float | None) -> subprocess.CompletedProcess:
    """Run a pvbatch command line, up to twice more if pvbatch crashed while starting to render.

    Under load, pvbatch under a fresh Xvfb sometimes aborts while it probes the OpenGL
    context (SIGABRT in vtkPVRenderingCapabilitiesInformation, measured on this machine
    with other jobs running, twice in a row once) and then works when started again; any
    other failure is returned as it is.
    """
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, check=False)
    for attempt in range(1, 3):
        if proc.returncode not in _CRASH_CODES or "Signal: SIG" not in (proc.stderr or ""):
            break
        time.sleep(1.0 * attempt)
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, check=False)
    return proc


def run_view_script(
    script: str | Path, png_dir: str | Path | None = None, timeout: float | None = 3600
) -> list[Path]:
    """Run a view script with ``pvbatch`` (through ``xvfb-run -a`` when there is no display).

    Parameters
    ----------
    script : str or Path
        A script written by :func:`write_view_script`.
    png_dir : str or Path, optional
        Save one PNG per part here (passed as ``--png DIR``).
    timeout : float, optional
        Seconds before pvbatch is stopped.

    Returns
    -------
    list of Path
        The PNG files in ``png_dir`` written by this run, sorted (empty without ``png_dir``).

    Raises
    ------
    DsphPostError
        When pvbatch (or, without a display, xvfb-run) is missing, fails or times out.
    """
    script = Path(script)
    if not script.is_file():
        raise InputError(script, "view script not found")
    cmd = [*_pvbatch_command(), str(script.resolve())]
    before: dict[Path, float] = {}
    if png_dir is not None:
        png = Path(png_dir).resolve()
        if png.exists() and not png.is_dir():
            raise InputError(png_dir, "--png names a file: give the folder the PNGs go to")
        try:
            png.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise InputError(png_dir, f"cannot make the PNG folder ({exc.strerror})") from exc
        before = {p: p.stat().st_mtime_ns for p in png.glob("*.png")}
        cmd += ["--png", str(png)]
    try:
        proc = run_pvbatch(cmd, timeout)
    except subprocess.TimeoutExpired as exc:
        raise DsphPostError(f"pvbatch did not finish within {timeout} s: {script}") from exc
    if proc.returncode != 0:
        tail = "\n".join((proc.stderr or proc.stdout).strip().splitlines()[-15:])
        raise DsphPostError(f"pvbatch failed (exit {proc.returncode}) on {script}:\n{tail}")
    if png_dir is None:
        return []
    written = [
        p
        for p in sorted(Path(png_dir).resolve().glob("*.png"))
        if before.get(p) != p.stat().st_mtime_ns
    ]
    if not written:
        raise DsphPostError(f"pvbatch ran but wrote no PNG to {png_dir}")
    return written


def plugin_file() -> Path:
    """The ParaView reader plugin shipped in the package (``dsph-post paraview --plugin-path``).

    Load it with Tools > Manage Plugins > Load New in the GUI, or ``LoadPlugin(path,
    ns=globals())`` in pvpython / pvbatch (docs/paraview.md).
    """
    path = Path(__file__).with_name("paraview_plugin") / "DsphPostReader.py"
    if not path.is_file():
        raise InputError(path, "the ParaView plugin is missing from the installed package")
    return path
