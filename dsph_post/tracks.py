"""Particles followed across parts by Idp (issue 10 item 5; the paper's future work).

Each part's batch writes a small sidecar ``parts/<case>_NNNN_track.npz`` (one of its
outputs in the manifest) with, per particle of the part: ``idp``, ``disc``
(``disc_count >= 1``), ``coherent`` (``coherent == 1``, when the stage ran), ``selected``
(movement's ``region != -1``, when the stage ran) and ``delta`` (``movement_delta`` of the
selected particles, 0 elsewhere). After the batch, :func:`rebuild_tracks` rebuilds from the
sidecars of every part the folder holds:

- ``OUT/tracks.csv``: one row per Idp (columns in docs/outputs.md);
- the per-particle arrays ``disc_parts`` and ``movement_cumulative`` of every ``.vtp``: the
  counts and sums over the folder's parts up to and including that part, so the ParaView
  time series shows them growing. A ``.vtp`` is rewritten (atomically) only when these two
  arrays change; the digest of what it holds is kept in its manifest record. During the
  batch each part's ``.vtp`` gets them as soon as the parts before it are done
  (:mod:`dsph_post.batch.track_order`: at its first write, or by a small task on the
  workers), so this check after it normally rewrites nothing.

Everything is vectorised over particles: a parts-by-particles matrix indexed with
``np.searchsorted`` on the run's sorted Idps; the longest run of consecutive discontinuous
parts is a cumulative-sum scan down that matrix (:func:`longest_runs`, with the plain loop
:func:`longest_runs_reference` beside it).
"""

from __future__ import annotations

import hashlib
import os
import threading
import zipfile
from collections import OrderedDict
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from .errors import InputError
from .io.atomic import atomic_path, file_signature, write_csv_atomic
from .io.npz import write_npz

#: The run-level table.
TRACKS = "tracks.csv"
#: The manifest key of a part's sidecar among its outputs.
SIDECAR_KEY = "track"


def _fields():
    """The stages' track fields (:class:`~dsph_post.stages.TrackField`), registry order."""
    from .stages import track_fields

    return track_fields()


def track_arrays() -> tuple[str, ...]:
    """The per-particle arrays added to each .vtp (``disc_parts``, ``movement_cumulative``)."""
    return tuple(f.column for f in _fields() if f.vtp)


def table_columns() -> tuple[str, ...]:
    """Columns of tracks.csv, in order (docs/outputs.md).

    ``idp``, ``n_parts``, then the stages' track fields: the counts, their longest runs,
    the sums (each in registry order), then ``first_part``, ``last_part``.
    """
    fields = _fields()
    counts = [f.column for f in fields if f.kind == "count"]
    runs = [f.longest_run for f in fields if f.kind == "count" and f.longest_run]
    sums = [f.column for f in fields if f.kind == "sum"]
    return ("idp", "n_parts", *counts, *runs, *sums, "first_part", "last_part")


def sidecar_arrays(idp: np.ndarray, arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray] | None:
    """The sidecar of one part from its stage arrays; None without a required field.

    Parameters
    ----------
    idp : ndarray
        The part's Idp, in the order of its other arrays (the ``.vtp`` point order).
    arrays : dict
        The stage arrays of the part: each stage's track field whose arrays are there
        goes in (``disc`` from ``disc_count``, required; ``coherent``; ``selected`` and
        ``delta`` from ``region`` and ``movement_delta``).
    """
    out = {"idp": np.asarray(idp, dtype=np.int64)}
    for field in _fields():
        if all(name in arrays for name in field.needs):
            out[field.key] = field.of(arrays)
        elif field.required:
            return None
    return out


def write_sidecar(path: Path, sidecar: dict[str, np.ndarray]) -> None:
    """Write ``sidecar`` atomically as an ``.npz`` whose bytes depend only on the arrays.

    Stored, not deflated: a file of a few MB read once a run, whose deflating cost more
    than it saved (docs/performance.md, "Timings once in docstrings").
    """
    with atomic_path(path) as tmp:
        write_npz(tmp, sidecar, compress=False)
    cache = _batch_cache()
    if cache is not None:
        cache.put(path, sidecar)


def read_sidecar(path: Path) -> dict[str, np.ndarray]:
    """Read a sidecar; :class:`InputError` naming the file when it is not one.

    From the running batch's :class:`SidecarCache` when this process wrote the file and it
    is unchanged since (the arrays are then read-only).
    """
    cache = _batch_cache()
    if cache is not None:
        held = cache.get(path)
        if held is not None:
            return held
    try:
        with np.load(path, allow_pickle=False) as data:
            out = {k: data[k] for k in data.files}
    except (OSError, ValueError, zipfile.BadZipFile) as exc:
        raise InputError(path, f"not a readable track sidecar ({exc})") from exc
    if "idp" not in out or "disc" not in out:
        raise InputError(path, "track sidecar without 'idp' or 'disc'")
    return out


#: Bytes of sidecar arrays a batch keeps in memory (:class:`SidecarCache`).
SIDECAR_CACHE_BYTES = 256 * 2**20


class SidecarCache:
    """The sidecars a batch wrote in this process, by path, while their files are unchanged.

    A serial batch adds each part's sums from the sidecar it has just written
    (:meth:`~dsph_post.batch.track_order.TrackOrder.collected`) and reads every sidecar
    again for ``tracks.csv`` (:func:`rebuild_tracks`): a lookup instead of a read
    (docs/performance.md, "Issue 25"). A file is taken from here only while its device,
    inode, size and modification time are those it had when written (an atomic rewrite is
    a new inode), so a file changed by anyone else is read from the disk. At most
    ``budget`` bytes of arrays are kept, the oldest dropped first; thread-safe (the serial
    batch writes on a thread).
    """

    def __init__(self, budget: int = SIDECAR_CACHE_BYTES) -> None:
        self.budget = budget
        self.nbytes = 0
        self._held: OrderedDict[str, tuple[Any, dict[str, np.ndarray], int]] = OrderedDict()
        self._lock = threading.Lock()

    def put(self, path: Path, sidecar: dict[str, np.ndarray]) -> None:
        """Keep ``sidecar``, just written to ``path`` (copies, read-only)."""
        signature = file_signature(path)
        arrays = {}
        for name, values in sidecar.items():
            arrays[name] = np.array(values, copy=True, order="C")
            arrays[name].flags.writeable = False
        size = sum(a.nbytes for a in arrays.values())
        key = os.fspath(path)
        with self._lock:
            self._drop(key)
            if signature is None or size > self.budget:
                return
            self._held[key] = (signature, arrays, size)
            self.nbytes += size
            while self.nbytes > self.budget:
                self._drop(next(iter(self._held)))

    def get(self, path: Path) -> dict[str, np.ndarray] | None:
        """The arrays written to ``path``, or None (not kept, or the file changed since)."""
        key = os.fspath(path)
        with self._lock:
            held = self._held.get(key)
        if held is None:
            return None
        if file_signature(path) != held[0]:
            with self._lock:
                self._drop(key)
            return None
        return dict(held[1])

    def _drop(self, key: str) -> None:
        held = self._held.pop(key, None)
        if held is not None:
            self.nbytes -= held[2]


#: The running batches' caches (:func:`sidecar_cache`), with the process that made each.
_BATCH_CACHE: list[tuple[int, SidecarCache]] = []


def _batch_cache() -> SidecarCache | None:
    """The running batch's cache in this process, or None.

    None outside a batch, and in a process forked during one (a ``--jobs`` worker: its
    main process reads the sidecars).
    """
    if _BATCH_CACHE and _BATCH_CACHE[-1][0] == os.getpid():
        return _BATCH_CACHE[-1][1]
    return None


@contextmanager
def sidecar_cache(budget: int = SIDECAR_CACHE_BYTES) -> Iterator[SidecarCache]:
    """Keep the sidecars this process writes for the length of the ``with`` (a batch).

    Outside it, and in processes forked inside it, sidecars are read from the disk.
    """
    cache = SidecarCache(budget)
    entry = (os.getpid(), cache)
    _BATCH_CACHE.append(entry)
    try:
        yield cache
    finally:
        _BATCH_CACHE.remove(entry)


def longest_runs(flags: np.ndarray) -> np.ndarray:
    """Longest run of consecutive True values down each column of ``flags`` (parts x particles).

    Vectorised: ``c`` is the cumulative count down the column; at every False the count so
    far is remembered (running maximum), and ``c`` minus it is the current run's length.
    """
    flags = np.asarray(flags, dtype=bool)
    if flags.shape[0] == 0:
        return np.zeros(flags.shape[1], dtype=np.int64)
    c = down_parts(np.add, flags, np.int64)
    reset = down_parts(np.maximum, np.where(flags, 0, c), np.int64)
    return (c - reset).max(axis=0)


def down_parts(ufunc: np.ufunc, mat: np.ndarray, dtype) -> np.ndarray:
    """``ufunc.accumulate(mat, axis=0, dtype=dtype)`` a row at a time (a loop over parts).

    The same operations in the same order (``np.add``: bit-identical to ``np.cumsum``),
    faster on parts x particles matrices than numpy's accumulation down the first axis
    (docs/performance.md, "Timings once in docstrings").
    """
    out = np.empty(mat.shape, dtype=dtype)
    if mat.shape[0]:
        out[0] = mat[0]
        for k in range(1, mat.shape[0]):  # a loop over parts, not particles
            ufunc(out[k - 1], mat[k], out=out[k])
    return out


def longest_runs_reference(flags: np.ndarray) -> np.ndarray:
    """Plain-loop reference for :func:`longest_runs` (tests only)."""
    flags = np.asarray(flags, dtype=bool)
    out = np.zeros(flags.shape[1], dtype=np.int64)
    for j in range(flags.shape[1]):
        best = run = 0
        for i in range(flags.shape[0]):
            run = run + 1 if flags[i, j] else 0
            best = max(best, run)
        out[j] = best
    return out


def _sorted_unique(values: np.ndarray) -> np.ndarray:
    """``np.unique(values)`` by a sort.

    numpy 2.4's ``unique`` hashes, slower here than a sort (docs/performance.md, "Timings
    once in docstrings").
    """
    values = np.sort(values)
    first = np.ones(values.size, dtype=bool)
    first[1:] = values[1:] != values[:-1]
    return values[first]


def track_columns(
    sidecars: list[dict[str, np.ndarray]],
) -> tuple[np.ndarray, list[np.ndarray | slice]]:
    """The sorted Idps of all the parts, and each part's columns among them.

    A part's columns index the sorted Idps where its own are (``idps[cols] == idp``): the
    whole ``slice(None)`` when they are all of them in order (the part holds exactly
    ``idps``, sorted: no gather needed). A part
    with the same Idps in the same order as the part before it (the usual case, from one
    part to the next) shares its columns, so the sort and the search are made once.
    """
    arrays = [s["idp"] for s in sidecars]
    same = [k > 0 and np.array_equal(arrays[k], arrays[k - 1]) for k in range(len(arrays))]
    idps = _sorted_unique(np.concatenate([a for a, s in zip(arrays, same, strict=True) if not s]))
    cols: list[np.ndarray | slice] = []
    for a, s in zip(arrays, same, strict=True):
        if s:
            cols.append(cols[-1])
        elif np.array_equal(a, idps):
            cols.append(slice(None))
        else:
            cols.append(np.searchsorted(idps, a))
    return idps, cols


def _matrix(cols: list[np.ndarray | slice], sidecars: list[dict[str, np.ndarray]], key, dtype, n):
    """Parts x particles matrix of ``key`` (0 where a particle is absent from a part).

    ``cols``: each sidecar's columns (:func:`track_columns`); ``key`` None: True where the
    particle is in the part.
    """
    mat = np.zeros((len(sidecars), n), dtype=dtype)
    for k, side in enumerate(sidecars):  # a loop over parts, not particles
        mat[k, cols[k]] = True if key is None else side[key]
    return mat


def track_table(
    numbers: list[int],
    sidecars: list[dict[str, np.ndarray]],
    columns: tuple[np.ndarray, list[np.ndarray | slice]] | None = None,
):
    """``tracks.csv`` as a DataFrame, and the cumulative matrices for the ``.vtp`` arrays.

    Parameters
    ----------
    numbers : list of int
        The part numbers, in order (the folder's parts).
    sidecars : list of dict
        Their sidecars (:func:`sidecar_arrays`).
    columns : tuple, optional
        :func:`track_columns` of ``sidecars``, when the caller has it.

    Returns
    -------
    table : pandas.DataFrame
        One row per Idp seen in any part.
    idps : ndarray
        The sorted Idps (the matrices' columns).
    cumulative : dict
        ``disc_parts`` (and ``movement_cumulative`` when every part has movement) as
        parts x particles matrices of the values up to and including each part.
    """
    import pandas as pd

    idps, cols = track_columns(sidecars) if columns is None else columns

    def matrix(key, dtype):
        return _matrix(cols, sidecars, key, dtype, idps.size)

    present = matrix(None, bool)
    nums = np.asarray(numbers)
    nan = np.full(idps.size, np.nan)
    table = {"idp": idps, "n_parts": present.sum(axis=0)}
    runs, sums, cumulative = {}, {}, {}
    for field in _fields():
        have = all(field.key in s for s in sidecars)
        if field.kind == "count":
            flags = matrix(field.key, bool) if have else None
            table[field.column] = flags.sum(axis=0) if have else nan
            if field.longest_run:
                runs[field.longest_run] = longest_runs(flags) if have else nan
            if field.vtp and have:
                cumulative[field.column] = down_parts(np.add, flags, np.int32)
        else:
            summed = down_parts(np.add, matrix(field.key, np.float64), np.float64) if have else None
            sums[field.column] = summed[-1] if have else nan
            if field.vtp and have:
                cumulative[field.column] = summed
    table.update(runs)
    table.update(sums)
    table["first_part"] = nums[np.argmax(present, axis=0)]
    table["last_part"] = nums[present.shape[0] - 1 - np.argmax(present[::-1], axis=0)]
    frame = pd.DataFrame(table, columns=list(table_columns()))
    return frame, idps, cumulative


def track_digest_of(values: dict[str, np.ndarray]) -> str:
    """Digest of a part's track arrays (what its ``.vtp`` holds; names and bytes)."""
    h = hashlib.sha256()
    for name in sorted(values):
        h.update(name.encode())
        h.update(np.ascontiguousarray(values[name]).tobytes())
    return h.hexdigest()


def add_track_arrays(path: Path, values: dict[str, np.ndarray], compressor: str) -> str:
    """Rewrite one ``.vtp`` with ``values`` added or replaced (the rest as it was).

    Returns the digest of ``values`` (:func:`track_digest_of`), what the file now holds.
    Runs in the main process (:func:`rebuild_tracks`) or as a pool task
    (:meth:`~dsph_post.batch.track_order.TrackOrder.collected`).
    """
    from .io.vtp import read_vtp, write_vtp

    points, arrays, fields = read_vtp(path)
    for name in track_arrays():
        arrays.pop(name, None)
    arrays.update(values)
    write_vtp(path, points, arrays, fields, compressor=compressor)
    return track_digest_of(values)


def rebuild_tracks(
    out_dir: Path,
    parts: dict[int, tuple[str, str | None, str | None]],
    compressor: str,
) -> dict[int, str]:
    """Rebuild ``tracks.csv`` and the ``.vtp`` track arrays from the folder's sidecars.

    Parameters
    ----------
    out_dir : Path
        The output folder.
    parts : dict
        By part number, every finished part with a sidecar: ``(sidecar, vtp, digest)``,
        the paths relative to ``out_dir`` (``vtp`` None: no ``.vtp``) and the digest of the
        track arrays its ``.vtp`` holds (None: not known). A ``.vtp`` whose digest differs
        from its new arrays' is rewritten.
    compressor : str
        The ``.vtp`` compressor (``output.compressor``).

    Returns
    -------
    dict
        The digest of each ``.vtp`` rewritten, by part. ``tracks.csv`` is removed when no
        part has a sidecar (the ``discontinuities`` stage did not run).
    """
    done = sorted(parts)
    path = out_dir / TRACKS
    if not done:
        path.unlink(missing_ok=True)
        return {}
    sidecars = [read_sidecar(out_dir / parts[n][0]) for n in done]
    columns = track_columns(sidecars)
    table, idps, cumulative = track_table(done, sidecars, columns)
    write_csv_atomic(path, table)
    cols = columns[1]
    rewritten = {}
    for k, n in enumerate(done):
        _, rel, held = parts[n]
        if not rel or not (out_dir / rel).is_file():
            continue
        values = {name: mat[k, cols[k]] for name, mat in cumulative.items()}
        digest = track_digest_of(values)
        if held != digest:
            add_track_arrays(out_dir / rel, values, compressor)
            rewritten[n] = digest
    return rewritten
