"""Atomic file writing: write beside the target, then rename over it.

An interrupted write leaves the old file (or nothing), never a half-written one. The
temporary file is ``.<name>.~<pid>@<host>~<random>.tmp``: a write killed without cleanup
(``kill -9``) leaves it behind, and :func:`remove_stale_temporaries` recognises it by
that name and removes it once its process is gone.
"""

from __future__ import annotations

import contextlib
import os
import re
import socket
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path

#: A temporary name of :func:`atomic_path`: ``.<name>.~<pid>@<host>~<random>.tmp``.
TEMPORARY_NAME = re.compile(r"^\.(?P<name>.+)\.~(?P<pid>\d+)@(?P<host>[^~/]*)~[^.~]*\.tmp$")


def _temporary_prefix(name: str) -> str:
    host = socket.gethostname().replace("~", "_").replace("/", "_")
    return f".{name}.~{os.getpid()}@{host}~"


def remove_stale_temporaries(*folders: str | Path) -> list[Path]:
    """Remove the temporary files of writes whose process has ended (``kill -9``...).

    Only names made by :func:`atomic_path` are touched, and only those of a process of
    this host that no longer runs (one of another host is left: its life is unknown).

    Parameters
    ----------
    *folders : str or Path
        Folders to clean (a missing one is skipped); not recursive.

    Returns
    -------
    list of Path
        The files removed.
    """
    from .lock import pid_alive

    host = socket.gethostname().replace("~", "_").replace("/", "_")
    removed = []
    for folder in map(Path, folders):
        if not folder.is_dir():
            continue
        for path in folder.iterdir():
            m = TEMPORARY_NAME.match(path.name)
            if not m or m.group("host") != host or not path.is_file():
                continue
            pid = int(m.group("pid"))
            if pid != os.getpid() and not pid_alive(pid):
                path.unlink(missing_ok=True)
                removed.append(path)
    return removed


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path in ``path``'s folder; rename it to ``path`` on success.

    On an exception the temporary file is removed and ``path`` is untouched.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=_temporary_prefix(path.name), suffix=".tmp", dir=path.parent)
    tmp_path = Path(tmp)
    try:  # from here on a signal's exception (a worker told to stop) removes the file
        os.close(fd)
        # mkstemp makes the file private (0600); give it the mode a plain open() would.
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp_path, 0o666 & ~umask)
        yield tmp_path
        os.replace(tmp_path, path)
    except BaseException:
        tmp_path.unlink(missing_ok=True)
        raise


def write_atomic(path: str | Path, chunks: Iterable[bytes]) -> None:
    """Write the byte ``chunks`` to ``path`` atomically."""
    with atomic_path(path) as tmp, tmp.open("wb") as fh:
        for chunk in chunks:
            fh.write(chunk)


def write_bytes_atomic(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    write_atomic(path, [data])


def write_text_atomic(path: str | Path, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    write_bytes_atomic(path, text.encode("utf-8"))
