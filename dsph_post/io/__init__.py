"""Readers and writers, one module per format, and the registry that picks a reader.

Each reader module defines ``FORMAT`` (its name), ``SUFFIXES``, ``sniff(head: bytes) ->
bool`` (recognises the format from the first bytes) and ``read(path) -> RawPart``. The
registry chooses by first bytes, falling back to the suffix, so a misnamed file is still
read by the right reader and a wrong file gets a clear message.
"""

from __future__ import annotations

import importlib
from pathlib import Path
from types import ModuleType

from ..errors import InputError
from ..frame import CaseConstants, Frame, RawPart, build_frame

#: Reader modules, in the order their ``sniff`` is tried.
READER_MODULES = ("bi4", "partvtk", "partcsv")

HEAD_BYTES = 4096


def _modules() -> list[ModuleType]:
    return [importlib.import_module(f"{__name__}.{name}") for name in READER_MODULES]


def reader_for(path: str | Path) -> ModuleType:
    """The reader module for ``path``, chosen by its first bytes, then by suffix."""
    path = Path(path)
    try:
        with path.open("rb") as fh:
            head = fh.read(HEAD_BYTES)
    except OSError as exc:
        raise InputError(path, f"cannot open: {exc.strerror or exc}") from exc
    if not head:
        raise InputError(path, "the file is empty")
    modules = _modules()
    for module in modules:
        if module.sniff(head):
            return module
    if head.startswith(b"#FileJBD"):
        code = head[9:60].split(b"\0")[0].decode("latin-1", "replace").strip()
        raise InputError(path, f"a JBinaryData '{code}' file (such as Part_Head.ibi4), not a part")
    suffix = path.suffix.lower()
    for module in modules:
        if suffix in module.SUFFIXES:
            raise InputError(
                path, f"the suffix says {module.FORMAT} but the first bytes are not {module.FORMAT}"
            )
    raise InputError(path, "not a DualSPHysics part file (unknown format)")


def read_raw(path: str | Path) -> RawPart:
    """Read one part file as it is, whatever its format."""
    return reader_for(path).read(Path(path))


def read_frame(path: str | Path, constants: CaseConstants | None = None) -> Frame:
    """Read one part file into a validated :class:`~dsph_post.frame.Frame` sorted by Idp."""
    return build_frame(read_raw(path), constants)
