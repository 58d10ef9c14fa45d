"""Calling compiled (numba) kernels so that a signal still stops the run cleanly.

A SIGINT or SIGTERM that arrives while a numba function runs is raised when the compiled
code next calls back into Python (numba's ``_numba_unpickle``), which turns the
``KeyboardInterrupt`` (or the pipeline's ``Terminated``) into a ``SystemError`` chained to
it; the CLI would then exit 1 with a traceback instead of saving the finished parts.
"""

from __future__ import annotations

import threading

#: Set while a serial batch's writer thread writes a part beside the stages
#: (``batch.executors.write_beside``): the kernels then take their serial paths (:func:`threads`).
WRITER_BUSY = threading.Event()


#: ``{"write": callable}`` once :func:`announce_compiles` registered its listener.
_ANNOUNCE: dict = {}


def announce_compiles(write) -> None:
    """Say on ``write`` (one line a call) when numba compiles a kernel, with a running count.

    The first compile writes ``compiling kernels, first run only``, then every kernel
    compiled (not the functions compiled inside it) a line as it starts, with its name, and
    one as it ends, with the seconds since the first. numba's ``numba:compile`` event fires
    only when machine code is compiled, never when it is loaded from the on-disk cache
    (``cache=True``), so a run with its kernels cached says nothing. The listener is
    registered once a process (the CLI's ``run``; forked ``--jobs`` workers inherit it); a
    later call replaces ``write``.
    """
    first = not _ANNOUNCE
    _ANNOUNCE["write"] = write
    if not first:
        return
    import time

    from numba.core import event

    lock = threading.Lock()
    local = threading.local()
    state = {"start": None, "done": 0}

    class _Announce(event.Listener):
        def on_start(self, ev):
            local.depth = getattr(local, "depth", 0) + 1
            if local.depth > 1:
                return
            with lock:
                if state["start"] is None:
                    state["start"] = time.perf_counter()
                    _ANNOUNCE["write"](
                        "compiling kernels, first run only (cached for the next runs)"
                    )
                # said as it starts: the longest compile runs for minutes on a loaded box
                _ANNOUNCE["write"](f"compiling kernel {state['done'] + 1} ({_name(ev)}) ...")

        def on_end(self, ev):
            local.depth -= 1
            if local.depth:
                return
            with lock:
                state["done"] += 1
                secs = time.perf_counter() - state["start"]
                _ANNOUNCE["write"](f"compiled kernel {state['done']} ({_name(ev)}), {secs:.0f} s")

    event.register("numba:compile", _Announce())


def _name(ev) -> str:
    """The Python name of the kernel a ``numba:compile`` event is about."""
    func = getattr(ev.data.get("dispatcher"), "py_func", None)
    return getattr(func, "__name__", "?")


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


def forksafe_layer() -> None:
    """Ask numba for its fork-safe threading layer, unless ``NUMBA_THREADING_LAYER`` chose one.

    ``forksafe`` is TBB when installed, else ``workqueue`` on Linux; numba's default
    would pick GNU OpenMP where libgomp is found (it is here), after which a forked
    process (``--jobs`` workers: ``ProcessPoolExecutor`` forks on Linux) is killed as soon
    as it enters parallel code ("fork() called from a process already using GNU OpenMP").
    The layer is chosen once a process, when numba starts its threads (the first parallel
    call, or ``numba.get_num_threads``/``set_num_threads``): a no-op after that. Called on
    importing :mod:`dsph_post.sph._numba`, by :func:`threads`, by the detector's threaded
    path and by the pipeline's workers before they set one thread.
    """
    import os

    import numba

    if "NUMBA_THREADING_LAYER" not in os.environ:
        numba.config.THREADING_LAYER = "forksafe"


def threads() -> int:
    """Threads a compiled kernel with a serial and a parallel version may use in this call.

    1 (the serial version) off the main thread: numba's thread count is per thread (a
    new thread sees the default, whatever ``numba.set_num_threads`` the main thread or a
    worker initialiser set), and the ``workqueue`` threading layer aborts the process
    when two threads enter parallel code at once (measured: SIGABRT, "Concurrent access
    has been detected"). 1 too while :data:`WRITER_BUSY`: the second core is the
    writer's, and numba splits a loop into equal shares, so the share beside the writer
    finishes last (docs/performance.md, "Why the compiled kernels are written as they
    are"). Else, on the main
    thread, numba's ``get_num_threads()``, after :func:`forksafe_layer`.
    """
    if threading.current_thread() is not threading.main_thread() or WRITER_BUSY.is_set():
        return 1
    import numba

    forksafe_layer()
    return int(numba.get_num_threads())


def one_thread() -> None:
    """Numba's kernels on one thread in the calling thread (they then take their serial path).

    For the pipeline's part workers (a ``--jobs`` worker's initialiser, each dask task): a
    worker computes one part of several at once, and numba's default, a thread per core
    in every worker, would run N x cores threads on the cores. numba's count is per
    thread: a ``--jobs`` worker runs its tasks in the thread of its initialiser, a dask
    worker in a pool thread, so each dask task sets it (cheap once numba's threads are
    started: docs/performance.md). ``set_num_threads`` starts numba's threads, so the fork-safe
    layer is asked for first (:func:`forksafe_layer`).
    """
    import numba

    forksafe_layer()
    numba.set_num_threads(1)
