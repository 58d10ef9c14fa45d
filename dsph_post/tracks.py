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
  (:class:`TrackOrder`: at its first write, or by a small task on the workers), so this
  check after it normally rewrites nothing.

Everything is vectorised over particles: a parts-by-particles matrix indexed with
``np.searchsorted`` on the run's sorted Idps; the longest run of consecutive discontinuous
parts is a cumulative-sum scan down that matrix (:func:`longest_runs`, with the plain loop
:func:`longest_runs_reference` beside it).
"""

from __future__ import annotations

import copy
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

#: The run-level table.
TRACKS = "tracks.csv"
#: The manifest key of a part's sidecar among its outputs.
SIDECAR_KEY = "track"
#: The two per-particle arrays added to each .vtp.
TRACK_ARRAYS = ("disc_parts", "movement_cumulative")
#: Columns of tracks.csv, in order (docs/outputs.md).
COLUMNS = (
    "idp",
    "n_parts",
    "disc_parts",
    "coherent_parts",
    "selected_parts",
    "longest_disc_run",
    "movement_cumulative",
    "first_part",
    "last_part",
)


def sidecar_arrays(idp: np.ndarray, arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray] | None:
    """The sidecar of one part from its stage arrays; None without ``disc_count``.

    Parameters
    ----------
    idp : ndarray
        The part's Idp, in the order of its other arrays (the ``.vtp`` point order).
    arrays : dict
        The stage arrays of the part (``disc_count``; ``coherent`` and ``region``,
        ``movement_delta`` when those stages ran).
    """
    if "disc_count" not in arrays:
        return None
    out = {
        "idp": np.asarray(idp, dtype=np.int64),
        "disc": np.asarray(arrays["disc_count"]) >= 1,
    }
    if "coherent" in arrays:
        out["coherent"] = np.asarray(arrays["coherent"]) == 1
    if "region" in arrays and "movement_delta" in arrays:
        selected = np.asarray(arrays["region"]) != -1
        delta = np.asarray(arrays["movement_delta"], dtype=np.float64)
        out["selected"] = selected
        out["delta"] = np.where(selected & np.isfinite(delta), delta, 0.0)
    return out


def write_sidecar(path: Path, sidecar: dict[str, np.ndarray]) -> None:
    """Write ``sidecar`` atomically as an ``.npz`` whose bytes depend only on the arrays.

    Stored, not deflated: deflating took about 80 ms of a scene-6 part's 1.5 s batch time
    (``python -m benchmarks.bench_pipeline overhead``), for a file of a few MB read once a
    run. Kept in the running batch's :class:`SidecarCache`, if there is one.
    """
    from .synth.rundir import write_npz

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
    (:meth:`TrackOrder.collected`) and reads every sidecar again for ``tracks.csv``
    (:func:`rebuild_tracks`): about 1 ms a small part each time (the v5.4 tank's 101 parts),
    now a lookup. A file is taken from here only while its device, inode, size and
    modification time are those it had when written (an atomic rewrite is a new inode), so
    a file changed by anyone else is read from the disk. At most ``budget`` bytes of arrays
    are kept, the oldest dropped first; thread-safe (the serial batch writes on a thread).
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
    4-10 times faster on parts x particles matrices than numpy's accumulation down the
    first axis (8 x 85,524: 0.2-0.6 against 2.6 ms).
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

    numpy 2.4's ``unique`` hashes: 0.11 s for 8 x 85,524 Idps here, the sort 0.015 s.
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
    disc = matrix("disc", bool)
    nums = np.asarray(numbers)
    table = {
        "idp": idps,
        "n_parts": present.sum(axis=0),
        "disc_parts": disc.sum(axis=0),
        "coherent_parts": np.full(idps.size, np.nan),
        "selected_parts": np.full(idps.size, np.nan),
        "longest_disc_run": longest_runs(disc),
        "movement_cumulative": np.full(idps.size, np.nan),
        "first_part": nums[np.argmax(present, axis=0)],
        "last_part": nums[present.shape[0] - 1 - np.argmax(present[::-1], axis=0)],
    }
    cumulative = {"disc_parts": down_parts(np.add, disc, np.int32)}
    if all("coherent" in s for s in sidecars):
        table["coherent_parts"] = matrix("coherent", bool).sum(axis=0)
    if all("selected" in s for s in sidecars):
        table["selected_parts"] = matrix("selected", bool).sum(axis=0)
        moved = down_parts(np.add, matrix("delta", np.float64), np.float64)
        table["movement_cumulative"] = moved[-1]
        cumulative["movement_cumulative"] = moved
    frame = pd.DataFrame(table, columns=list(COLUMNS))
    for col in ("coherent_parts", "selected_parts"):
        if frame[col].notna().all():
            frame[col] = frame[col].astype(np.int64)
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
    (:meth:`TrackOrder.collected`).
    """
    from .io.vtp import read_vtp, write_vtp

    points, arrays, fields = read_vtp(path)
    for name in TRACK_ARRAYS:
        arrays.pop(name, None)
    arrays.update(values)
    write_vtp(path, points, arrays, fields, compressor=compressor)
    return track_digest_of(values)


class TrackPrefix:
    """Sums by Idp over the folder's parts before one: its track arrays at its first write.

    In a serial batch the parts are computed in order, so a part's ``disc_parts`` and
    ``movement_cumulative`` (:func:`track_table`'s cumulative rows) are known when it is
    written: the ``.vtp`` gets them then, and :func:`rebuild_tracks` finds its digest
    unchanged instead of reading and rewriting the file. The sums are the same sequential
    additions as ``np.cumsum`` down the parts, so the values are bit-identical; any part
    they turn out wrong for (an earlier part recomputed later) is rewritten as before.
    """

    def __init__(self) -> None:
        self.idps = np.zeros(0, dtype=np.int64)
        self.disc = np.zeros(0, dtype=np.int32)
        self.delta: np.ndarray | None = np.zeros(0)  # None once a part has no delta

    def _find(self, idp: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Where each of ``idp`` is among the sums' Idps, and whether it is there."""
        pos = np.searchsorted(self.idps, idp)
        found = pos < self.idps.size
        found[found] = self.idps[pos[found]] == idp[found]
        return pos, found

    @staticmethod
    def _at(values: np.ndarray, where: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
        pos, found = where
        out = np.zeros(pos.size, dtype=values.dtype)
        out[found] = values[pos[found]]
        return out

    def values(self, sidecar: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The track arrays of a part with ``sidecar`` (in its point order), this one included."""
        where = self._find(sidecar["idp"])
        out = {"disc_parts": self._at(self.disc, where) + sidecar["disc"].astype(np.int32)}
        if self.delta is not None and "delta" in sidecar:
            out["movement_cumulative"] = self._at(self.delta, where) + sidecar["delta"]
        return out

    def save(self, path: Path) -> None:
        """Write the sums atomically, a stored ``.npz`` (a worker reads it: PublishedPrefix)."""
        from .synth.rundir import write_npz

        arrays = {"idps": self.idps, "disc": self.disc}
        if self.delta is not None:
            arrays["delta"] = self.delta
        with atomic_path(path) as tmp:
            write_npz(tmp, arrays, compress=False)

    @classmethod
    def load(cls, path: Path) -> TrackPrefix:
        """The sums :meth:`save` wrote (``OSError`` when there is no such file)."""
        prefix = cls()
        with np.load(path, allow_pickle=False) as data:
            prefix.idps, prefix.disc = data["idps"], data["disc"]
            prefix.delta = data["delta"] if "delta" in data.files else None
        return prefix

    def add(self, sidecar: dict[str, np.ndarray]) -> None:
        """Take one more part (the next in part order) into the sums.

        New arrays (a :meth:`TrackOrder.before` snapshot keeps the old ones). The union of
        the Idps only when the part has new ones: with ``np.union1d`` (numpy 2.4 hashes) a
        part of 85,524 Idps took 73 ms, now 20 ms (the same particles, in another order).
        """
        idp = sidecar["idp"]
        pos, found = self._find(idp)
        if found.all():  # no new particle (the usual case): the same columns
            idps, cols = self.idps, pos

            def grown(values: np.ndarray) -> np.ndarray:
                return values.copy()

        else:
            idps = _sorted_unique(np.concatenate([self.idps, idp]))
            cols = np.searchsorted(idps, idp)
            where = self._find(idps)

            def grown(values: np.ndarray) -> np.ndarray:
                return self._at(values, where)

        disc = grown(self.disc)
        disc[cols] += sidecar["disc"].astype(np.int32)
        if self.delta is not None and "delta" in sidecar:
            delta = grown(self.delta)
            delta[cols] += sidecar["delta"]
            self.delta = delta
        else:
            self.delta = None
        self.idps, self.disc = idps, disc


def prefix_before(
    prefix: TrackPrefix, added: list[int], out_dir: Path, records: dict[int, dict], number: int
) -> TrackPrefix | None:
    """``prefix`` advanced over the folder's done parts before ``number`` (in part order).

    ``added``: the part numbers the prefix holds (appended to). None when a part before
    ``number`` arrived after a later one was added, or a sidecar cannot be read: the part
    is then written without track arrays and :func:`rebuild_tracks` adds them.
    """
    for n in sorted(k for k in records if k < number and k not in added):
        record = records[n]
        if record.get("status") != "done" or SIDECAR_KEY not in (record.get("outputs") or {}):
            continue
        if added and n < added[-1]:
            return None
        try:
            prefix.add(read_sidecar(out_dir / record["outputs"][SIDECAR_KEY]))
        except InputError:
            return None
        added.append(n)
    return prefix


class PublishedPrefix:
    """The :class:`TrackPrefix` of a part that the main process may publish while it runs.

    With ``--jobs`` or a dask cluster a part is submitted before the parts ahead of it are
    done, so its sums are not known then. The main process writes them to ``path`` as soon
    as they are (:meth:`TrackOrder.collected`); the worker looks for them when it writes
    the part's ``.vtp``, after the stages. Not there yet: the ``.vtp`` is written without
    track arrays and a small task adds them once the sums are known.
    """

    def __init__(self, path: Path) -> None:
        self.path = path

    def values(self, sidecar: dict[str, np.ndarray]) -> dict[str, np.ndarray] | None:
        """:meth:`TrackPrefix.values` from the published sums; None while there are none."""
        try:
            prefix = TrackPrefix.load(self.path)
        except FileNotFoundError:
            return None
        return prefix.values(sidecar)


class TrackOrder:
    """Each part's ``.vtp`` track arrays as early as the part order allows (one batch).

    The sums over the parts before part ``k`` (:class:`TrackPrefix`) are known once every
    part of the batch before ``k`` is done; the parts of the folder this batch does not
    compute are done from the start. :meth:`before` gives the part's task what it writes
    its track arrays from: the sums themselves when they are known at submission (every
    part of a serial batch, the first of a parallel one), else a :class:`PublishedPrefix`
    that :meth:`collected` fills in when they become known. A part that was written
    without them (it finished first) gets a task that adds them (:func:`add_track_arrays`).
    Whatever is left (an interrupt, an unreadable sidecar) is done by
    :func:`rebuild_tracks`, which checks every part's digest; the values are the same
    either way (the sums are the sequential additions of :func:`track_table`'s cumsum).
    Published sums are removed once their part is collected; those of an interrupted batch
    are files no record lists, which the batch's sweep removes (``pipeline._sweep``).

    Parameters
    ----------
    out_dir : Path
        The output folder.
    records : dict
        The batch's manifest records by part, updated by the caller as parts finish.
    numbers : list of int
        The parts this batch computes, in part order.
    enabled : bool
        False: no track arrays go to the ``.vtp`` files (``output.vtp`` off).
    """

    def __init__(
        self, out_dir: Path, records: dict[int, dict], numbers: list[int], enabled: bool = True
    ) -> None:
        import uuid

        self.out_dir, self.records, self.numbers = out_dir, records, list(numbers)
        self.prefix: TrackPrefix | None = TrackPrefix() if enabled else None
        self.added: list[int] = []
        self.next = 0  # self.numbers[:self.next]: collected and given their track arrays
        self.waiting: dict[int, Path] = {}  # parts handed a PublishedPrefix, by number
        self.published: set[int] = set()
        self._token = uuid.uuid4().hex[:12]  # no file of another batch is read as this one's

    def before(self, number: int) -> TrackPrefix | PublishedPrefix | None:
        """What part ``number``'s task writes its track arrays from (None: nothing)."""
        if self.prefix is None:
            return None
        if self.next < len(self.numbers) and self.numbers[self.next] == number:
            self.prefix = prefix_before(self.prefix, self.added, self.out_dir, self.records, number)
            if self.prefix is not None:
                return copy.copy(self.prefix)  # a snapshot: add() rebinds, never mutates
            return None
        path = self.out_dir / "parts" / f".prefix-{self._token}-{number:04d}.npz"
        self.waiting[number] = path
        return PublishedPrefix(path)

    def collected(self) -> list[tuple[int, Path, dict[str, np.ndarray]]]:
        """After a part's record went into ``records``: the track arrays now to be added.

        Advances over the parts whose predecessors are all done: a part still running gets
        its published sums, one written without track arrays is returned as ``(part,
        .vtp path, values)`` for :func:`add_track_arrays` (then :meth:`finished`).
        """
        jobs = []
        while self.prefix is not None and self.next < len(self.numbers):
            n = self.numbers[self.next]
            self.prefix = prefix_before(self.prefix, self.added, self.out_dir, self.records, n)
            if self.prefix is None:
                break
            path = self.waiting.get(n)
            if n not in self.records:  # running: it reads its sums when it writes the .vtp
                if path is not None and n not in self.published:
                    self.prefix.save(path)
                    self.published.add(n)
                break
            if path is not None:
                path.unlink(missing_ok=True)
                del self.waiting[n]
            record = self.records[n]
            outputs = record.get("outputs") or {}
            vtp = record.get("vtp")
            if (
                record.get("status") == "done"
                and vtp
                and SIDECAR_KEY in outputs
                and "track_digest" not in record
            ):
                try:
                    sidecar = read_sidecar(self.out_dir / outputs[SIDECAR_KEY])
                except InputError:
                    self.prefix = None  # rebuild_tracks reports it
                    break
                jobs.append((n, self.out_dir / vtp, self.prefix.values(sidecar)))
            self.next += 1
        return jobs

    def finished(self, number: int, digest: str | None) -> None:
        """The track arrays were added to part ``number``'s ``.vtp`` (None: not done)."""
        if digest is not None:
            self.records[number]["track_digest"] = digest


def rebuild_tracks(
    out_dir: Path, records: dict[int, dict[str, Any]], compressor: str
) -> Path | None:
    """Rebuild ``tracks.csv`` and the ``.vtp`` track arrays from the folder's sidecars.

    Parameters
    ----------
    out_dir : Path
        The output folder.
    records : dict
        The manifest records by part; a ``done`` record whose outputs list a sidecar takes
        part. Each rewritten part's record gets ``track_digest`` (what its ``.vtp`` holds),
        so an unchanged part is not rewritten next time.
    compressor : str
        The ``.vtp`` compressor (``output.compressor``).

    Returns
    -------
    Path or None
        ``tracks.csv``, or None (and any old one removed) when no part has a sidecar: the
        ``discontinuities`` stage did not run.
    """
    done = [
        n
        for n in sorted(records)
        if records[n].get("status") == "done" and SIDECAR_KEY in (records[n].get("outputs") or {})
    ]
    path = out_dir / TRACKS
    if not done:
        path.unlink(missing_ok=True)
        return None
    sidecars = [read_sidecar(out_dir / records[n]["outputs"][SIDECAR_KEY]) for n in done]
    columns = track_columns(sidecars)
    table, idps, cumulative = track_table(done, sidecars, columns)
    write_csv_atomic(path, table)
    cols = columns[1]
    for k, n in enumerate(done):
        rel = records[n].get("vtp")
        if not rel or not (out_dir / rel).is_file():
            continue
        values = {name: mat[k, cols[k]] for name, mat in cumulative.items()}
        digest = track_digest_of(values)
        if records[n].get("track_digest") != digest:
            add_track_arrays(out_dir / rel, values, compressor)
            records[n]["track_digest"] = digest
    return path
