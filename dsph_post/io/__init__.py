"""Readers and writers, one module per format, and the registry of part formats.

Each reader module defines its :class:`~dsph_post.io.formats.PartFormat`, ``PART_FORMAT``
(name, suffixes, rank, ``sniff``, ``holds_particles``, ``peek``, ``count``, ``read``);
:func:`part_formats` lists them. The registry chooses a file's reader by its first bytes,
falling back to the suffix, so a misnamed file is still read by the right reader and a
wrong file gets a clear message. Discovery (:mod:`.discover`) asks the formats, and holds
no format of its own.
"""

from __future__ import annotations

import importlib
from functools import cache
from pathlib import Path

from ..errors import InputError
from ..frame import CaseConstants, Frame, RawPart, build_frame
from .formats import PartFormat

#: Reader modules, in the order their ``sniff`` is tried.
READER_MODULES = ("bi4", "partvtk", "partcsv")

HEAD_BYTES = 4096


@cache
def part_formats() -> tuple[PartFormat, ...]:
    """Every part format, in the order their ``sniff`` is tried (imported on first use)."""
    return tuple(
        importlib.import_module(f"{__name__}.{name}").PART_FORMAT for name in READER_MODULES
    )


def format_named(name: str) -> PartFormat:
    """The part format called ``name`` (``bi4``, ``partvtk``, ``partcsv``)."""
    for fmt in part_formats():
        if fmt.name == name:
            return fmt
    raise KeyError(name)


def format_for_suffix(suffix: str) -> PartFormat | None:
    """The part format whose files end in ``suffix`` (``.vtk``; any case), or None."""
    suffix = suffix.lower()
    return next((fmt for fmt in part_formats() if suffix in fmt.suffixes), None)


def reader_for(path: str | Path) -> PartFormat:
    """The part format of ``path``, chosen by its first bytes, then by suffix."""
    path = Path(path)
    try:
        with path.open("rb") as fh:
            head = fh.read(HEAD_BYTES)
    except OSError as exc:
        raise InputError(path, f"cannot open: {exc.strerror or exc}") from exc
    if not head:
        raise InputError(path, "the file is empty")
    for fmt in part_formats():
        if fmt.sniff(head):
            return fmt
    if head.startswith(b"#FileJBD"):
        code = head[9:60].split(b"\0")[0].decode("latin-1", "replace").strip()
        raise InputError(path, f"a JBinaryData '{code}' file (such as Part_Head.ibi4), not a part")
    fmt = format_for_suffix(path.suffix)
    if fmt is not None:
        raise InputError(path, f"the suffix says {fmt.name} but the first bytes are not {fmt.name}")
    raise InputError(path, "not a DualSPHysics part file (unknown format)")


def read_raw(path: str | Path) -> RawPart:
    """Read one part file as it is, whatever its format."""
    return reader_for(path).read(Path(path))


def read_frame(path: str | Path, constants: CaseConstants | None = None) -> Frame:
    """Read one part file into a validated :class:`~dsph_post.frame.Frame` sorted by Idp."""
    return build_frame(read_raw(path), constants)
