"""What every part format answers, so that discovery and the reader registry hold none.

Each reader module (``bi4``, ``partvtk``, ``partcsv``) defines one :class:`PartFormat`,
``PART_FORMAT``: its name, suffixes and rank among the series of a run, and how to tell
from a file's first bytes (:meth:`~PartFormat.sniff`) or content
(:meth:`~PartFormat.holds_particles`) that it is one of its parts, what the file says of
itself without its particles (:meth:`~PartFormat.peek`, :meth:`~PartFormat.count`), and
the part itself (:meth:`~PartFormat.read`). :mod:`dsph_post.io` lists the formats
(:func:`dsph_post.io.part_formats`); :mod:`dsph_post.io.discover` only iterates them.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ..frame import CaseConstants, RawPart


@dataclass(frozen=True)
class PartPeek:
    """What a part file says about itself without reading its particles.

    Attributes
    ----------
    time : float or None
        Physical time [s] (None when the file does not say).
    part : int or None
        The part number the file holds (None when it does not say).
    n : int or None
        Number of particles (None when the header does not say).
    """

    time: float | None
    part: int | None
    n: int | None


class PartFormat:
    """One part format: the questions discovery and the registry ask of a file.

    Attributes
    ----------
    name : str
        The format's name (``bi4``, ``partvtk``, ``partcsv``): ``RawPart.fmt``, ``--source``.
    suffixes : tuple of str
        File suffixes, lower case with the dot (``.bi4``).
    rank : int
        Order among the series of a run when none is asked for: lower first (bi4 has every
        particle type and the time, then PartVTK, then CSV).
    example : str
        A part's file name in messages (``Part_XXXX.bi4``).
    no_particles : str
        Why a series of this format whose files hold no particles is not a part series.
    stores_constants : bool
        Whether each part holds the case constants (:meth:`constants`).
    """

    name: str = ""
    suffixes: tuple[str, ...] = ()
    rank: int = 0
    example: str = ""
    no_particles: str = ""
    stores_constants: bool = False

    def sniff(self, head: bytes) -> bool:
        """Whether ``head``, a file's first bytes, starts a part of this format."""
        raise NotImplementedError

    def holds_particles(self, path: Path) -> bool:
        """Whether the file holds particles, from its content (False when unreadable)."""
        raise NotImplementedError

    def peek(self, path: Path) -> PartPeek:
        """Time, part number and particle count, as far as the file says without its particles.

        Raises :class:`~dsph_post.errors.InputError` when what it reads is damaged.
        """
        raise NotImplementedError

    def count(self, path: Path) -> int:
        """Particles in the file, to rank the series of a format (0 when it cannot tell)."""
        raise NotImplementedError

    def read(self, path: Path) -> RawPart:
        """The part as it is in the file."""
        raise NotImplementedError

    def constants(self, path: Path) -> CaseConstants:
        """The case constants the part stores (only when :attr:`stores_constants`)."""
        raise NotImplementedError(f"{self.name} parts hold no case constants")

    def __repr__(self) -> str:
        return f"<part format {self.name}>"
