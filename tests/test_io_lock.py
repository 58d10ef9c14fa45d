"""One batch at a time in an output folder (issue 13): the lock file, with real processes.

Two batches with different settings started into one folder both exited 0 and, in 3 of 7
trials, left parts holding the other's results. Now the second is refused (exit 2, one
line naming the folder and the first one's PID), and a lock left by a killed batch is
taken over with a note.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from test_output_folder import (
    CASE,
    N_SLOW,
    assert_consistent,
    invoke,
    manifest_done,
    slow_settings,
    start,
    wait_for_a_done_part,
)

from dsph_post.cli import EXIT_BAD_INPUT
from dsph_post.errors import SettingsError
from dsph_post.io.atomic import remove_stale_temporaries
from dsph_post.io.lock import LOCK_NAME, lock_folder


def dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait(timeout=30)
    return proc.pid


def test_the_lock_is_exclusive_and_released(tmp_path: Path):
    first = lock_folder(tmp_path)
    owner = json.loads((tmp_path / LOCK_NAME).read_text())
    assert owner["pid"] == os.getpid() and owner["host"] == socket.gethostname()
    assert first.note == ""
    with pytest.raises(SettingsError) as err:
        lock_folder(tmp_path)
    msg = str(err.value)
    assert str(tmp_path) in msg and f"PID {os.getpid()}" in msg and "\n" not in msg
    first.release()
    first.release()  # idempotent
    assert not (tmp_path / LOCK_NAME).exists()
    again = lock_folder(tmp_path)
    assert again.note == ""
    again.release()


@pytest.fixture()
def run12(run2d: Path, tmp_path: Path) -> Path:
    """Parts 0-11 of the real 2D run (a few seconds of work)."""
    dst = tmp_path / f"{CASE}_out"
    (dst / "data").mkdir(parents=True)
    shutil.copy(run2d / f"{CASE}.xml", dst)
    for k in range(N_SLOW):
        shutil.copy(run2d / "data" / f"Part_{k:04d}.bi4", dst / "data")
    return dst


@pytest.fixture()
def run_all(run2d: Path, tmp_path: Path) -> Path:
    """Every part of the real 2D run (about 20 s of work): the second batch starts in it."""
    dst = tmp_path / f"{CASE}_out"
    shutil.copytree(run2d / "data", dst / "data")
    shutil.copy(run2d / f"{CASE}.xml", dst)
    return dst


def wait_for_the_lock(proc: subprocess.Popen, out: Path, timeout: float = 120) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        assert proc.poll() is None, "the batch ended before it took the lock"
        if (out / LOCK_NAME).is_file() and (out / LOCK_NAME).stat().st_size:
            return
        time.sleep(0.02)
    proc.kill()
    pytest.fail("the batch took no lock in time")


@pytest.mark.slow
def test_a_second_batch_is_refused_while_the_first_runs(run_all: Path, tmp_path: Path, monkeypatch):
    out = tmp_path / "out"
    q05 = tmp_path / "q05.toml"
    q05.write_text("[discontinuities]\nq = 0.05\n")
    first = start(["run", run_all, "-o", out, *slow_settings(monkeypatch)], tmp_path)
    try:
        wait_for_the_lock(first, out)
        t0 = time.monotonic()
        second = start(["run", run_all, "-o", out, "--settings", q05], tmp_path)
        _, err = second.communicate(timeout=120)
        assert second.returncode == EXIT_BAD_INPUT, err
        lines = [line for line in err.splitlines() if line.strip()]
        assert len(lines) == 1, err
        assert f"output folder {out} is in use by another dsph-post run" in lines[0]
        assert f"PID {first.pid} on host {socket.gethostname()}" in lines[0]
        assert time.monotonic() - t0 < 60
        assert first.poll() is None, "the first batch ended before the second was refused"
        _, err = first.communicate(timeout=300)
    finally:
        if first.poll() is None:
            first.kill()
    assert first.returncode == 0, err
    assert_consistent(out, sorted(int(p.stem[-4:]) for p in (run_all / "data").glob("Part_0*")))
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["settings"]["discontinuities"]["q"] == 0.025  # the first one's only
    assert not (out / LOCK_NAME).exists()


@pytest.mark.slow
def test_a_killed_batch_leaves_a_stale_lock_that_is_taken_over(
    run12: Path, tmp_path: Path, monkeypatch
):
    out = tmp_path / "out"
    proc = start(["run", run12, "-o", out, *slow_settings(monkeypatch)], tmp_path)
    try:
        wait_for_a_done_part(proc, out)
        proc.kill()
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert (out / LOCK_NAME).exists()
    # what a write killed half-way leaves: removed; another host's: left alone
    stale = out / "vtp" / f".x.vtp.~{proc.pid}@{socket.gethostname()}~abc123.tmp"
    stale.write_bytes(b"half")
    other = out / f".summary.csv.~{proc.pid}@another-host~abc123.tmp"
    other.write_bytes(b"half")
    res = invoke("run", run12, "-o", out, *slow_settings(monkeypatch))
    assert res.exit_code == 0, res.output
    assert "took over the stale lock of a dsph-post run" in res.output
    assert f"PID {proc.pid} on host {socket.gethostname()}" in res.output
    assert_consistent(out, list(range(N_SLOW)))
    assert not stale.exists() and other.exists()
    assert [p.name for p in out.rglob("*.tmp")] == [other.name]
    assert not (out / LOCK_NAME).exists()


def test_stale_temporaries_only_of_dead_processes(tmp_path: Path):
    host = socket.gethostname()
    gone, alive = dead_pid(), os.getppid()
    names = {
        f".a.vtp.~{gone}@{host}~k2j_9.tmp": False,  # removed
        f".a.vtp.~{alive}@{host}~k2j_9.tmp": True,  # its process runs
        f".a.vtp.~{gone}@elsewhere~k2j_9.tmp": True,  # another host's
        ".a.vtp.k2j_9.tmp": True,  # not an atomic_path name
        "a.vtp": True,
    }
    for name in names:
        (tmp_path / name).write_bytes(b"x")
    removed = remove_stale_temporaries(tmp_path, tmp_path / "missing")
    assert [p.name for p in removed] == [n for n, keep in names.items() if not keep]
    assert {p.name for p in tmp_path.iterdir()} == {n for n, keep in names.items() if keep}


def test_a_sigterm_run_releases_the_lock(run12: Path, tmp_path: Path, monkeypatch):
    out = tmp_path / "out"
    proc = start(["run", run12, "-o", out, *slow_settings(monkeypatch)], tmp_path)
    try:
        wait_for_a_done_part(proc, out)
        proc.send_signal(signal.SIGTERM)
        proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert not (out / LOCK_NAME).exists()
    assert 1 <= len(manifest_done(out)) < N_SLOW


def test_a_lock_file_that_is_a_symlink_is_refused_and_its_target_kept(tmp_path: Path):
    """Issue 27, defect 11: a symlinked lock file was followed and its target overwritten."""
    out = tmp_path / "out"
    out.mkdir()
    target = tmp_path / "precious.txt"
    target.write_text("a user's notes\n")
    (out / LOCK_NAME).symlink_to(target)
    with pytest.raises(SettingsError) as err:
        lock_folder(out)
    message = str(err.value)
    assert str(out / LOCK_NAME) in message and "symbolic link" in message
    assert target.read_text() == "a user's notes\n"
    assert (out / LOCK_NAME).is_symlink()  # not the tool's file: left as it was


def test_a_dangling_symlink_lock_creates_nothing(tmp_path: Path):
    out = tmp_path / "out"
    out.mkdir()
    target = tmp_path / "elsewhere.json"
    (out / LOCK_NAME).symlink_to(target)
    with pytest.raises(SettingsError, match="symbolic link"):
        lock_folder(out)
    assert not target.exists()


def test_a_lock_path_that_is_a_folder_is_refused_with_a_message(tmp_path: Path):
    out = tmp_path / "out"
    (out / LOCK_NAME).mkdir(parents=True)
    with pytest.raises(SettingsError, match="not a regular file"):
        lock_folder(out)
