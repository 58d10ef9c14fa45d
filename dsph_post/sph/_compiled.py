"""Calling compiled (numba) kernels so that a signal still stops the run cleanly.

A SIGINT or SIGTERM that arrives while a numba function runs is raised when the compiled
code next calls back into Python (numba's ``_numba_unpickle``), which turns the
``KeyboardInterrupt`` (or the pipeline's ``Terminated``) into a ``SystemError`` chained to
it; the CLI would then exit 1 with a traceback instead of saving the finished parts.
"""

from __future__ import annotations


def call(fn, *args):
    """``fn(*args)``, re-raising a signal's exception that numba wrapped in SystemError."""
    try:
        return fn(*args)
    except SystemError as exc:
        cause = exc.__cause__ or exc.__context__
        while cause is not None:
            if not isinstance(cause, Exception):  # KeyboardInterrupt, Terminated, ...
                raise cause from None
            cause = cause.__cause__ or cause.__context__
        raise
