"""The command line: ``dsph-post``. The only place that prints and sets exit codes.

Exit codes: 0 success; 1 some parts failed (the rest were written); 2 bad input or
settings (one-line message naming the file and the problem, no traceback); 130 / 143 the
batch was interrupted by SIGINT (Ctrl-C) / SIGTERM (the finished parts are saved and the
same command resumes). docs/outputs.md documents them with the output folder.
"""

from __future__ import annotations

import functools
import logging
import math
import sys
from pathlib import Path

import click
import numpy as np

from . import __version__
from .errors import DsphPostError
from .frame import TYPE_NAMES

EXIT_PARTS_FAILED = 1
EXIT_BAD_INPUT = 2
EXIT_SIGINT = 130
EXIT_SIGTERM = 143

SOURCE_OPTION = click.option(
    "--source", default=None, help="Series to read: bi4, partvtk, partcsv or a file prefix."
)
CASE_OPTION = click.option(
    "--case",
    "case",
    default=None,
    type=click.Path(path_type=Path),
    help="Case XML or Part_Head.ibi4 with the constants (default: found beside).",
)


def _one_line(text: str) -> str:
    """Escape control characters (corrupted bytes may hold any) so a message is one line."""
    return "".join(ch if ch.isprintable() else repr(ch)[1:-1] for ch in text)


def _errors_to_messages(func):
    """Turn library exceptions into a one-line message and exit code 2."""

    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        try:
            return func(*args, **kwargs)
        except DsphPostError as exc:
            click.echo(f"dsph-post: error: {_one_line(str(exc))}", err=True)
            sys.exit(EXIT_BAD_INPUT)
        except (OSError, MemoryError) as exc:
            where = getattr(exc, "filename", None)
            msg = f"{where}: {exc.strerror or exc}" if where else str(exc)
            click.echo(f"dsph-post: error: {_one_line(msg)}", err=True)
            sys.exit(EXIT_BAD_INPUT)

    return wrapper


class _EchoHandler(logging.Handler):
    """Log records to the current stderr (the one click and its test runner see)."""

    def emit(self, record: logging.LogRecord) -> None:
        click.echo(_one_line(self.format(record)), err=True)


@click.group()
@click.version_option(__version__, prog_name="dsph-post")
@click.option(
    "-v",
    "--verbose",
    count=True,
    help="-v: each part's seconds per stage; -vv: also every file read.",
)
def main(verbose: int) -> None:
    """Post-process DualSPHysics outputs: discontinuities, coherent vorticity, movement."""
    level = logging.WARNING - 10 * min(verbose, 2)
    logger = logging.getLogger("dsph_post")
    logger.setLevel(level)
    for handler in [h for h in logger.handlers if isinstance(h, _EchoHandler)]:
        logger.removeHandler(handler)
    handler = _EchoHandler()
    handler.setFormatter(logging.Formatter("dsph-post: %(levelname)s: %(message)s"))
    logger.addHandler(handler)
    logger.propagate = False


def _fmt_time(t: float) -> str:
    return "?" if not math.isfinite(t) else f"{t:.6g} s"


@main.command()
@click.argument("path", type=click.Path(path_type=Path))
@SOURCE_OPTION
@CASE_OPTION
@_errors_to_messages
def info(path: Path, source: str | None, case: Path | None) -> None:
    """Describe a run directory, a folder of part files, or one part file."""
    from .io.discover import FLUID_ONLY_WARNING, discover, fluid_only

    run = discover(path, source=source or None, case=case)
    first = run.load(run.parts[0])  # fails before anything is printed
    c = run.constants
    lines: list[str] = []
    out = lines.append
    out(f"case        {run.case_name}")
    out(f"location    {run.root}")
    if c is not None:
        plane = f" (x-z plane, y = {c.data2d_posy:g})" if c.data2d else ""
        out(f"dimension   {c.dim}D{plane}")
        out(f"constants   from {c.source or run.constants_source}")
        out(
            f"            h={c.h:g} m  dp={c.dp:g} m  B={c.b:g} Pa  gamma={c.gamma:g}  "
            f"rho0={c.rho0:g} kg/m^3  cs0={c.cs0:.6g} m/s"
        )
        out(
            f"            massfluid={c.massfluid:g} kg  massbound={c.massbound:g} kg  "
            f"gravity=({', '.join(f'{g:g}' for g in c.gravity)}) m/s^2"
        )
        out(
            f"            kernel={c.kernel_name}  Visco={c.visco:g}  "
            f"ViscoBoundFactor={c.visco_bound_factor:g}"
        )
        out(
            f"            case particles: {c.casenfixed} fixed, {c.casenmoving} moving, "
            f"{c.casenfloat} floating, {c.casenfluid} fluid"
        )
    else:
        out("constants   none found (case XML or Part_Head.ibi4)")
    nums = [p.number for p in run.parts]
    in_parts = {f for p in run.parts for f in p.secondary}
    secondary = [
        s.label for s in run.series if s is not run.primary and in_parts & set(s.files.values())
    ]
    times = [p.time for p in run.parts]
    out(f"series      {', '.join(s.label + f' ({len(s.files)})' for s in run.series)}")
    out(
        f"reading     {run.primary.label}"
        + (
            "; arrays only in " + ", ".join(secondary) + " are merged by Idp"
            if secondary and run.merge_extra
            else ""
        )
    )
    out(
        f"parts       {len(nums)}: {nums[0]:04d} .. {nums[-1]:04d}, "
        f"t = {_fmt_time(times[0])} .. {_fmt_time(times[-1])}"
        f" (times from {run.time_sources()})"
    )
    only = run.secondary_only_note()
    if only:
        out(f"note        {only}")
    for s in run.not_parts:
        out(f"not parts   {s.label} ({len(s.files)}): {s.note}")
    counts = first.counts_by_type()
    out(
        f"part {first.part:04d}   {first.n} particles: "
        + ", ".join(f"{counts[name]} {name}" for name in TYPE_NAMES.values())
    )
    fields = sorted(set(first.arrays()) | {"Pos"})
    out(f"fields      {' '.join(fields)}")
    out(f"            pressure from {first.press_source}, mass from {first.mass_source}")
    warnings = list(run.warnings)
    if fluid_only(first):
        warnings.append(FLUID_ONLY_WARNING)
    if not np.any(first.fluid) and not any("no fluid" in w for w in warnings):
        warnings.append(f"part {first.part:04d} has no fluid particles: nothing to analyse")
    warnings.extend(first.notes)
    for w in warnings:
        out(f"warning     {w}")
    click.echo("\n".join(lines))


class _RunCommand(click.Command):
    """``run``: its help ends with the registered stages and their arrays (built lazily)."""

    def format_epilog(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        from .stages import registry

        rows = []
        for stage in registry().values():
            needs = f" (needs {', '.join(stage.needs)})" if stage.needs else ""
            arrays = ", ".join(stage.arrays) if stage.arrays else "no arrays"
            rows.append((stage.name, f"{stage.doc}{needs}. Arrays: {arrays}."))
        with formatter.section("Stages (for --stages; an array name runs its stage)"):
            formatter.write_dl(rows)
        formatter.write_paragraph()
        formatter.write_text(
            "Outputs, summary.csv columns, exit codes and the output-folder rules: docs/outputs.md."
        )


@main.command(cls=_RunCommand)
@click.argument("path", type=click.Path(path_type=Path))
@click.option(
    "-o",
    "--out",
    "out_dir",
    required=True,
    type=click.Path(path_type=Path),
    help="Output folder (vtp/, <case>.pvd, summary.csv, parts/, manifest.json).",
)
@click.option("--parts", default=None, help="Parts to process: 3, 2-7, 5-, 0,4,9 (default all).")
@click.option(
    "--stages",
    "stages",
    default=None,
    help="Comma-separated stages or output arrays; only what they need runs (listed below).",
)
@click.option(
    "--settings",
    "settings_file",
    default=None,
    type=click.Path(path_type=Path),
    help="TOML settings file (see README).",
)
@SOURCE_OPTION
@CASE_OPTION
@click.option(
    "--force",
    is_flag=True,
    help="Recompute the selected parts; replace the results of a folder made with other settings.",
)
@click.option(
    "-j", "--jobs", type=click.IntRange(min=1), default=None, help="Parts processed at once."
)
@_errors_to_messages
def run(
    path: Path,
    out_dir: Path,
    parts: str | None,
    stages: str | None,
    settings_file: Path | None,
    source: str | None,
    case: Path | None,
    force: bool,
    jobs: int | None,
) -> None:
    """Run the pipeline over every part of PATH and write results for ParaView."""
    import signal

    from tqdm import tqdm

    from .pipeline import BatchInterrupted, Terminated, run_pipeline
    from .settings import load_settings

    settings = load_settings(settings_file)
    if source:
        settings.input.source = source
    if case:
        settings.input.case = str(case.resolve())
    if jobs:
        settings.run.jobs = jobs
    requests = [s.strip() for s in stages.split(",") if s.strip()] if stages else None
    bar = tqdm(
        total=None, unit="part", file=sys.stderr, disable=not sys.stderr.isatty(), desc="dsph-post"
    )

    def on_start(total: int) -> None:
        bar.total = total
        bar.refresh()

    def on_part(outcome) -> None:
        bar.update(1)
        if outcome.status == "failed":
            tqdm.write(
                f"dsph-post: part {outcome.part:04d} failed: {_one_line(outcome.message)}",
                file=sys.stderr,
            )

    def on_term(signum, frame) -> None:
        raise Terminated()

    # Ctrl-C / kill -INT raise KeyboardInterrupt even where the shell started us with SIGINT
    # ignored (a background job); SIGTERM stops the batch the same way.
    previous = {
        signal.SIGINT: signal.signal(signal.SIGINT, signal.default_int_handler),
        signal.SIGTERM: signal.signal(signal.SIGTERM, on_term),
    }
    try:
        result = run_pipeline(
            path,
            out_dir,
            settings,
            parts=parts,
            requests=requests,
            force=force,
            on_part=on_part,
            on_start=on_start,
        )
    except BatchInterrupted as stop:
        bar.close()
        for w in stop.result.warnings:
            click.echo(f"dsph-post: warning: {w}", err=True)
        click.echo(f"dsph-post: {stop} -> {stop.result.out_dir}", err=True)
        sys.exit(EXIT_SIGINT if stop.signal_name == "SIGINT" else EXIT_SIGTERM)
    except (KeyboardInterrupt, Terminated) as stop:  # before the first part: nothing written
        bar.close()
        name = "SIGINT" if isinstance(stop, KeyboardInterrupt) else "SIGTERM"
        click.echo(f"dsph-post: interrupted ({name}) before any part was processed", err=True)
        sys.exit(EXIT_SIGINT if name == "SIGINT" else EXIT_SIGTERM)
    finally:
        bar.close()
        for signum, handler in previous.items():
            signal.signal(signum, handler)
    counts = result.counts()
    rows = [o.row for o in result.outcomes if o.row]
    flagged = [r["pct_disc"] for r in rows if math.isfinite(r.get("pct_disc", math.nan))]
    extra = ""
    if flagged:
        extra = f"; {np.median(flagged):.1f}% of fluid particles flagged (median over parts)"
    for w in result.warnings:
        click.echo(f"dsph-post: warning: {w}", err=True)
    only = result.run.secondary_only_note()
    click.echo(
        f"dsph-post: {counts['done']} part(s) processed, {counts['skipped']} unchanged, "
        f"{counts['failed']} failed, stages {'+'.join(s.name for s in result.stages)}, "
        f"{result.seconds:.2f} s{extra} -> {result.out_dir}" + (f"; {only}" if only else "")
    )
    if result.failed:
        # Nothing usable written: that is bad input, not a partial success.
        sys.exit(EXIT_BAD_INPUT if counts["done"] + counts["skipped"] == 0 else EXIT_PARTS_FAILED)


@main.group()
def plot() -> None:
    """Figures from a run's outputs."""


@plot.command("sequence")
@click.argument("out_dir", type=click.Path(path_type=Path))
@click.option("--part", required=True, type=int, help="Part number.")
@click.option("--idp", required=True, type=int, help="Idp of a fluid particle.")
@click.option("--png", default=None, type=click.Path(path_type=Path), help="Output PNG path.")
@_errors_to_messages
def plot_sequence_cmd(out_dir: Path, part: int, idp: int, png: Path | None) -> None:
    """A particle's sequence with its breaks and its DWT coefficients (paper figs 2, 3)."""
    from .plots import plot_sequence

    click.echo(plot_sequence(out_dir, part, idp, png))


@plot.command("coherent")
@click.argument("out_dir", type=click.Path(path_type=Path))
@click.option("--part", required=True, type=int, help="Part number.")
@click.option("--png", default=None, type=click.Path(path_type=Path), help="Output PNG path.")
@_errors_to_messages
def plot_coherent_cmd(out_dir: Path, part: int, png: Path | None) -> None:
    """A part's vorticity, significant coefficients and coherent particles (paper figs 4, 5)."""
    from .plots import plot_coherent

    click.echo(plot_coherent(out_dir, part, png))


@main.command()
@click.argument("out_dir", type=click.Path(path_type=Path))
@click.option(
    "--array",
    default="disc_count",
    show_default=True,
    help="Point array to colour by (NAME or NAME:x|y|z|magnitude for vectors).",
)
@click.option("--colormap", default=None, help="ParaView colour map preset (default by array).")
@click.option(
    "--threshold",
    type=click.Choice(["flagged", "coherent"]),
    default=None,
    help="Show only flagged (disc_count >= 1) or coherent particles.",
)
@click.option(
    "--png",
    "png_dir",
    default=None,
    type=click.Path(path_type=Path),
    help="Also render every part to PNGs in this folder (runs pvbatch).",
)
@_errors_to_messages
def paraview(
    out_dir: Path, array: str, colormap: str | None, threshold: str | None, png_dir: Path | None
) -> None:
    """Write a ParaView script that opens OUT's series (paraview --script=... or pvbatch)."""
    from .paraview import run_view_script, write_view_script

    script = write_view_script(out_dir, array=array, colormap=colormap, threshold=threshold)
    click.echo(f"dsph-post: wrote {script}  (open it with: paraview --script={script})")
    if png_dir is not None:
        pngs = run_view_script(script, png_dir=png_dir)
        click.echo(f"dsph-post: rendered {len(pngs)} PNG(s) to {png_dir}")


def _scene_names() -> list[str]:
    from .synth.scenes import SCENES

    return sorted(SCENES)


@main.command()
@click.argument("name", type=click.Choice(_scene_names()))
@click.option(
    "-o",
    "--out",
    "out_dir",
    required=True,
    type=click.Path(path_type=Path),
    help="Run directory to create.",
)
@click.option("--dp", type=float, default=None, help="Particle spacing [m] (scene default).")
@click.option("--parts", type=int, default=None, help="Number of parts (scene default).")
@click.option("--seed", type=int, default=None, help="Random seed (scene default).")
@click.option(
    "--formats",
    default="vtk,bi4",
    show_default=True,
    help="Comma-separated part formats: vtk, bi4, csv.",
)
@click.option("--overwrite", is_flag=True, help="Replace an existing run directory.")
@_errors_to_messages
def synth(
    name: str,
    out_dir: Path,
    dp: float | None,
    parts: int | None,
    seed: int | None,
    formats: str,
    overwrite: bool,
) -> None:
    """Write a synthetic DualSPHysics run directory with known answers (docs/scenes.md)."""
    from .errors import SettingsError
    from .synth.rundir import write_run
    from .synth.scenes import SCENES

    given = {k: v for k, v in (("dp", dp), ("parts", parts), ("seed", seed)) if v is not None}
    wanted = tuple(f.strip() for f in formats.split(",") if f.strip())
    try:
        scene = SCENES[name](**given)
    except ValueError as exc:
        raise SettingsError(f"synth {name}: {exc}") from exc
    root = write_run(scene, out_dir, formats=wanted, overwrite=overwrite)
    n = scene.frames[0].n
    click.echo(f"dsph-post: wrote {name} ({len(scene.frames)} parts, {n} particles) to {root}")
