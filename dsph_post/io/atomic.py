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


def file_signature(path: str | Path) -> tuple[int, int, int, int] | None:
    """``(device, inode, size, mtime_ns)`` of a file, None when it cannot be stat'ed.

    Equal signatures: the same file, unchanged (an atomic rewrite is a new inode). For
    what a batch keeps in memory of a file it read or wrote (``RunTimeline``,
    ``tracks.SidecarCache``).
    """
    try:
        st = os.stat(path)
    except OSError:
        return None
    return st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns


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
    except OSError as exc:
        tmp_path.unlink(missing_ok=True)
        if exc.filename is None or exc.filename == str(tmp_path):
            # a write's error (a full disk) names no file, or the temporary: name the target
            raise OSError(exc.errno, exc.strerror or str(exc), str(path)) from exc
        raise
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


#: The number format of every CSV the tool writes (9 significant digits: float32 exactly).
CSV_FLOAT_FORMAT = "%.9g"


def csv_text(table) -> str:
    """The CSV text of a DataFrame, as ``table.to_csv(index=False, float_format="%.9g")``.

    The same text, made faster for the tool's large tables (``tracks.csv``, the flagged
    particles, :func:`csv_bytes`).
    """
    return csv_bytes(table).decode("utf-8")


def csv_bytes(table) -> bytes:
    """:func:`csv_text` as UTF-8 bytes (what :func:`write_csv_atomic` writes).

    Integer columns (pandas' nullable ones too, a missing value empty), booleans, floats
    (``CSV_FLOAT_FORMAT``, NaN empty) and plain strings are turned into texts and codes
    (:func:`_column_texts`) and joined by a compiled kernel (:mod:`._numba_csv`), much
    faster than pandas' writer with a ``float_format`` on the large tables
    (docs/performance.md, "Issue 25"). Any other table (nullable floats or booleans,
    mixed columns, a string that needs quoting, odd column names, one column) is written
    by pandas itself, the reference. numba is a required dependency (pyproject.toml).
    """
    import numpy as np

    names = [str(n) for n in table.columns]
    columns = None
    if (
        table.columns.is_unique  # else table[name] is a DataFrame
        and len(names) >= 2  # one column: the csv module quotes an empty field ('""')
        and not any(not n or any(c in n for c in ',"\r\n') for n in names)  # quoting
    ):
        columns = [_column_texts(table[name]) for name in table.columns]
    if columns is None or any(c is None for c in columns):
        return table.to_csv(index=False, float_format=CSV_FLOAT_FORMAT).encode("utf-8")
    from ._numba_csv import assemble

    blobs, starts, codes = [], [], []
    size = texts = 0
    for blob, begin, code in columns:
        blobs.append(blob)
        starts.append(begin[:-1] + size)
        codes.append(code + texts)
        size += blob.size
        texts += begin.size - 1
    starts.append(np.array([size], dtype=np.int64))
    eol = np.frombuffer(os.linesep.encode(), dtype=np.uint8)
    body = assemble(
        np.concatenate(blobs),
        np.concatenate(starts),
        np.stack(codes).astype(np.int64, copy=False),
        eol,
    )
    return (",".join(names) + os.linesep).encode("utf-8") + body.tobytes()


def _texts(texts: list[str]):
    """Python strings as ``(blob, starts)`` of their UTF-8 bytes."""
    import numpy as np

    blob = "".join(texts).encode("utf-8")
    lengths = np.fromiter(map(len, texts), dtype=np.int64, count=len(texts))
    if len(blob) != lengths.sum():  # not all ASCII: the lengths in bytes
        lengths = np.fromiter((len(t.encode("utf-8")) for t in texts), np.int64, len(texts))
    starts = np.zeros(len(texts) + 1, dtype=np.int64)
    np.cumsum(lengths, out=starts[1:])
    return np.frombuffer(blob, dtype=np.uint8), starts


def _column_texts(column):
    """One column as ``(blob, starts, codes)``: its distinct texts and each row's text.

    None: a column pandas must write (see :func:`csv_bytes`).
    """
    import numpy as np
    import pandas as pd

    from ._numba_csv import int_texts

    n = len(column)
    missing = None
    if isinstance(column.dtype, pd.api.extensions.ExtensionDtype):
        if column.dtype.kind not in "iu":
            return None if not isinstance(column.dtype, pd.StringDtype) else _string_texts(column)
        missing = column.isna().to_numpy()
        values = column.to_numpy(dtype=column.dtype.numpy_dtype, na_value=0)
    else:
        values = column.to_numpy()
    kind = values.dtype.kind
    if kind in "iu":
        if kind == "u":
            magnitude, negative = values.astype(np.uint64), np.zeros(n, dtype=bool)
        else:
            signed = values.astype(np.int64)
            negative = signed < 0
            magnitude = signed.view(np.uint64).copy()
            magnitude[negative] = ~magnitude[negative] + np.uint64(1)  # two's complement
        blob, starts = int_texts(magnitude, negative)
        codes = np.arange(n, dtype=np.int64)
        if missing is not None and missing.any():
            starts = np.append(starts, starts[-1])  # one more text, empty
            codes[missing] = n
        return blob, starts, codes
    if kind == "b":
        blob, starts = _texts(["False", "True"])
        return blob, starts, values.astype(np.int64)
    if kind == "f":
        texts, codes = _float_texts(values)
        return (*_texts(texts), codes)
    if kind == "O":
        return _string_texts(column)
    return None


def _string_texts(column):
    """A column of plain strings (no quoting, none empty or missing); else None."""
    import numpy as np
    import pandas as pd

    codes, uniques = pd.factorize(column.to_numpy(dtype=object), use_na_sentinel=True)
    if (codes < 0).any() or not all(
        type(v) is str and v and not any(c in v for c in ',"\r\n') for v in uniques
    ):
        return None
    return (*_texts(list(uniques)), codes.astype(np.int64))


def _float_texts(values):
    """``CSV_FLOAT_FORMAT`` of each distinct float, NaN empty, and each value's text number.

    The distinct values by :func:`numpy.unique` (NaNs as one) when they are at most a
    quarter of the column and no zero is negative (``unique`` would merge -0.0, written
    ``-0``, with 0.0); else every value is formatted.
    """
    import numpy as np

    fmt = CSV_FLOAT_FORMAT
    if values.size > 256 and not np.any((values == 0) & np.signbit(values)):
        uniq, inverse = np.unique(values, return_inverse=True)
        if uniq.size <= values.size // 4:
            texts = [fmt % v if v == v else "" for v in uniq.tolist()]
            return texts, inverse.reshape(-1).astype(np.int64)
    texts = [fmt % v if v == v else "" for v in values.tolist()]
    return texts, np.arange(values.size, dtype=np.int64)


def write_csv_atomic(path: str | Path, table) -> None:
    """Write a DataFrame as CSV (:func:`csv_bytes`) atomically."""
    write_bytes_atomic(path, csv_bytes(table))
