"""Where a batch's parts are computed: this process, worker processes, or a dask cluster.

Each executor takes the parts to compute and hands every finished part's
:class:`~.records.PartRecord` to ``done_with`` in the main process, as soon as it has it.
On an interrupt (or a worker's error) no new part starts, the parts already running finish
and are handed over, then the error goes on.
"""

from __future__ import annotations

import logging
import os
import signal
import sys
import threading
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_COMPLETED, Executor, Future, ProcessPoolExecutor, wait
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError, SettingsError
from ..io.discover import PartEntry, RunDir
from ..settings import Settings
from ..sph._compiled import WRITER_BUSY, one_thread
from ..stages import PartContext, Stage
from ..timeline import RunTimeline
from ..tracks import add_track_arrays
from . import part as _part
from .records import PartRecord
from .track_order import TrackOrder

log = logging.getLogger(__name__)

#: A part to compute, with its input fingerprints (None: taken where it is computed).
Todo = tuple[PartEntry, dict[str, str] | None]
DoneWith = Callable[[PartRecord], None]


@dataclass
class Work:
    """What every part of a batch is computed with."""

    run: RunDir
    settings: Settings
    stages: list[Stage]
    out_dir: Path
    #: The files hashed in this batch (:func:`~.part.inputs_of`), in the main process.
    digests: dict[Path, tuple[str, str]] = field(default_factory=dict)
    #: Each part's ``.vtp`` track arrays as early as part order allows (set by the batch).
    tracks: TrackOrder | None = None
    #: Signals that came while the batch stopped on one (:func:`stop_again`), and the parts
    #: running that the second one stopped unsaved.
    signals_again: list[str] = field(default_factory=list)
    halted: int = 0


def stop_again(work: Work):
    """Signals deferred while a stopping batch keeps what is finished (their names noted).

    The batch stops on a first SIGINT / SIGTERM; the next ones must not break off what
    keeps the finished parts (the part being written, the records of the parts that
    finished), so they are held and named in the closing line instead
    (:func:`~.run.signals_deferred`).
    """
    from .run import signals_deferred

    return signals_deferred(work.signals_again)


def free_leaked_llvm_lock() -> int:
    """Release llvmlite's lock where a signal's exception left it held by this thread.

    llvmlite's lock (``llvmlite.binding.ffi.lib._lock``) acquires its reentrant lock, then
    runs numba's callbacks, which are Python code; on release it runs them before it
    releases. A SIGINT / SIGTERM whose handler raises there leaves the lock held by the
    main thread, and when that exception is dropped (raised in a finaliser, as an
    llvmlite object's ``__del__`` is) the batch goes on with it held: the writer thread,
    loading a kernel for the part's tables, then waits for it for ever, and the main
    thread for the writer (a serial batch hung in ``test_signal_moments``). Called by the
    main thread where it holds the lock legitimately never (between parts, outside any
    compiled call), so whatever it holds there is such a leak. Returns the levels released.
    """
    ffi = sys.modules.get("llvmlite.binding.ffi")
    rlock = getattr(getattr(getattr(ffi, "lib", None), "_lock", None), "_lock", None)
    released = 0
    while rlock is not None and rlock._is_owned():
        rlock.release()
        released += 1
    if released:
        log.debug("released llvmlite's lock, left held %d time(s) by a signal", released)
    return released


def run_serial(work: Work, todo: list[Todo], done_with: DoneWith) -> None:
    """Compute ``todo`` in this process, each part's files written while the next computes.

    The stages run on this (the main) thread, part after part (a part whose positions
    the part before it read for its ``movement`` is not read again:
    :meth:`RunTimeline.loaded`); a part's files (:func:`~.part.write_part`: the ``.vtp``,
    its tables and sidecar) are written on a second thread while the next part's stages
    run, which leaves the GIL to it most of the time (the compiled kernels release it,
    numpy's loops too). So at most three parts are in memory at once: the one computing,
    the one being written (its neighbour lists and other stage results already dropped)
    and the next part's frame, which the computing part's ``movement`` read. A part's
    record goes to ``done_with`` once its files are written, before the next part's are
    begun, so each ``.vtp`` gets its track arrays from the parts before it
    (``work.tracks``). On an interrupt the part being written is finished and kept, then
    the error goes on.
    """
    from concurrent.futures import ThreadPoolExecutor

    run, settings, stages, tracks = work.run, work.settings, work.stages, work.tracks
    compressor = settings.output.compressor

    def collect(future: Future) -> None:
        free_leaked_llvm_lock()  # else the writer may wait for it for ever, and this for it
        done_with(future.result())
        for n, path, values in tracks.collected():  # none: known before each part
            tracks.finished(n, add_track_arrays(path, values, compressor))

    writing: Future | None = None
    before: RunTimeline | None = None  # the last part's, which may have read this one
    with ThreadPoolExecutor(1, thread_name_prefix="dsph-post-write") as writer:
        try:
            for entry, inputs in todo:
                if inputs is None:
                    inputs = _part.inputs_of(run, entry, stages, work.digests)
                last, before = before, None
                try:  # a secondary file that cannot be merged fails this part only
                    frame = last.loaded(entry) if last is not None else None
                    ctx: PartContext | InputError = _part.process_part(
                        run, entry, settings, stages, frame
                    )
                except InputError as exc:
                    ctx = exc
                last = None  # what else it read goes (at most three parts in memory)
                if writing is not None:
                    collect(writing)
                    writing = None
                if isinstance(ctx, InputError):
                    done_with(_part.failed_record(entry, inputs, ctx))
                    continue
                ctx.results.clear()  # neighbour lists and the like: not written
                before, ctx.timeline = ctx.timeline, None
                prefix = tracks.before(entry.number)
                args = (run, entry, inputs, settings, work.out_dir, ctx, prefix)
                writing = writer.submit(write_beside, *args)
        except BaseException:
            if writing is not None:
                # the part being written is kept (done_with skips a repeat), a second signal
                # or not: its writes take a moment, and it is finished
                with stop_again(work):
                    free_leaked_llvm_lock()
                    wait([writing])
                    if writing.exception() is None:
                        collect(writing)
            raise
        if writing is not None:
            collect(writing)


def write_beside(*args) -> PartRecord:
    """:func:`~.part.write_part` on the serial batch's writer thread, the kernels serial.

    While it writes, the stages' compiled kernels take their serial paths
    (:data:`~dsph_post.sph._compiled.WRITER_BUSY`): the writer has the second core, and a
    parallel loop cut into equal shares finished with the share beside the writer
    (docs/performance.md, "Issue 25").
    """
    WRITER_BUSY.set()
    try:
        return _part.write_part(*args)
    finally:
        WRITER_BUSY.clear()


def run_in_pool(work: Work, jobs: int, todo: list[Todo], done_with: DoneWith) -> None:
    """Compute ``todo`` on ``jobs`` worker processes, or on the dask cluster of the settings.

    The executor is :func:`part_executor`; the workers write each part's own files and
    return its record. Parts are submitted in part order, ``jobs`` at a time, so a task
    that adds a finished part's track arrays (``work.tracks``; the part finished before
    the parts ahead of it) runs next, beside the other parts, not after them all.
    """
    from .run import Terminated

    tracks, compressor = work.tracks, work.settings.output.compressor

    def warm() -> None:
        warm_up(work, todo[0][0])

    with part_executor(work.settings.run.scheduler, jobs, warm) as (executor, task, stop):
        queue = list(reversed(todo))
        parts: dict[Future, int] = {}
        finishing: dict[Future, int] = {}

        def submit_parts() -> None:
            while queue and len(parts) < jobs:
                entry, inputs = queue.pop()
                prefix = tracks.before(entry.number)
                args = (work.run, entry, inputs, work.settings, work.stages, work.out_dir, prefix)
                parts[executor.submit(task, _part.compute_part, *args)] = entry.number

        try:
            submit_parts()
            while parts or finishing:
                ready, _ = wait([*parts, *finishing], return_when=FIRST_COMPLETED)
                for future in ready:
                    if future in finishing:
                        tracks.finished(finishing.pop(future), future.result())
                for future in sorted((f for f in ready if f in parts), key=parts.get):
                    collect(future, done_with)
                    del parts[future]
                for n, path, values in tracks.collected():
                    future = executor.submit(task, add_track_arrays, path, values, compressor)
                    finishing[future] = n
                submit_parts()
        except BaseException:
            futures = [*parts, *finishing]
            try:
                stop(futures)
                wait(futures)  # parts already running finish and are kept
            except (KeyboardInterrupt, Terminated):
                # a second signal (Ctrl-C twice): the running parts are stopped now, not
                # waited for; the finished ones are kept all the same
                work.signals_again.append(
                    "SIGINT" if isinstance(sys.exc_info()[1], KeyboardInterrupt) else "SIGTERM"
                )
                with stop_again(work):
                    running = [f for f in parts if not f.done()]
                    if stop(futures, now=True):
                        work.halted = len(running)
                    wait(futures)
            with stop_again(work):
                for future in futures:
                    if future.done() and not future.cancelled() and future.exception() is None:
                        if future in finishing:
                            tracks.finished(finishing[future], future.result())
                        else:
                            collect_stopping(future, done_with)
            raise


def collect_stopping(future: Future, done_with: DoneWith) -> None:
    """:func:`collect` as the batch stops on a signal: the signal raised again is dropped.

    ``done_with`` records the part, then raises the exception of a signal whose handler
    ran (:func:`~.run.raise_pending`: one lost in a finaliser stops the batch there); as
    the batch stops on that very signal, it came after the part was saved, and stopped
    the collecting of the parts after it: a part that had finished in a worker was lost,
    and 1 of 3 parts were saved of a -j 2 batch stopped after its first ``.vtp``
    (docs/reliability.md, issue 27). ``done_with`` skips a part collected already.
    """
    from .run import Terminated

    try:
        collect(future, done_with)
    except (KeyboardInterrupt, Terminated):
        pass  # the part is recorded; the batch's own exception goes on


def collect(future: Future, done_with: DoneWith) -> None:
    """Hand a finished task's record to ``done_with`` (None: a part the batch stopped)."""
    record = future.result()
    if record is not None:  # None: a part the batch stopped before it began (dask)
        done_with(record)


#: The message when ``--scheduler`` is given without dask installed.
DISTRIBUTED_MISSING = (
    "--scheduler needs dask.distributed, an optional dependency: "
    "pip install 'dsph-post[distributed]'"
)


def require_distributed() -> None:
    """Raise :class:`SettingsError` unless ``distributed`` can be imported (not importing it)."""
    from importlib.util import find_spec

    if find_spec("distributed") is None:
        raise SettingsError(DISTRIBUTED_MISSING)


@contextmanager
def part_executor(
    scheduler: str, jobs: int, warm: Callable[[], None] | None = None
) -> Iterator[tuple[Executor, Callable, Callable]]:
    """The executor the parts of a batch run on: ``(executor, task, stop)``.

    ``executor`` is a :class:`concurrent.futures.Executor`; each part is
    ``executor.submit(task, compute_part, run, entry, inputs, settings, stages, out_dir)``,
    whose result is the part's record or None for a part not begun; ``stop(futures)`` on
    an interrupt lets no further task begin (running ones finish); ``stop(futures,
    now=True)``, on a second signal, also stops the running ones where it can (the pool's
    workers are killed; True then; a dask task runs on). The tasks run numba's
    kernels on one thread each (:func:`~dsph_post.sph._compiled.one_thread`; on any dask
    cluster too): the parts are the parallelism, and N workers of a thread per core each
    would oversubscribe the cores. Leaving the context shuts the executor down: the pool's
    processes end, a dask client is closed, and a ``local`` cluster with it.

    Parameters
    ----------
    scheduler : str
        ``""``: ``jobs`` worker processes of this machine (``ProcessPoolExecutor``).
        ``"local"``: a dask ``LocalCluster`` on loopback (``jobs`` worker processes, one
        thread each). Else a dask scheduler's address (``tcp://host:8786``); its workers
        must see the run directory and the output folder at the same paths.
    jobs : int
        Worker processes (ignored for a scheduler's address: its workers decide).
    warm : callable, optional
        Run before forking the workers (:func:`preload`): what loads the kernels the
        parts need (:func:`warm_up`), so that every worker inherits them.
    """
    if scheduler:
        with _dask_executor(scheduler, jobs) as on_cluster:
            yield on_cluster
        return
    import multiprocessing

    # A forked worker's parent is this process; a spawned or forkserver one's is its own
    # parent, which it records at start (0).
    forked = multiprocessing.get_start_method() == "fork"
    parent = os.getpid() if forked else 0
    if forked:
        preload(warm)
    pool = ProcessPoolExecutor(max_workers=jobs, initializer=_worker_init, initargs=(parent,))

    def stop(futures: list[Future], now: bool = False) -> bool:
        for future in futures:
            future.cancel()  # only those not yet running are cancelled
        if now:  # the running ones too: their workers killed (they leave SIGTERM to us)
            for process in list(getattr(pool, "_processes", {}).values()):
                process.kill()
        return now

    try:
        yield pool, _in_worker, stop
    finally:
        pool.shutdown(wait=True)


# -- the process pool's workers ------------------------------------------------------------

#: What a part's stages and writer import where they are used (the compiled kernels'
#: modules, which import numba; scipy's functions; the .vtp compressor): :func:`preload`.
PRELOAD = (
    "dsph_post.sph._numba",
    "dsph_post.sph._numba_sums",
    "dsph_post.detector._numba_step",
    "dsph_post.wavelets._numba_tree",
    "dsph_post.wavelets.lifting",
    "dsph_post.wavelets._numba_threshold",
    "dsph_post.io._numba_csv",
    "lz4.block",
)


def preload(warm: Callable[[], None] | None = None) -> None:
    """Import :data:`PRELOAD`, set up numba's CPU target and run ``warm``, before the fork.

    Each forked worker then inherits them instead of paying for them on its first part:
    about 1.3 s of CPU a worker, of which 0.9 s is numba's target set-up (its first
    compile or cache load in a process: ``target_context.refresh``) and 0.4 s the imports,
    and then loading its kernels from the cache, which ``warm`` (a batch's
    :func:`warm_up`) does here: a worker's first tank part 0.28-0.30 -> 0.17 s of CPU, for
    0.14 s here (docs/performance.md, "Workers"). This process pays them
    once, as a serial batch does. A module that cannot be imported is left to the worker,
    which then reports the error on its part.
    """
    import importlib

    for name in PRELOAD:
        try:
            importlib.import_module(name)
        except ImportError:  # pragma: no cover - the worker's own import names it
            continue
    from numba.core.registry import cpu_target

    cpu_target.target_context.refresh()
    if warm is not None:
        # on a thread: the kernels take their serial paths there (_compiled.threads), so
        # numba's thread pool is not started in the process about to fork
        thread = threading.Thread(target=warm, name="dsph-post-warm-up")
        thread.start()
        thread.join()


#: The warm-up part: the particles within this many h of the first fluid particle.
WARM_RADIUS = 4.0


def warm_up(work: Work, entry: PartEntry) -> None:
    """Load the compiled kernels of a batch's parts in this process, on a small part.

    The stages and the part's writers run on the particles of ``entry`` (the first part to
    compute) within :data:`WARM_RADIUS` h of its first fluid particle, its next part the
    same particles 0.1 s later, written into a temporary folder: every kernel they call
    is loaded (or compiled, announced as in a serial batch) with the argument types of
    the real parts, and the forked workers inherit the loaded kernels. A kernel the small
    part does not reach is loaded by the worker that needs it, as before. Nothing of it
    is kept; a failure is left to the part itself (its worker reports it), so it is only
    logged here.
    """
    import dataclasses
    import tempfile

    from ..stages import run_stages
    from ..timeline import FramesTimeline

    try:
        frame = work.run.load(entry)
        fluid = np.flatnonzero(frame.fluid)
        if fluid.size == 0:
            return
        d = frame.pos - frame.pos[fluid[0]]
        keep = np.einsum("ij,ij->i", d, d) <= (WARM_RADIUS * work.run.constants.h) ** 2
        # a run's first part is often at rest: a seeded stir gives the vorticity the
        # coherent threshold iterates on (a field of zeros returns before its kernel)
        stir = np.random.default_rng(0).normal(0.0, 0.01, (int(keep.sum()), 3))
        small = dataclasses.replace(
            frame,
            **{k: getattr(frame, k)[keep] for k in ("idp", "pos", "rho", "press", "mass")},
            vel=frame.vel[keep] + stir,
            ptype=frame.ptype[keep],
            mk=None if frame.mk is None else frame.mk[keep],
            extra={k: v[keep] for k, v in frame.extra.items()},
            notes=[],
        )
        later = dataclasses.replace(small, time=small.time + 0.1, notes=[])
        ctx = PartContext(
            frame=small,
            constants=work.run.constants,
            settings=work.settings,
            timeline=FramesTimeline([small, later], 0),
        )
        run_stages(ctx, work.stages)
        ctx.results.clear()
        ctx.timeline = None
        with tempfile.TemporaryDirectory(prefix="dsph-post-warm-") as tmp:
            _part.write_part(work.run, entry, {}, work.settings, Path(tmp), ctx)
    except Exception as exc:  # the part's own worker meets and reports it
        log.debug("warm-up on part %s: %s", entry.number, exc)


#: In a worker: the batch's main process, whether a part is being computed, and whether
#: the worker was told to stop (by a SIGTERM while it was).
_WORKER = {"parent": 0, "busy": False, "stopping": False}


class _ParentGone(BaseException):
    """Raised in a worker told to stop (its main process died): the part is abandoned."""


def _worker_sigterm(signum, frame) -> None:
    """Worker SIGTERM: exit if the main process died (the kernel's signal), else nothing.

    Sent by the kernel when the main process dies (``PR_SET_PDEATHSIG``): a part being
    computed is abandoned by an exception, so its temporary files are removed; an idle
    worker exits at once. While the main process lives, a SIGTERM came to the whole
    process group (``kill -TERM -PGID``, a job scheduler's stop) or to this worker alone,
    and the batch is the main process's to stop: on its own SIGTERM it lets the parts
    running here finish and be kept, then ends the workers. A worker that quit on the
    group's SIGTERM lost its part: "0 of 3 parts saved" (docs/reliability.md, issue 27).
    """
    if os.getppid() == _WORKER["parent"]:
        return
    if _WORKER["busy"]:
        # Should the exception be lost (raised in a finaliser, ``__del__``, whose
        # exceptions Python prints and ignores), the part's end exits all the same
        # (_in_worker), rather than the worker waiting for a task from no one.
        _WORKER["stopping"] = True
        raise _ParentGone()
    os._exit(128 + signal.SIGTERM)


def _worker_init(parent: int) -> None:
    """Worker initialiser: SIGINT / SIGTERM are the main process's; die with it; one thread.

    ``parent`` is the main process's PID (0: the parent this worker has at start).

    Ctrl-C reaches the whole process group, so workers ignore SIGINT; a SIGTERM to the
    group too, while the main process lives (:func:`_worker_sigterm`). On Linux the kernel
    sends SIGTERM to the worker when its parent dies (``prctl(PR_SET_PDEATHSIG)``): after a
    ``kill -9`` of the batch its workers stopped writing and blocked, but lived on.
    """
    _WORKER["parent"] = parent or os.getppid()
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _worker_sigterm)
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(1, int(signal.SIGTERM), 0, 0, 0)  # PR_SET_PDEATHSIG = 1
        except (OSError, AttributeError):  # pragma: no cover - no prctl: the check below
            pass
    if os.getppid() != _WORKER["parent"]:  # the parent died before prctl
        _worker_sigterm(signal.SIGTERM, None)
    one_thread()


def _in_worker(fn: Callable, *args) -> Any:
    """``fn(*args)`` (:func:`~.part.compute_part`) in a worker; exits if the main process died."""
    if os.getppid() != _WORKER["parent"]:  # where no PR_SET_PDEATHSIG exists
        os._exit(128 + signal.SIGTERM)
    try:
        _WORKER["busy"] = True
        try:
            return fn(*args)
        finally:
            _WORKER["busy"] = False
            if _WORKER["stopping"]:  # told to stop, the exception lost on the way
                os._exit(128 + signal.SIGTERM)
    except _ParentGone:
        os._exit(128 + signal.SIGTERM)


# -- dask ------------------------------------------------------------------------------------


@contextmanager
def _dask_executor(scheduler: str, jobs: int) -> Iterator[tuple[Executor, Callable, Callable]]:
    """:func:`part_executor` on a dask.distributed cluster (imported here: optional)."""
    import functools
    import uuid

    try:
        import distributed
    except ImportError as exc:
        raise SettingsError(DISTRIBUTED_MISSING) from exc
    cluster = None
    try:
        if scheduler == "local":
            cluster = _local_cluster(distributed, jobs)
            client = distributed.Client(cluster)
            client.run(_local_worker_init)
        else:
            # connect timeout: dask's distributed.comm.timeouts.connect (30 s by default)
            client = distributed.Client(scheduler)
    except BaseException as exc:
        if cluster is not None:
            cluster.close()
        if not isinstance(exc, OSError | TimeoutError | ValueError):
            raise  # Ctrl-C while the cluster starts
        if scheduler == "local":
            where = "could not start a local dask cluster"
        else:
            where = f"cannot reach the dask scheduler at {scheduler}"
        raise SettingsError(
            f"--scheduler {scheduler}: {where}: {exc}. Start one with `dask scheduler` and "
            "`dask worker tcp://HOST:8786` (docs/performance.md), or use --scheduler local"
        ) from exc
    # Set on an interrupt: a part that has not begun returns None at once, a running one
    # finishes (a running dask task cannot be cancelled: it would write on unseen).
    stopped = distributed.Event(f"dsph-post-stop-{uuid.uuid4().hex}", client=client)
    task = functools.partial(_on_cluster, stopped.name)
    try:
        # a running dask task is not stopped by a second signal either (returns False)
        yield client.get_executor(pure=False), task, lambda futures, now=False: stopped.set()
    except distributed.KilledWorker as exc:  # a part whose workers died (memory?) 3 times
        raise SettingsError(
            f"--scheduler {scheduler}: {exc} (a worker's memory limit, dask worker "
            "--memory-limit, may be below what a part needs: docs/performance.md)"
        ) from exc
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def _local_cluster(distributed, jobs: int):
    """A dask ``LocalCluster`` of ``jobs`` worker processes, one thread each, on loopback.

    Its workers get no ``MALLOC_TRIM_THRESHOLD_`` (dask's default 65536 for the processes
    its nannies spawn): with it glibc's allocator no longer raises its mmap threshold, and
    every large temporary array is fresh pages (docs/performance.md, "dask"). The nannies
    set their workers' variables in this process's environment too; it is put back once
    the workers have started.
    """
    import dask

    environ = dict(os.environ)
    try:
        with dask.config.set({"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None}):
            return distributed.LocalCluster(
                n_workers=jobs,
                threads_per_worker=1,
                processes=True,
                host="127.0.0.1",
                dashboard_address="127.0.0.1:0",  # HTTP server on a free loopback port
                memory_limit=0,  # the neighbour budget bounds a part (docs/performance.md)
                silence_logs=logging.ERROR,  # not "worker still alive, killing" at the end
            )
    finally:
        for key in set(os.environ) - set(environ):
            del os.environ[key]
        os.environ.update(environ)


def _local_worker_init() -> None:
    """On each worker of a ``local`` cluster: SIGINT / SIGTERM are the main process's.

    As for ``--jobs`` (:func:`_worker_init`): Ctrl-C or a SIGTERM to the whole process
    group stops the batch in the main process, which lets the running parts finish; a
    worker that died of the group's SIGTERM lost its part (0 of 3 parts saved). A worker
    whose parent is gone still dies of a SIGTERM (:func:`_local_worker_sigterm`).
    """
    _WORKER["parent"] = os.getppid()
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _local_worker_sigterm)


def _local_worker_sigterm(signum, frame) -> None:
    """A ``local`` cluster worker's SIGTERM: nothing while its parent lives, else death."""
    if os.getppid() == _WORKER["parent"]:
        return
    signal.signal(signum, signal.SIG_DFL)
    os.kill(os.getpid(), signum)


def _on_cluster(stopped: str, fn: Callable, *args) -> Any:
    """``fn(*args)`` (:func:`~.part.compute_part`) on a dask worker; None: the batch had stopped."""
    from distributed import Event

    if Event(stopped).is_set():
        return None
    one_thread()  # here, not in _local_worker_init: numba's count is per thread
    return fn(*args)
