"""The parts around the one being processed, for stages that see the run (``movement``).

:class:`RunTimeline` implements :class:`dsph_post.stages.Timeline` over a discovered run:
the adjacent part is the next part number in any series of the run (a PartVTK part between
two bi4 parts counts), or in the primary series only (``same_series``); its time comes from
where every part time comes from (the file, Run.out / RunPARTs.csv, TimeOut).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .frame import Frame
from .io.atomic import file_signature
from .io.discover import PartEntry, RunDir


class RunTimeline:
    """The run around part ``entry`` (see the module docstring).

    Parameters
    ----------
    run : RunDir
        The discovered run.
    entry : PartEntry
        The part being processed.
    """

    def __init__(self, run: RunDir, entry: PartEntry):
        self.run = run
        self.entry = entry
        self._numbers = {False: run.numbers(), True: run.numbers(run.primary)}
        self._frames: dict[int, tuple[Frame, tuple | None]] = {}

    def adjacent(self, step: int, same_series: bool = False) -> int | None:
        """The part ``step`` places after (``step > 0``) or before this one, or None.

        ``same_series``: count only the primary series' parts (bi4 every 10th part, say),
        else every part of any series.
        """
        numbers, n = self._numbers[same_series], self.entry.number
        if step > 0:
            j = int(np.searchsorted(numbers, n, side="right")) + step - 1
        else:
            j = int(np.searchsorted(numbers, n, side="left")) + step
        return int(numbers[j]) if 0 <= j < len(numbers) else None

    def time(self, part: int) -> float:
        """Physical time [s] of ``part``."""
        return float(self.run.entry(part).time)

    def files(self, part: int) -> list[Path]:
        """The file that provides ``part`` (what a stage reading it depends on)."""
        return [self.run.entry(part).path]

    def positions(self, part: int) -> tuple[np.ndarray, np.ndarray]:
        """Idp (sorted) and positions of ``part``'s particles, read once."""
        if part not in self._frames:
            entry = self.run.entry(part)
            signature = file_signature(entry.path)
            self._frames[part] = (self.run.load(entry, merge=False), signature)
        frame, _ = self._frames[part]
        return frame.idp, frame.pos

    def loaded(self, entry: PartEntry) -> Frame | None:
        """The frame :meth:`RunDir.load` gives for ``entry``, if :meth:`positions` read it.

        So a serial batch does not read the next part twice (its positions for this
        part's ``movement``, then the part itself): the frame read then gets its extras
        from other files now (merged secondary series, :meth:`RunDir.with_extras`, in
        place: this timeline is done with it). None when it was not read, or when its file
        changed since (:func:`~dsph_post.io.atomic.file_signature`).
        """
        held = self._frames.pop(entry.number, None)
        if held is None:
            return None
        frame, signature = held
        if signature is None or signature != file_signature(entry.path):
            return None
        return self.run.with_extras(frame, entry)


class FramesTimeline:
    """Frames held in memory as a run's parts 0, 1, ... around part ``part``.

    The :class:`dsph_post.stages.Timeline` of a notebook's or a test's own frames (a
    synthetic scene's parts): part ``k`` is ``frames[k]``, its time ``frames[k].time``.

    Parameters
    ----------
    frames : sequence of Frame
        The parts, in order.
    part : int
        The part being processed.
    """

    def __init__(self, frames, part: int = 0):
        self.frames = list(frames)
        self.part = part

    def adjacent(self, step: int, same_series: bool = False) -> int | None:
        """The part ``step`` places from this one, or None beyond the frames."""
        k = self.part + step
        return k if 0 <= k < len(self.frames) else None

    def time(self, part: int) -> float:
        """Physical time [s] of ``part``."""
        return float(self.frames[part].time)

    def positions(self, part: int) -> tuple[np.ndarray, np.ndarray]:
        """Idp and positions of ``part``'s particles."""
        return self.frames[part].idp, self.frames[part].pos
