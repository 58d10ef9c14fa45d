"""Whether a part's outputs are as it wrote them, before a re-run trusts and skips it.

A re-run skips a part whose inputs are unchanged only when its files are intact: each
table and track sidecar has the size its record says (:attr:`PartRecord.sizes`) and the
sidecar reads back (its zip CRCs); the ``.vtp`` (rewritten when its track arrays change,
so it has no recorded size) has the layout :func:`~dsph_post.io.vtp.write_vtp` gives
(its XML head, every array's block header where the offsets put it, and the closing tags
right after the last block, at the end of the file) and the CRC-32 of its bytes as last
written (:attr:`PartRecord.vtp_crc32`: a bit flipped inside LZ4 or zlib blocks, which
carry no checksum, passes the layout). A truncated or cut file fails these checks. A part
that fails them is recomputed, and the run's warnings say which file and why.

The CRC costs a read of every kept ``.vtp`` on a re-run: 0.5 s a GB here (zlib.crc32 on
64 MiB in memory; SHA-256 took 1.0 s, BLAKE2b 2.4 s), damage rather than an attacker
being what it looks for.
"""

from __future__ import annotations

import re
import zlib
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..tracks import SIDECAR_KEY, read_sidecar
from .records import PartRecord

_OPEN = b'<AppendedData encoding="raw">\n   _'
_CLOSE = b"\n  </AppendedData>\n</VTKFile>\n"
_OFFSET = re.compile(rb'<DataArray [^>]*offset="(\d+)"')
#: Bytes of the XML head read to find the arrays (a head is a few kB: one line an array).
_HEAD_BYTES = 1 << 20


def file_crc32(path: Path) -> str:
    """The CRC-32 of a file's bytes, as 8 hex digits (:attr:`PartRecord.vtp_crc32`)."""
    crc = 0
    with path.open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 22), b""):
            crc = zlib.crc32(block, crc)
    return f"{crc:08x}"


def vtp_problem(path: Path) -> str:
    """What is wrong with a ``.vtp`` of :func:`~dsph_post.io.vtp.write_vtp` ("" if nothing)."""
    try:
        size = path.stat().st_size
        with path.open("rb") as fh:
            head = fh.read(_HEAD_BYTES)
            start = head.find(_OPEN)
            if not head.startswith(b"<?xml") or start < 0:
                return "not a .vtp of dsph-post (no XML head or appended data)"
            start += len(_OPEN)
            compressed = b"compressor=" in head[:start]
            offsets = [int(m) for m in _OFFSET.findall(head, 0, start)]
            if not offsets:
                return "no data arrays"
            end = start
            for offset in sorted(offsets):
                if start + offset != end:
                    return f"an array's data does not start where its offset says ({offset})"
                fh.seek(end)
                word = fh.read(8)
                if len(word) < 8:
                    return f"cut short: {size} bytes, an array's data starts at {end}"
                if compressed:
                    count = int(np.frombuffer(word, "<u8")[0])
                    if count > size:
                        return "a damaged block header"
                    rest = fh.read(8 * (2 + count))
                    if len(rest) < 8 * (2 + count):
                        return f"cut short: {size} bytes"
                    blocks = np.frombuffer(rest, "<u8")[2:]
                    end += 8 * (3 + count) + int(blocks.sum())
                else:
                    end += 8 + int(np.frombuffer(word, "<u8")[0])
                if end > size:
                    return f"cut short: {size} bytes, its data runs to {end + len(_CLOSE)}"
            fh.seek(end)
            if fh.read() != _CLOSE:
                return f"{size} bytes where its data and closing tags make {end + len(_CLOSE)}"
    except OSError as exc:
        return f"cannot be read ({exc.strerror or exc})"
    return ""


def damage(out_dir: Path, record: PartRecord) -> str:
    """The first damaged output of a finished part, as ``"FILE: problem"`` ("" if none)."""
    for key, rel in record.outputs.items():
        path = out_dir / rel
        if not path.is_file():
            return f"{rel}: missing"
        if key == "vtp":
            problem = vtp_problem(path)
            if not problem and record.vtp_crc32 is not None:
                try:
                    crc = file_crc32(path)
                except OSError as exc:
                    crc, problem = "", f"cannot be read ({exc.strerror or exc})"
                if crc and crc != record.vtp_crc32:
                    problem = (
                        f"its bytes changed since written (CRC-32 {crc}, written "
                        f"{record.vtp_crc32}): damaged"
                    )
        else:
            want = record.sizes.get(key)
            got = path.stat().st_size
            problem = "" if want is None or want == got else f"{got} bytes, written {want}"
            if not problem and key == SIDECAR_KEY:
                try:
                    read_sidecar(path)
                except InputError:
                    problem = "not a readable track sidecar"
        if problem:
            return f"{rel}: {problem}"
    return ""
