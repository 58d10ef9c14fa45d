"""``--jobs`` workers end with their batch, however it ends (issue 13; real processes).

After ``kill -9`` (or a SIGTERM with no handler) of the main process, the workers went on
writing, then blocked, still alive 30 s later. They now get SIGTERM when their parent
dies (``PR_SET_PDEATHSIG`` on Linux; a parent check before each part elsewhere), abandon
the part (its temporary files removed) and exit.
"""

from __future__ import annotations

import ast
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from test_output_folder import CASE, ROOT, saved_so_far, slow_settings

from dsph_post.errors import InputError
from dsph_post.io.atomic import remove_stale_temporaries

#: How long the workers may outlive their parent.
GRACE = 15.0


@pytest.fixture()
def run_all(run2d: Path, tmp_path: Path) -> Path:
    """Every part of the real 2D run (about 20 s of work with two workers)."""
    dst = tmp_path / f"{CASE}_out"
    shutil.copytree(run2d / "data", dst / "data")
    shutil.copy(run2d / f"{CASE}.xml", dst)
    return dst


def children(pid: int) -> list[int]:
    """The live child processes of ``pid`` (from /proc)."""
    out = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2 :].split()
        if int(fields[1]) == pid and fields[0] != "Z":
            out.append(int(entry.name))
    return out


def alive(pid: int) -> bool:
    """True for a process that runs (a zombie waiting for its reaper has ended)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat[stat.rindex(")") + 2] != "Z"


def start_batch(args: list, cwd: Path, handler: bool = True) -> subprocess.Popen:
    """The CLI in a process of its own; ``handler=False``: SIGTERM kills it outright."""
    code = "from dsph_post.cli import main; main()"
    if not handler:  # the library used from a script that installs no SIGTERM handler
        code = (
            "import signal, sys\n"
            "from dsph_post.batch import run_pipeline\n"
            "from dsph_post.settings import Settings\n"
            "s = Settings(); s.run.jobs = 2\n"
            "run_pipeline(sys.argv[1], sys.argv[2], s)\n"
        )
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.Popen(
        [sys.executable, "-c", code, *[str(a) for a in args]],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        cwd=cwd,
    )


def wait_for_workers_and_a_part(proc: subprocess.Popen, out: Path) -> list[int]:
    end = time.monotonic() + 120
    while time.monotonic() < end:
        assert proc.poll() is None, proc.stderr.read()
        workers = children(proc.pid)
        try:
            done = saved_so_far(out)
        except (OSError, ValueError, KeyError, InputError):
            done = []
        if len(workers) >= 2 and done:
            return workers
        time.sleep(0.05)
    proc.kill()
    pytest.fail("no worker or no finished part in time")


def assert_workers_end(workers: list[int]) -> None:
    end = time.monotonic() + GRACE
    while time.monotonic() < end and any(alive(w) for w in workers):
        time.sleep(0.1)
    left = [w for w in workers if alive(w)]
    for w in left:
        os.kill(w, signal.SIGKILL)  # the test cleans up after a failure
    assert not left, f"worker(s) {left} still alive {GRACE:g} s after their parent died"


@pytest.mark.parametrize("how", ["SIGKILL", "SIGTERM without handler"])
@pytest.mark.slow
def test_workers_exit_when_their_parent_dies(run_all: Path, tmp_path: Path, how: str, monkeypatch):
    out = tmp_path / "out"
    if how == "SIGKILL":
        args = ["run", run_all, "-o", out, "-j", "2", *slow_settings(monkeypatch)]
        proc = start_batch(args, tmp_path)
    else:
        proc = start_batch([run_all, out], tmp_path, handler=False)
    try:
        workers = wait_for_workers_and_a_part(proc, out)
        proc.send_signal(signal.SIGKILL if how == "SIGKILL" else signal.SIGTERM)
        proc.wait(timeout=30)
        assert proc.returncode == -(signal.SIGKILL if how == "SIGKILL" else signal.SIGTERM)
        assert_workers_end(workers)
    finally:
        if proc.poll() is None:
            proc.kill()
    # A worker that abandons its part removes its temporary files; one stopped in the few
    # bytecodes between creating a file and guarding it (or the killed main process) may
    # leave one, which must carry a dead process's name, so the next batch removes it.
    folders = [out, out / "vtp", out / "parts"]
    left = sorted(out.rglob("*.tmp"))
    assert sorted(remove_stale_temporaries(*folders)) == left
    assert not list(out.rglob("*.tmp"))


@pytest.mark.slow
def test_the_cli_sigterm_keeps_running_parts_then_ends_the_workers(
    run_all: Path, tmp_path: Path, monkeypatch
):
    out = tmp_path / "out"
    proc = start_batch(
        ["run", run_all, "-o", out, "-j", "2", *slow_settings(monkeypatch)], tmp_path
    )
    try:
        workers = wait_for_workers_and_a_part(proc, out)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=120)
        assert proc.returncode == 143, err
        assert "interrupted (SIGTERM)" in err and "Traceback" not in err
        assert_workers_end(workers)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert not list(out.rglob("*.tmp"))


def test_a_worker_whose_stop_was_lost_in_a_finaliser_still_exits():
    """The SIGTERM of a parent's death lands in a ``__del__`` (Python prints and ignores
    its exception): the part runs on, and the worker exits at its end instead of
    returning the result to no one and waiting for a task for ever (seen once in CI: a
    worker alive 15 s after its parent's ``kill -9``)."""
    import multiprocessing

    from dsph_post.batch import executors

    def body():
        executors._WORKER.update(parent=os.getppid(), busy=False, stopping=False)

        class Finaliser:
            def __del__(self):
                executors._WORKER["parent"] = -1  # the main process "died" (ppid differs)
                executors._worker_sigterm(signal.SIGTERM, None)  # raised here, then lost

        def part():
            Finaliser()  # collected at once
            return "finished"

        executors._in_worker(part)
        os._exit(0)  # returned: the stop was lost

    proc = multiprocessing.get_context("fork").Process(target=body)
    proc.start()
    proc.join(30)
    assert proc.exitcode == 128 + signal.SIGTERM


PRELOADED = r"""
import sys

from dsph_post.batch.executors import PRELOAD, part_executor

WANTED = [*PRELOAD, "numba.np.arraymath"]  # the last: imported by numba's target set-up


def loaded():
    return [name for name in WANTED if name in sys.modules]


assert not [name for name in PRELOAD if name in sys.modules], "imported before the pool"
with part_executor("", 1) as (executor, task, _):
    print(executor.submit(task, loaded).result() == WANTED)
"""


@pytest.mark.slow
def test_forked_workers_inherit_the_kernels_modules_and_numbas_target():
    """A ``--jobs`` worker does not import the kernels' modules or set up numba's target
    on its first part (about 1.3 s of CPU a worker): the main process did before forking.

    A fresh interpreter, since this one has them all already (``warm_kernels``).
    """
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    done = subprocess.run(
        [sys.executable, "-c", PRELOADED], capture_output=True, text=True, env=env, timeout=120
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "True"


WARMED = r"""
import sys
from pathlib import Path

from dsph_post.batch.executors import Work, part_executor, warm_up
from dsph_post.io.discover import discover
from dsph_post.settings import Settings
from dsph_post.stages import plan
from dsph_post.synth.rundir import write_run
from dsph_post.synth.scenes import SCENES

KERNELS = [
    ("dsph_post.sph._numba", "cell_sort"),
    ("dsph_post.sph._numba_sums", "sequence_values"),
    ("dsph_post.sph._numba_sums", "vorticity_sum"),
    ("dsph_post.sph._numba_sums", "momentum_sum"),
    ("dsph_post.detector._numba_step", "step_block"),
    ("dsph_post.wavelets._numba_tree", "build_kd"),
    ("dsph_post.wavelets._numba_threshold", "threshold_iterations"),
    ("dsph_post.io._numba_csv", "int_texts"),
]


def loaded():
    return [bool(getattr(sys.modules[m], f).signatures) if m in sys.modules else False
            for m, f in KERNELS]


run = discover(write_run(SCENES["sloshing"](dp=0.02, parts=2), Path(sys.argv[1]), formats=("bi4",)))
work = Work(run=run, settings=Settings(), stages=plan(None), out_dir=Path(sys.argv[1]) / "out")
assert not any(loaded()), "loaded before the pool"
with part_executor("", 1, lambda: warm_up(work, run.parts[0])) as (executor, task, _):
    print(executor.submit(task, loaded).result())
print(sorted(p.name for p in Path(sys.argv[1]).iterdir()))
"""


@pytest.mark.slow
def test_forked_workers_inherit_the_kernels_loaded_by_the_warm_up(tmp_path):
    """A ``--jobs`` worker's first part does not load the kernels from numba's cache (0.2-0.35 s
    of CPU a worker): the main process ran the stages and writers on a small part first.

    A fresh interpreter, since this one has every kernel loaded already (``warm_kernels``);
    it fails with a warm-up that loads nothing, and the warm-up leaves no file behind.
    """
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    done = subprocess.run(
        [sys.executable, "-c", WARMED, str(tmp_path / "run")],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr
    inherited, files = done.stdout.strip().splitlines()
    assert inherited == str([True] * 8)
    assert "out" not in ast.literal_eval(files)  # the warm-up wrote into a temporary folder


LEAKED_LOCK = r"""
import sys

import llvmlite.binding as llvm
from llvmlite.binding import ffi

import dsph_post as dp
from dsph_post.batch import executors

# a signal's exception raised inside llvmlite's lock's __enter__ and dropped in a finaliser
# leaves the lock held by the main thread (seen as a hung serial batch)
ffi.lib._lock._lock.acquire()
write_beside = executors.write_beside


def needs_llvm(*args):  # as the writer does when it loads a kernel for the part's tables
    llvm.get_process_triple()
    return write_beside(*args)


executors.write_beside = needs_llvm
dp.run(sys.argv[1], sys.argv[2], parts="0-1", stages="vorticity")
print("finished")
"""


@pytest.mark.slow
def test_a_serial_batch_frees_llvms_lock_a_signal_left_held(tmp_path: Path):
    """The writer thread must not wait for ever for a lock the main thread leaked."""
    from llvmlite.binding import ffi

    from dsph_post.batch.executors import free_leaked_llvm_lock

    rlock = ffi.lib._lock._lock
    rlock.acquire()
    rlock.acquire()
    assert free_leaked_llvm_lock() == 2 and not rlock._is_owned()
    assert free_leaked_llvm_lock() == 0

    script = tmp_path / "leak.py"
    script.write_text(LEAKED_LOCK)
    args = [sys.executable, script, ROOT / "sample_data" / "CaseSloshing_out", tmp_path / "out"]
    try:
        proc = subprocess.run(args, capture_output=True, text=True, timeout=90, cwd=ROOT)
    except subprocess.TimeoutExpired:
        pytest.fail("the batch hung: its writer waited for llvmlite's lock")
    assert proc.returncode == 0 and "finished" in proc.stdout, proc.stderr
