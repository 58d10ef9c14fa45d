"""``dsph-post export OUT``: a run's outputs as one XDMF + HDF5 time series, or as ``.vtu``.

The batch writes ``.vtp`` files (its own writer, ``dsph_post.io.vtp``); some tools want other
formats: VisIt and many HPC tools read XDMF, and ``.vtu`` (unstructured grid) is what codes
that do not know polydata take. Both are written with meshio, the one library that writes
both (and the formats a user may ask next) from numpy arrays; h5py holds XDMF's HDF5 heavy
data. They are imported here only, when ``export`` runs.

* ``--format xdmf``: ``DEST/<case>.xdmf`` and ``DEST/<case>.h5``: one temporal collection,
  one grid per part at the part's physical time, each grid with its own geometry (the
  particles move, so one shared mesh, what meshio's ``TimeSeriesWriter`` writes, would be
  wrong) and one vertex cell per particle; every point array of the part's ``.vtp``.
* ``--format vtu``: ``DEST/vtu/<case>_NNNN.vtu`` per part and ``DEST/<case>.pvd``, the series.

``DEST`` defaults to ``OUT/export``. Boolean arrays become int8 (XDMF has no boolean type).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .errors import InputError
from .outputs import open_output

FORMATS = ("xdmf", "vtu")


def _part_mesh(folder, rec) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """A part's points (float64, n x 3) and point arrays, as exported."""
    arrays = folder.arrays(rec)
    points = np.ascontiguousarray(arrays.pop("Pos"), dtype=np.float64)
    out = {}
    for name, values in arrays.items():
        values = np.ascontiguousarray(values)
        if values.dtype == np.bool_:
            values = values.astype(np.int8)
        out[name] = values
    return points, out


def _vertices(n: int) -> list[tuple[str, np.ndarray]]:
    return [("vertex", np.arange(n, dtype=np.int64).reshape(-1, 1))]


def export(out_dir: str | Path, fmt: str = "xdmf", dest: str | Path | None = None) -> list[Path]:
    """Export the finished parts of ``out_dir`` to ``fmt``; return the files written.

    Parameters
    ----------
    out_dir : str or Path
        A ``dsph-post run`` output folder.
    fmt : {"xdmf", "vtu"}
        XDMF + HDF5 time series, or one ``.vtu`` per part with a ``.pvd``.
    dest : str or Path, optional
        Where to write (default ``out_dir/export``).

    Returns
    -------
    list of Path
        The XDMF and HDF5 files, or the ``.pvd`` then the ``.vtu`` files.
    """
    if fmt not in FORMATS:
        raise InputError(Path(out_dir), f"unknown export format {fmt!r} (one of {FORMATS})")
    folder = open_output(out_dir).check_series()
    dest = Path(dest) if dest is not None else folder.out_dir / "export"
    dest.mkdir(parents=True, exist_ok=True)
    if fmt == "xdmf":
        return _export_xdmf(folder, dest)
    return _export_vtu(folder, dest)


def _xdmf_writer(xdmf: Path):
    """The XDMF time-series writer of meshio, its HDF5 file beside the XDMF, both atomic.

    meshio 5.3 opens the HDF5 file in the current directory (``filename.stem + ".h5"``),
    not beside the XDMF; this writer opens it beside, under a temporary name that is
    renamed, with the XDMF, when the series is complete (the XDMF names the final one).
    """
    from meshio.xdmf import TimeSeriesWriter

    class Writer(TimeSeriesWriter):
        def __enter__(self):
            import h5py

            self.h5_filename = str(self.final.with_suffix(".h5"))
            self.h5_tmp = self.final.with_name(f".{self.final.stem}.h5.tmp")
            self.h5_file = h5py.File(self.h5_tmp, "w")
            return self

        def __exit__(self, kind, *rest):
            super().__exit__(kind, *rest)
            if kind is None:
                self.h5_tmp.replace(self.h5_filename)
                self.filename.replace(self.final)
            else:
                self.h5_tmp.unlink(missing_ok=True)
                self.filename.unlink(missing_ok=True)

    writer = Writer(xdmf.with_name(f".{xdmf.name}.tmp"))
    writer.final = xdmf
    return writer


def _export_xdmf(folder, dest: Path) -> list[Path]:
    xdmf = dest / f"{folder.case}.xdmf"
    with _xdmf_writer(xdmf) as writer:
        for i, rec in enumerate(folder.parts):
            points, arrays = _part_mesh(folder, rec)
            cells = _vertices(points.shape[0])
            if i == 0:
                # meshio's reader (TimeSeriesReader.read_points_cells) reads this grid
                writer.write_points_cells(points, cells)
            writer.write_data(float(rec["time"]), point_data=arrays)
            # each step its own geometry and topology instead of meshio's include of the
            # first grid's: the particles move (and their number may change)
            grid = list(writer.collection)[-1]
            for child in list(grid):
                if child.tag.endswith("include"):
                    grid.remove(child)
            grid.set("Name", f"part_{int(rec['part']):04d}")
            grid.set("GridType", "Uniform")
            writer.points(grid, points)
            writer.cells(cells, grid)
            # Geometry and Topology before Time and the attributes, as XDMF readers expect
            for tag in ("Attribute", "Time"):
                for child in [c for c in grid if c.tag == tag]:
                    grid.remove(child)
                    grid.append(child)
            time = next(c for c in grid if c.tag == "Time")
            grid.remove(time)
            grid.insert(2, time)
    return [xdmf, xdmf.with_suffix(".h5")]


def _export_vtu(folder, dest: Path) -> list[Path]:
    import meshio

    from .io.vtp import write_pvd

    (dest / "vtu").mkdir(exist_ok=True)
    written, series = [], []
    for rec in folder.parts:
        points, arrays = _part_mesh(folder, rec)
        name = f"vtu/{folder.case}_{int(rec['part']):04d}.vtu"
        mesh = meshio.Mesh(points, _vertices(points.shape[0]), point_data=arrays)
        meshio.write(dest / name, mesh, file_format="vtu")
        written.append(dest / name)
        series.append((float(rec["time"]), name))
    pvd = dest / f"{folder.case}.pvd"
    write_pvd(pvd, series)
    return [pvd, *written]
