"""The batch over a run directory: read each part, run the requested stages, write outputs.

Outputs (METHOD.md section 7), all written atomically (temporary file, then rename):

- ``OUT/vtp/<case>_NNNN.vtp``: every input array and every stage array, ``TimeValue``;
- ``OUT/<case>.pvd``: the ParaView time series with the physical times;
- ``OUT/summary.csv``: one row per part;
- ``OUT/parts/<case>_NNNN_<table>.csv``: per-part tables (the flagged particles, ...);
- ``OUT/parts/<case>_NNNN_track.npz`` and ``OUT/tracks.csv``: particles followed across
  the folder's parts by Idp (dsph_post/tracks.py, rebuilt after every batch);
- ``OUT/manifest.json``: tool version, settings, input fingerprints and each part's
  record, written when the batch starts and when it ends; each part's record is written
  once, when the part is done (:mod:`.records`), so an interrupted batch, even one killed
  outright, resumes where it stopped and an unchanged part is skipped on a re-run.

A part that cannot be read is reported (``status = failed`` with the message) and the
batch goes on; the caller decides the exit code. Inputs are only ever opened for reading.
Readers of the folder (``plot``, ``paraview``, ``dsph_post.open_output``) open it through
:mod:`dsph_post.outputs`, the one model of its files.

The modules, by what changes together: :mod:`.part` (one part: fingerprints, stages,
files), :mod:`.records` (a part's record, the manifest), :mod:`.folder` (the output
folder's ownership, series and summary), :mod:`.executors` (serial, process pool, dask),
:mod:`.run` (the :class:`~.run.Batch` and :func:`run_pipeline`).
"""

from __future__ import annotations

from .executors import DISTRIBUTED_MISSING
from .folder import summary_columns
from .part import process_part, summary_row
from .records import PartRecord
from .run import BatchInterrupted, PartOutcome, RunResult, Terminated, run_pipeline

__all__ = [
    "DISTRIBUTED_MISSING",
    "BatchInterrupted",
    "PartOutcome",
    "PartRecord",
    "RunResult",
    "Terminated",
    "process_part",
    "run_pipeline",
    "summary_columns",
    "summary_row",
]
