"""Each part's ``.vtp`` gets its track arrays at its first write, as early as part order allows.

The track arrays of a ``.vtp`` (``disc_parts``, ``movement_cumulative``: the stages' track
fields with ``vtp=True``, :class:`~dsph_post.stages.TrackField`) are sums over the folder's
parts up to and including that part. In a serial batch the parts are computed in order,
so the sums over the parts before one are known when it is written (:class:`TrackPrefix`);
with ``--jobs`` or a dask cluster they are published as soon as they are known
(:class:`PublishedPrefix`, :class:`TrackOrder`). Whatever is left (an interrupt, an
unreadable sidecar) :func:`~dsph_post.tracks.rebuild_tracks` adds after the batch, which
it would otherwise do for every part: a read and a rewrite of each ``.vtp``
(docs/performance.md, "Issue 25", measures what that costs).
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..io.atomic import atomic_path
from ..io.npz import write_npz
from ..tracks import SIDECAR_KEY, _fields, _sorted_unique, read_sidecar
from .intact import file_crc32
from .records import PartRecord


class TrackPrefix:
    """Sums by Idp over the folder's parts before one: its track arrays at its first write.

    One array a ``.vtp`` track field (by its column name): a count's flags as int32, a sum's
    values as float64, None once a part lacks the field (its column is then left out, as
    :func:`~dsph_post.tracks.track_table` leaves it out). The sums are the same sequential
    additions as its cumulative sum down the parts, so the values are bit-identical; any
    part they turn out wrong for (an earlier part recomputed later) is rewritten after the
    batch.
    """

    def __init__(self) -> None:
        self.idps = np.zeros(0, dtype=np.int64)
        self.sums: dict[str, np.ndarray | None] = {
            f.column: np.zeros(0, dtype=np.int32 if f.kind == "count" else np.float64)
            for f in _fields()
            if f.vtp
        }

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

    @staticmethod
    def _part(field, sidecar: dict[str, np.ndarray]) -> np.ndarray:
        values = sidecar[field.key]
        return values.astype(np.int32) if field.kind == "count" else values

    def values(self, sidecar: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The track arrays of a part with ``sidecar`` (in its point order), this one included."""
        where = self._find(sidecar["idp"])
        out = {}
        for field in _fields():
            held = self.sums.get(field.column)
            if field.vtp and held is not None and field.key in sidecar:
                out[field.column] = self._at(held, where) + self._part(field, sidecar)
        return out

    def save(self, path: Path) -> None:
        """Write the sums atomically, a stored ``.npz`` (a worker reads it: PublishedPrefix)."""
        arrays = {"idps": self.idps}
        arrays.update({name: v for name, v in self.sums.items() if v is not None})
        with atomic_path(path) as tmp:
            write_npz(tmp, arrays, compress=False)

    @classmethod
    def load(cls, path: Path) -> TrackPrefix:
        """The sums :meth:`save` wrote (``OSError`` when there is no such file)."""
        prefix = cls()
        with np.load(path, allow_pickle=False) as data:
            prefix.idps = data["idps"]
            prefix.sums = {name: data[name] if name in data.files else None for name in prefix.sums}
        return prefix

    def add(self, sidecar: dict[str, np.ndarray]) -> None:
        """Take one more part (the next in part order) into the sums.

        New arrays (a :meth:`TrackOrder.before` snapshot keeps the old ones). The union of
        the Idps only when the part has new ones (a sort: ``np.union1d`` hashes, slower
        here: docs/performance.md).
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

        sums: dict[str, np.ndarray | None] = {}
        for field in _fields():
            if not field.vtp:
                continue
            held = self.sums.get(field.column)
            if held is not None and field.key in sidecar:
                values = grown(held)
                values[cols] += self._part(field, sidecar)
                sums[field.column] = values
            else:
                sums[field.column] = None
        self.idps, self.sums = idps, sums


def _has_sidecar(record: PartRecord) -> bool:
    return record.done and SIDECAR_KEY in record.outputs


def prefix_before(
    prefix: TrackPrefix,
    added: list[int],
    out_dir: Path,
    records: dict[int, PartRecord],
    number: int,
) -> TrackPrefix | None:
    """``prefix`` advanced over the folder's done parts before ``number`` (in part order).

    ``added``: the part numbers the prefix holds (appended to). None when a part before
    ``number`` arrived after a later one was added, or a sidecar cannot be read: the part
    is then written without track arrays and ``rebuild_tracks`` adds them.
    """
    for n in sorted(k for k in records if k < number and k not in added):
        record = records[n]
        if not _has_sidecar(record):
            continue
        if added and n < added[-1]:
            return None
        try:
            prefix.add(read_sidecar(out_dir / record.outputs[SIDECAR_KEY]))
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
    without them (it finished first) gets a task that adds them
    (:func:`~dsph_post.tracks.add_track_arrays`). Published sums are removed once their
    part is collected; those of an interrupted batch are files no record lists, which the
    batch's sweep removes (:func:`~.folder.sweep`).

    Parameters
    ----------
    out_dir : Path
        The output folder.
    records : dict
        The batch's records by part, updated by the caller as parts finish.
    numbers : list of int
        The parts this batch computes, in part order.
    enabled : bool
        False: no track arrays go to the ``.vtp`` files (``output.vtp`` off).
    on_change : callable, optional
        Called with a record :meth:`finished` updated.
    """

    def __init__(
        self,
        out_dir: Path,
        records: dict[int, PartRecord],
        numbers: list[int],
        enabled: bool = True,
        on_change: Callable[[PartRecord], None] | None = None,
    ) -> None:
        import uuid

        self.on_change = on_change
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
        .vtp path, values)`` for ``add_track_arrays`` (then :meth:`finished`).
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
            if _has_sidecar(record) and record.vtp and record.track_digest is None:
                try:
                    sidecar = read_sidecar(self.out_dir / record.outputs[SIDECAR_KEY])
                except InputError:
                    self.prefix = None  # rebuild_tracks reports it
                    break
                jobs.append((n, self.out_dir / record.vtp, self.prefix.values(sidecar)))
            self.next += 1
        return jobs

    def finished(self, number: int, digest: str | None) -> None:
        """The track arrays were added to part ``number``'s ``.vtp`` (None: not done).

        Its record gets the digest and the CRC of the file now, and goes to ``on_change``
        (the batch's record file, so a batch killed later keeps the part).
        """
        if digest is not None:
            record = self.records[number]
            record.track_digest = digest
            path = self.out_dir / record.vtp if record.vtp else None
            record.vtp_crc32 = file_crc32(path) if path is not None and path.is_file() else None
            if self.on_change is not None:
                self.on_change(record)
