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


#: The number format of every CSV the tool writes (9 significant digits: float32 exactly).
CSV_FLOAT_FORMAT = "%.9g"


def csv_text(table) -> str:
    """The CSV text of a DataFrame, as ``table.to_csv(index=False, float_format="%.9g")``.

    The same text, made faster for the tool's large tables (``tracks.csv``, the flagged
    particles): integer, boolean and float columns (NaN empty) and plain strings are
    formatted column by column in Python, about twice as fast as pandas' writer with a
    ``float_format``; pandas' nullable integers (``Int64``: the flagged table's breaks) too,
    a missing value empty as pandas writes it. Any other table (nullable floats or
    booleans, mixed columns, a string that needs quoting) is written by pandas itself.
    """
    import numpy as np
    import pandas as pd

    columns = []
    for name in table.columns:
        column = table[name]
        if isinstance(column.dtype, pd.api.extensions.ExtensionDtype) and column.dtype.kind in "iu":
            missing = column.isna().to_numpy()
            ints = column.to_numpy(dtype=column.dtype.numpy_dtype, na_value=0)
            text = np.array(_int_text(ints), dtype=object)
            text[missing] = ""
            columns.append(text.tolist())
            continue
        values = column.to_numpy()
        kind = values.dtype.kind
        if kind in "iu":
            columns.append(_int_text(values))
        elif kind == "b":
            columns.append(list(map(str, values.tolist())))
        elif kind == "f":
            columns.append(_float_text(values))
        elif kind == "O" and all(
            type(v) is str and v and not any(c in v for c in ',"\r\n') for v in values
        ):
            columns.append(list(values))
        else:
            return table.to_csv(index=False, float_format=CSV_FLOAT_FORMAT)
    names = [str(n) for n in table.columns]
    if len(names) < 2 or any(not n or any(c in n for c in ',"\r\n') for n in names):
        # one column: the csv module quotes an empty field ('""'); odd names: quoting
        return table.to_csv(index=False, float_format=CSV_FLOAT_FORMAT)
    lines = [",".join(names)]
    lines.extend(map(",".join, zip(*columns, strict=True)))
    return os.linesep.join(lines) + os.linesep


def _int_text(values):
    """``str`` of every integer; a column of few distinct values by a lookup of each one's.

    ``tracks.csv``'s counts (0 to the number of parts) and the tables' lengths and breaks:
    formatting each distinct value once and gathering the texts (numpy, object array) took
    1-2 ms instead of 8-17 ms for 85,524 values.
    """
    import numpy as np

    if values.size > 256:
        low = values.min()
        span = int(values.max()) - int(low)
        if span < values.size // 8:
            text = np.array([str(v) for v in range(int(low), int(low) + span + 1)], dtype=object)
            # the offsets in a type that holds them (int8's 127 - (-128) does not)
            offset = values - low if values.dtype.kind == "u" else values.astype(np.int64) - low
            return text[offset.astype(np.intp)].tolist()
    return list(map(str, values.tolist()))


def _float_text(values):
    """``CSV_FLOAT_FORMAT`` of every float, NaN empty; few distinct values formatted once.

    The distinct values by :func:`numpy.unique` (NaNs as one) when they are at most a
    quarter of the column and no zero is negative (``unique`` would merge -0.0, written
    ``-0``, with 0.0).
    """
    import numpy as np

    fmt = CSV_FLOAT_FORMAT
    if values.size > 256 and not np.any((values == 0) & np.signbit(values)):
        uniq, inverse = np.unique(values, return_inverse=True)
        if uniq.size <= values.size // 4:
            text = np.array([fmt % v if v == v else "" for v in uniq.tolist()], dtype=object)
            return text[inverse.reshape(-1)].tolist()
    return [fmt % v if v == v else "" for v in values.tolist()]


def write_csv_atomic(path: str | Path, table) -> None:
    """Write a DataFrame as CSV (:func:`csv_text`) atomically."""
    write_text_atomic(path, csv_text(table))
