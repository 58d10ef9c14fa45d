"""Write a :class:`~dsph_post.synth.scenes.Scene` as a DualSPHysics-style run directory.

Layout, like the real ``<Case>_out/`` of DualSPHysics v5.0 and its PartVTK tool::

    <outdir>/<Case>.xml                 generated-case XML (casexml.write_case_xml)
    <outdir>/Run.out                    log with the solver's part table
    <outdir>/Run.csv                    one-line run summary
    <outdir>/data/Part_Head.ibi4        (formats: bi4)
    <outdir>/data/Part_XXXX.bi4         all particle types, in cell order (bi4)
    <outdir>/particles/PartFluid_XXXX.vtk   fluid only, PartVTK's arrays (vtk)
    <outdir>/particles/PartFluid_XXXX.csv   the same as PartVTK CSV (csv)
    <outdir>/truth/Part_XXXX.npz        the exact answers, Idp order
    <outdir>/truth/scene.json           scene name, parameters, description, truth keys

Every byte is a function of the scene alone (fixed dates, no run identifiers, zip entries
with a fixed timestamp), so writing the same scene twice gives identical files. The
directory is built beside ``outdir`` under a temporary name and renamed into place, so an
interrupted write leaves no half-written run directory.
"""

from __future__ import annotations

import json
import math
import shutil
import uuid
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np

from .. import __version__
from ..errors import SettingsError
from ..frame import FLUID, Frame
from ..io.npz import write_npz
from .scenes import CFL_NUMBER, Scene

__all__ = ["FIXED_DATE", "FORMATS", "write_run", "write_npz", "run_out_text", "step_counts"]

#: Every date the synthetic run files print (so their bytes never change).
FIXED_DATE = "01-01-2020 00:00:00"

#: Part formats :func:`write_run` knows.
FORMATS = ("vtk", "bi4", "csv")


def step_counts(scene: Scene) -> np.ndarray:
    """Total solver steps at each part, for a time step ``CFL h / cs0`` (0 at part 0)."""
    c = scene.constants
    dt = CFL_NUMBER * c.h / c.cs0
    return np.rint(scene.times / dt).astype(np.int64)


def _subset(frame: Frame, index: np.ndarray) -> Frame:
    """Return the frame restricted to (or reordered by) ``index``."""

    def take(a):
        return None if a is None else np.asarray(a)[index]

    return replace(
        frame,
        idp=take(frame.idp),
        pos=take(frame.pos),
        vel=take(frame.vel),
        rho=take(frame.rho),
        press=take(frame.press),
        mass=take(frame.mass),
        ptype=take(frame.ptype),
        mk=take(frame.mk),
        extra={k: take(v) for k, v in frame.extra.items()},
        notes=list(frame.notes),
    )


def _cell_order(frame: Frame, size: float) -> np.ndarray:
    """Particle order by cell of side ``size`` (x fastest, then z), then Idp, as the solver."""
    cell = np.floor(frame.pos / size).astype(np.int64)
    return np.lexsort((frame.idp, cell[:, 0], cell[:, 1], cell[:, 2]))


def _id_range(begin: int, count: int) -> str:
    return f"{begin}-{begin + count - 1}" if count else "-"


def run_out_text(scene: Scene) -> str:
    """Return the ``Run.out`` text of a synthetic run: case values, particles, part table.

    The part table has the solver's exact layout (``Part_0001      0.010019           110
    110      26.96  28-07-2020 12:59:48``) with :data:`FIXED_DATE` as finish time and 0.00
    run seconds per simulated second (no solver ran).
    """
    c = scene.constants
    steps = step_counts(scene)
    times = scene.times
    coefh = c.h / (math.sqrt(c.dim) * c.dp)
    g = c.gravity
    nfx, nmv, nft, nfl = c.casenfixed, c.casenmoving, c.casenfloat, c.casenfluid
    lines = [
        "",
        f" dsph-post {__version__} synth: synthetic scene '{scene.name}'"
        f" (seed {scene.params.get('seed')}); no DualSPHysics solver ran.",
        f" {scene.description}",
        "",
        f"dsph-post synth v{__version__}",
        "====================================",
        f'CaseName="{c.case_name}"',
        f"CaseNp={c.casenp}",
        f"CaseNbound={c.casenbound}",
        f"CaseNfixed={nfx}",
        f"CaseNmoving={nmv}",
        f"CaseNfloat={nft}",
        f"CaseNfluid={nfl}",
        f"Dp={c.dp:g}",
        f"KernelH={c.h:.6f}  (CoefficientH={coefh:g}; H/Dp={c.h / c.dp:g})",
        f"KernelSize={2 * c.h:.6f}",
        f"CteB={c.b:.6f}",
        f"Gamma={c.gamma:.6f}",
        f"RhopZero={c.rho0:.6f}",
        f"Cs0={c.cs0:g}",
        f"CFLnumber={CFL_NUMBER:.6f}",
        f"MassFluid={c.massfluid:.6f}",
        f"MassBound={c.massbound:.6f}",
        f"TimeMax={times[-1]:g}",
        f"TimePart={c.time_out:g}",
        f"Gravity=({g[0]:.6f},{g[1]:.6f},{g[2]:.6f})",
        " ",
        "Particle summary:",
        f"  Fixed....: {nfx}  id:({_id_range(0, nfx)})",
        f"  Moving...: {nmv}  id:({_id_range(nfx, nmv)})",
        f"  Floating.: {nft}  id:({_id_range(nfx + nmv, nft)})",
        f"  Fluid....: {nfl}  id:({_id_range(c.casenbound, nfl)})",
        "",
        f"Total particles: {c.casenp} (bound={c.casenbound} (fx={nfx} mv={nmv} ft={nft})"
        f" fluid={nfl})",
        " ",
        f"Part_{0:04d}{scene.frames[0].n:>12d} particles successfully stored",
        "",
        f"[Initialising simulation (synth{scene.params.get('seed', 0):04d})  {FIXED_DATE}]",
        "PART       PartTime      TotalSteps    Steps    Time/Sec   Finish time        ",
        "=========  ============  ============  =======  =========  ===================",
    ]
    for k in range(1, len(scene.frames)):
        lines.append(
            f"Part_{k:04d}{times[k]:14.6f}{steps[k]:14d}{steps[k] - steps[k - 1]:9d}"
            f"{0.0:11.2f}  {FIXED_DATE}"
        )
    lines += [
        "",
        f"[Simulation finished  {FIXED_DATE}]",
        f"Particles of simulation (initial): {c.casenp}",
        "Excluded particles...............: 0",
        f"Steps of simulation..............: {int(steps[-1])}",
        f"PART files.......................: {len(scene.frames)}",
        "",
        "Finished execution (code=0).",
        "",
    ]
    return "\n".join(lines)


_RUN_CSV_HEADER = (
    "#RunName;Rcode-VersionInfo;DateTime;Np;TSimul;TSeg;TTotal;MemCpu;MemGpu;Steps;GPIPS;"
    "PhysicalTime;PartFiles;PartsOut;MaxParticles;MaxCells;Hardware;RunMode;Configuration;"
    "Nbound;Nfixed;Dp;H;PartsOutRhop;PartsOutVel"
)


def _run_csv_text(scene: Scene) -> str:
    c = scene.constants
    steps = step_counts(scene)
    config = (
        f"{c.case_name} - {c.dim}D - DBC - Synthetic - {c.kernel_name.capitalize()}"
        f" - Visco_Artificial({c.visco:g}b{c.visco_bound_factor:g})"
    )
    values = [
        c.case_name,
        f"synth-dsph-post v{__version__}",
        FIXED_DATE,
        str(c.casenp),
        "0.000000",
        "0.000000",
        "0.000000",
        "0",
        "0",
        str(int(steps[-1])),
        "0",
        f"{scene.times[-1]:.6f}",
        str(len(scene.frames)),
        "0",
        str(c.casenp),
        "0",
        "synthetic",
        "synthetic",
        config,
        str(c.casenbound),
        str(c.casenfixed),
        f"{c.dp:.6f}",
        f"{c.h:.6f}",
        "0",
        "0",
    ]
    return _RUN_CSV_HEADER + "\n" + ";".join(values) + "\n"


def _scene_json(scene: Scene, formats: Sequence[str]) -> str:
    info = {
        "scene": scene.name,
        "case": scene.case_name,
        "description": scene.description,
        "params": scene.params,
        "formats": list(formats),
        "parts": len(scene.frames),
        "times": [float(t) for t in scene.times],
        "truth_keys": sorted(scene.truth[0]) if scene.truth else [],
        "partvtk_arrays": list(scene.partvtk_arrays),
        "writer": f"dsph-post {__version__}",
    }
    return json.dumps(info, indent=2, sort_keys=True) + "\n"


def _check_target(outdir: Path, overwrite: bool) -> None:
    if outdir.exists() and not outdir.is_dir():
        raise SettingsError(f"{outdir}: exists and is not a directory")
    if outdir.is_dir() and any(outdir.iterdir()) and not overwrite:
        raise SettingsError(
            f"{outdir}: directory exists and is not empty "
            "(--overwrite, or overwrite=True, replaces it)"
        )


def _write_all(scene: Scene, root: Path, formats: Sequence[str]) -> None:
    from ..io.bi4 import write_head_bi4, write_part_bi4
    from ..io.casexml import write_case_xml
    from ..io.partcsv import write_partcsv
    from ..io.partvtk import write_partvtk

    c = scene.constants
    write_case_xml(root / f"{c.case_name}.xml", c)
    (root / "Run.out").write_text(run_out_text(scene), encoding="ascii")
    (root / "Run.csv").write_text(_run_csv_text(scene), encoding="ascii")
    steps = step_counts(scene)
    if "bi4" in formats:
        (root / "data").mkdir()
        write_head_bi4(root / "data" / "Part_Head.ibi4", c)
    if "vtk" in formats or "csv" in formats:
        (root / "particles").mkdir()
    truth_dir = root / "truth"
    truth_dir.mkdir()
    arrays = list(scene.partvtk_arrays)
    for k, frame in enumerate(scene.frames):
        if "bi4" in formats:
            cells = _subset(frame, _cell_order(frame, 2.0 * c.h))
            write_part_bi4(
                root / "data" / f"Part_{k:04d}.bi4", cells, c, k, frame.time, step=int(steps[k])
            )
        fluid = _subset(frame, np.nonzero(frame.ptype == FLUID)[0])
        if "vtk" in formats:
            write_partvtk(root / "particles" / f"PartFluid_{k:04d}.vtk", fluid, arrays=arrays)
        if "csv" in formats:
            write_partcsv(root / "particles" / f"PartFluid_{k:04d}.csv", fluid, arrays=arrays)
        write_npz(truth_dir / f"Part_{k:04d}.npz", scene.truth[k])
    (truth_dir / "scene.json").write_text(_scene_json(scene, formats), encoding="utf-8")


def write_run(
    scene: Scene,
    outdir: str | Path,
    formats: Sequence[str] = ("vtk", "bi4"),
    overwrite: bool = False,
) -> Path:
    """Write ``scene`` as a DualSPHysics-style run directory.

    Parameters
    ----------
    scene : Scene
        What to write (from :data:`~dsph_post.synth.scenes.SCENES`).
    outdir : str or Path
        The run directory to create (``<Case>_out`` by DualSPHysics's convention).
    formats : sequence of str
        Part formats among ``vtk`` (``particles/PartFluid_XXXX.vtk``), ``bi4``
        (``data/Part_XXXX.bi4`` and ``Part_Head.ibi4``) and ``csv``
        (``particles/PartFluid_XXXX.csv``). The case XML, Run.out, Run.csv and the truth
        are always written.
    overwrite : bool
        Replace an existing non-empty ``outdir``; without it such a directory is refused.

    Returns
    -------
    Path
        ``outdir``.

    Raises
    ------
    SettingsError
        An unknown format, no format, or an existing non-empty ``outdir`` without
        ``overwrite`` (or ``outdir`` is a file).
    """
    outdir = Path(outdir)
    formats = tuple(dict.fromkeys(f.lower() for f in formats))
    unknown = [f for f in formats if f not in FORMATS]
    if unknown:
        raise SettingsError(f"unknown format(s) {unknown}; choose from {list(FORMATS)}")
    if not formats:
        raise SettingsError(f"no part format chosen; choose from {list(FORMATS)}")
    _check_target(outdir, overwrite)
    outdir.parent.mkdir(parents=True, exist_ok=True)
    tag = uuid.uuid4().hex[:12]
    tmp = outdir.parent / f".{outdir.name}.synth-{tag}"
    old = outdir.parent / f".{outdir.name}.old-{tag}"
    tmp.mkdir()
    try:
        _write_all(scene, tmp, formats)
        if outdir.exists():
            outdir.rename(old)
        tmp.rename(outdir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        if old.exists() and not outdir.exists():
            old.rename(outdir)
        raise
    shutil.rmtree(old, ignore_errors=True)
    return outdir
