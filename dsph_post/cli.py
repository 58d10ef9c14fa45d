"""The command line: ``dsph-post``. The only place that prints and sets exit codes.

Exit codes: 0 success; 1 some parts failed (the rest were written); 2 bad input or
settings (one-line message naming the file and the problem, no traceback); 130 / 143 the
batch was interrupted by SIGINT (Ctrl-C) / SIGTERM (the finished parts are saved and the
same command resumes). docs/outputs.md documents them with the output folder.
"""

from __future__ import annotations

import functools
import logging
import sys
from pathlib import Path

import click

from . import __version__
from .errors import DsphPostError

# numpy, the readers, the stages and the plotting modules are imported inside the commands
# that use them, so `dsph-post --help` starts fast (tests/test_import_time.py).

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
        except MemoryError:
            click.echo(
                "dsph-post: error: out of memory: lower [neighbours] memory_limit_gib (a part "
                "is then processed in blocks) or --jobs (docs/performance.md, 'Memory budget')",
                err=True,
            )
            sys.exit(EXIT_BAD_INPUT)
        except OSError as exc:
            where = getattr(exc, "filename", None)
            msg = f"{where}: {exc.strerror or exc}" if where else str(exc)
            click.echo(f"dsph-post: error: {_one_line(msg)}", err=True)
            sys.exit(EXIT_BAD_INPUT)

    return wrapper


class _EchoHandler(logging.Handler):
    """Log records to the current stderr (the one click and its test runner see)."""

    def emit(self, record: logging.LogRecord) -> None:
        click.echo(_one_line(self.format(record)), err=True)


class _Signal(BaseException):
    """SIGINT or SIGTERM outside a command's own handling.

    click's ``Aborted!`` never sees it: it is no ``KeyboardInterrupt``.
    """

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


def _on_signal(signum, frame) -> None:
    raise _Signal(signum)


class _Main(click.Group):
    """The command group: SIGINT / SIGTERM give one line and 130 / 143 from its start on.

    ``run`` installs its own handlers while its batch runs (the finished parts are saved);
    every other moment (parsing the options, reading the settings, ``plot``, ``info``)
    has these. Before ``main`` is called (Python starting, ``import dsph_post.cli``: a
    fraction of a second) Python's own defaults apply.
    """

    def main(self, *args, **kwargs):
        import signal
        import threading

        previous = {}
        if threading.current_thread() is threading.main_thread():
            for signum in (signal.SIGINT, signal.SIGTERM):
                previous[signum] = signal.signal(signum, _on_signal)
        try:
            return super().main(*args, **kwargs)
        except _Signal as stop:
            name = signal.Signals(stop.signum).name
            click.echo(f"dsph-post: interrupted ({name})", err=True)
            sys.exit(EXIT_SIGINT if stop.signum == signal.SIGINT else EXIT_SIGTERM)
        finally:
            for signum, handler in previous.items():
                signal.signal(signum, handler)


@click.group(cls=_Main)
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


@main.command()
@click.argument("path", type=click.Path(path_type=Path))
@SOURCE_OPTION
@CASE_OPTION
@_errors_to_messages
def info(path: Path, source: str | None, case: Path | None) -> None:
    """Describe a run directory, a folder of part files, or one part file."""
    from .api import open_run

    click.echo(open_run(path, case=case, source=source or None).info())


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
    type=click.Path(),  # a str: Path("") would be the current directory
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
@click.option(
    "--scheduler",
    default=None,
    metavar="ADDRESS",
    help="Run the parts on a dask cluster: 'local' (--jobs workers on this machine) or a "
    "scheduler's address such as tcp://host:8786 (pip install 'dsph-post[distributed]'; "
    "docs/performance.md). Starting a cluster takes seconds: on a few small parts 'local' "
    "is slower than serial.",
)
@_errors_to_messages
def run(
    path: Path,
    out_dir: str | Path,
    parts: str | None,
    stages: str | None,
    settings_file: Path | None,
    source: str | None,
    case: Path | None,
    force: bool,
    jobs: int | None,
    scheduler: str | None,
) -> None:
    """Run the pipeline over every part of PATH and write results for ParaView."""
    import signal

    from .errors import SettingsError

    if not str(out_dir).strip():
        raise SettingsError("-o/--out is empty: name the output folder (-o . for this one)")
    out_dir = Path(out_dir)

    from tqdm import tqdm

    from .batch import BatchInterrupted, Terminated, run_pipeline
    from .batch.run import PENDING, signal_name
    from .settings import load_settings

    settings = load_settings(settings_file)
    if source:
        settings.input.source = source
    if case:
        settings.input.case = str(case.resolve())
    if jobs:
        settings.run.jobs = jobs
    if scheduler is not None:
        settings.run.scheduler = scheduler
    requests = [s.strip() for s in stages.split(",") if s.strip()] if stages else None
    from .sph._compiled import announce_compiles

    announce_compiles(lambda line: tqdm.write(f"dsph-post: {line}", file=sys.stderr))
    bar = tqdm(
        total=None, unit="part", file=sys.stderr, disable=not sys.stderr.isatty(), desc="dsph-post"
    )

    started: list[int] = []

    def on_start(total: int) -> None:
        started.append(total)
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
        PENDING.append("SIGTERM")
        raise Terminated()

    def on_int(signum, frame) -> None:
        PENDING.append("SIGINT")
        raise KeyboardInterrupt()

    def unraisable(info) -> None:
        # a signal's exception raised inside a finaliser is dropped by Python with a
        # traceback; PENDING holds it, and the batch stops at the next part
        if not isinstance(info.exc_value, KeyboardInterrupt | Terminated):
            default_unraisable(info)

    # Ctrl-C / kill -INT raise KeyboardInterrupt even where the shell started us with SIGINT
    # ignored (a background job); SIGTERM stops the batch the same way.
    PENDING.clear()
    default_unraisable, sys.unraisablehook = sys.unraisablehook, unraisable
    previous = {
        signal.SIGINT: signal.signal(signal.SIGINT, on_int),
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
    except (KeyboardInterrupt, Terminated, SystemError) as stop:
        # outside the batch's parts (discovery, the lock, the claim): nothing of this batch
        # written; or after it (its folder finished, the lock being released); numba wraps
        # a signal raised in compiled code in SystemError
        name = signal_name(stop)
        if name is None:
            raise
        bar.close()
        if started:  # as the batch ended (it wrote the folder of what it finished)
            click.echo(
                f"dsph-post: interrupted ({name}) as the batch ended: the parts it finished "
                f"are saved; the same command resumes -> {out_dir}",
                err=True,
            )
        else:
            click.echo(f"dsph-post: interrupted ({name}) before any part was processed", err=True)
        sys.exit(EXIT_SIGINT if name == "SIGINT" else EXIT_SIGTERM)
    finally:
        bar.close()
        for signum, handler in previous.items():
            signal.signal(signum, handler)
        sys.unraisablehook = default_unraisable
    if PENDING:  # a signal lost after the last part (in a finaliser): it still stops
        name = PENDING[0]
        for w in result.warnings:
            click.echo(f"dsph-post: warning: {w}", err=True)
        click.echo(
            f"dsph-post: interrupted ({name}) as the batch ended: its parts are saved "
            f"-> {result.out_dir}",
            err=True,
        )
        sys.exit(EXIT_SIGINT if name == "SIGINT" else EXIT_SIGTERM)
    counts = result.counts()
    rows = [o.row for o in result.outcomes if o.row]
    extra = _closing_medians(rows) + _closing_memory(result.peak_rss_mib)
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


def _closing_memory(peaks: dict[str, float]) -> str:
    """The peak RSS of the process(es) that computed the parts, for the closing line."""
    if not peaks:
        return ""
    if len(peaks) == 1:
        return f"; peak RSS {next(iter(peaks.values())):.0f} MiB"
    low, high = min(peaks.values()), max(peaks.values())
    return f"; peak RSS per worker {low:.0f}-{high:.0f} MiB ({len(peaks)} workers)"


def _closing_medians(rows: list[dict]) -> str:
    """What the closing line says of the stages that ran: their declarations (``Stage.closing``)."""
    from .stages import closing_phrases

    parts = closing_phrases(rows)
    return f"; {', '.join(parts)} (medians over parts)" if parts else ""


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
    """A particle's sequence, its break and what the run's detector tested.

    Method step: the residuals in rank order and the rank statistic against its critical
    value; method paper: the coif1 details and the FDR threshold (paper figs 2, 3).
    """
    from .plots import plot_sequence

    click.echo(plot_sequence(out_dir, part, idp, png))


_PLANE_OPTION = click.option(
    "--plane",
    type=click.Choice(["xz", "xy", "yz"]),
    default="xz",
    show_default=True,
    help="3D outputs: the plane drawn (a 2D run is always x-z).",
)
_SLICE_OPTION = click.option(
    "--slice",
    "slice_at",
    default=None,
    type=float,
    help="3D outputs: only the particles within dp of this position (m) along the plane's "
    "normal, instead of a projection of all.",
)


@plot.command("coherent")
@click.argument("out_dir", type=click.Path(path_type=Path))
@click.option("--part", required=True, type=int, help="Part number.")
@click.option("--png", default=None, type=click.Path(path_type=Path), help="Output PNG path.")
@click.option(
    "--component",
    type=click.Choice(["magnitude", "x", "y", "z"]),
    default="magnitude",
    show_default=True,
    help="3D outputs: the vorticity and coefficient component drawn.",
)
@_PLANE_OPTION
@_SLICE_OPTION
@_errors_to_messages
def plot_coherent_cmd(
    out_dir: Path,
    part: int,
    png: Path | None,
    component: str,
    plane: str,
    slice_at: float | None,
) -> None:
    """A part's vorticity, significant coefficients and coherent particles (paper figs 4, 5)."""
    from .plots import plot_coherent

    click.echo(plot_coherent(out_dir, part, png, component, plane, slice_at))


@plot.command("grid")
@click.argument("out_dir", type=click.Path(path_type=Path))
@click.option("--part", required=True, type=int, help="Part number.")
@click.option("--png", default=None, type=click.Path(path_type=Path), help="Output PNG path.")
@_errors_to_messages
def plot_grid_cmd(out_dir: Path, part: int, png: Path | None) -> None:
    """The grid transform's cells, empty cells and captured particles (paper figs 6, 7)."""
    from .plots import plot_grid

    click.echo(plot_grid(out_dir, part, png))


@plot.command("tracks")
@click.argument("out_dir", type=click.Path(path_type=Path))
@click.option("--png", default=None, type=click.Path(path_type=Path), help="Output PNG path.")
@_PLANE_OPTION
@_SLICE_OPTION
@_errors_to_messages
def plot_tracks_cmd(out_dir: Path, png: Path | None, plane: str, slice_at: float | None) -> None:
    """How long particles stay discontinuous across parts (OUT/tracks.csv)."""
    from .plots import plot_tracks

    click.echo(plot_tracks(out_dir, png, plane, slice_at))


@plot.command("movement")
@click.argument("out_dir", type=click.Path(path_type=Path))
@click.option("--parts", default=None, help="Parts to sum: 3, 2-7, 5-, 0,4,9 (default all).")
@click.option("--png", default=None, type=click.Path(path_type=Path), help="Output PNG path.")
@_errors_to_messages
def plot_movement_cmd(out_dir: Path, parts: str | None, png: Path | None) -> None:
    """Density of the movement change per region, and its tail (paper figs 8, 9)."""
    from .plots import plot_movement

    click.echo(plot_movement(out_dir, parts, png))


class _ThresholdChoice(click.Choice):
    """The stages' named selections (``Stage.thresholds``), looked up when parsed."""

    def __init__(self) -> None:
        super().__init__([])

    @property
    def choices(self):
        from .stages import thresholds

        return list(thresholds())

    @choices.setter
    def choices(self, value) -> None:
        pass


@main.command()
@click.argument("out_dir", type=click.Path(path_type=Path), required=False)
@click.option(
    "--array",
    default="disc_count",
    show_default=True,
    help="Point array to colour by (NAME or NAME:x|y|z|magnitude for vectors).",
)
@click.option("--colormap", default=None, help="ParaView colour map preset (default by array).")
@click.option(
    "--threshold",
    type=_ThresholdChoice(),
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
@click.option(
    "--plugin-path",
    is_flag=True,
    help="Print the path of the ParaView reader plugin (Tools > Manage Plugins, LoadPlugin) "
    "and exit: it opens a run's bi4 parts or an output folder directly (docs/paraview.md).",
)
@_errors_to_messages
def paraview(
    out_dir: Path | None,
    array: str,
    colormap: str | None,
    threshold: str | None,
    png_dir: Path | None,
    plugin_path: bool,
) -> None:
    """Write a ParaView script that opens OUT's series (paraview --script=... or pvbatch)."""
    if plugin_path:
        from .paraview import plugin_file

        click.echo(plugin_file())
        return
    if out_dir is None:
        raise click.UsageError("missing argument OUT_DIR (or give --plugin-path)")
    from .paraview import run_view_script, write_view_script

    script = write_view_script(out_dir, array=array, colormap=colormap, threshold=threshold)
    click.echo(f"dsph-post: wrote {script}  (open it with: paraview --script={script})")
    if png_dir is not None:
        pngs = run_view_script(script, png_dir=png_dir)
        click.echo(f"dsph-post: rendered {len(pngs)} PNG(s) to {png_dir}")


@main.command()
@click.argument("out_dir", type=click.Path(path_type=Path))
@click.option(
    "--format",
    "fmt",
    type=click.Choice(["xdmf", "vtu"]),
    default="xdmf",
    show_default=True,
    help="xdmf: one XDMF + HDF5 time series (ParaView, VisIt); vtu: a .vtu per part + .pvd.",
)
@click.option(
    "-o",
    "--output",
    "dest",
    default=None,
    type=click.Path(path_type=Path),
    help="Folder to write into (default OUT/export).",
)
@_errors_to_messages
def export(out_dir: Path, fmt: str, dest: Path | None) -> None:
    """Export OUT's parts (every point array, physical times) as XDMF or .vtu, with meshio."""
    from .export import export as export_run

    files = export_run(out_dir, fmt, dest)
    click.echo(f"dsph-post: wrote {files[0]} ({len(files)} file(s))")


class _SceneChoice(click.Choice):
    """The scene names, looked up when a ``synth`` command is parsed (not at import)."""

    def __init__(self) -> None:
        super().__init__([])

    @property
    def choices(self):
        from .synth.scenes import SCENES

        return sorted(SCENES)

    @choices.setter
    def choices(self, value) -> None:
        pass


@main.command()
@click.argument("name", type=_SceneChoice())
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
