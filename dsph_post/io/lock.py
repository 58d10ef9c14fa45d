"""One run at a time in an output folder: the lock file ``OUT/.dsph-post.lock``.

Two batches writing into one folder at once mixed their results (each exited 0, and the
manifest described neither), so :func:`lock_folder` lets one batch hold a folder at a time.

The lock is an advisory ``flock`` on ``OUT/.dsph-post.lock``, which holds its owner's PID,
host and start time (JSON) for the message a second batch gets. The kernel releases a
``flock`` when its holder dies, however it dies (``kill -9`` included), so a lock file
left by a dead batch is *stale*: the next batch takes it over and says so (its note).
Where ``flock`` is unavailable (no ``fcntl``, a file system without locks), the file's
PID decides: a lock of a process still alive on this host is held, any other is stale.

The owner removes the file when it releases the lock (while still holding it; a batch
that opened the old file meanwhile sees it was removed and tries again).

The lock file is opened without following a symbolic link (``O_NOFOLLOW``): a lock path
that is a link, a folder or any other non-regular file is refused with a message, and
nothing it points to is opened, written or created (a followed link once had its target
overwritten).
"""

from __future__ import annotations

import errno
import json
import os
import socket
import stat
import time
from dataclasses import dataclass
from pathlib import Path

from ..errors import SettingsError

#: The lock file's name in the output folder.
LOCK_NAME = ".dsph-post.lock"

try:
    import fcntl
except ImportError:  # pragma: no cover - not on Linux
    fcntl = None


@dataclass
class FolderLock:
    """A held output-folder lock.

    Attributes
    ----------
    path : Path
        The lock file.
    note : str
        ``""``, or one sentence naming the dead batch whose stale lock was taken over.
    """

    path: Path
    fd: int
    note: str = ""

    def release(self) -> None:
        """Remove the lock file and release the lock (idempotent)."""
        if self.fd < 0:
            return
        try:
            if _same_file(self.path, self.fd):
                self.path.unlink()
        finally:
            os.close(self.fd)  # releases the flock
            self.fd = -1


def pid_alive(pid: int) -> bool:
    """True when a process ``pid`` exists on this host (signal 0 reaches it or is refused)."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def owner_text(owner: dict) -> str:
    """``PID 123 on host h, since 2026-12-15 05:31:02 UTC`` (what is known of it)."""
    pid = owner.get("pid", "?")
    host = owner.get("host", "?")
    text = f"PID {pid} on host {host}"
    if owner.get("started"):
        text += f", since {owner['started']}"
    return text


def _same_file(path: Path, fd: int) -> bool:
    try:
        return os.lstat(path).st_ino == os.fstat(fd).st_ino
    except FileNotFoundError:
        return False


def _read_owner(fd: int) -> dict:
    try:
        data = os.pread(fd, 4096, 0)
        owner = json.loads(data.decode("utf-8"))
    except (OSError, UnicodeDecodeError, ValueError):
        return {}
    return owner if isinstance(owner, dict) else {}


def _held_by_other(fd: int, owner: dict) -> bool:
    """Tell, without ``flock``, whether the lock file names a live process (on this host)."""
    if not owner:
        return False
    if owner.get("host") != socket.gethostname():
        return True  # cannot tell: another host's batch is taken as alive
    pid = owner.get("pid")
    return isinstance(pid, int) and pid != os.getpid() and pid_alive(pid)


def _try_flock(fd: int) -> bool | None:
    """True: locked; False: another holder; None: locking not supported here."""
    if fcntl is None:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return False
    except OSError as exc:
        if exc.errno in (errno.EAGAIN, errno.EACCES):
            return False
        return None  # ENOLCK, EOPNOTSUPP...: the file system has no locks
    return True


def _not_ours(folder: Path, path: Path, what: str) -> SettingsError:
    return SettingsError(
        f"output folder {folder}: its lock file {path} is {what}, which dsph-post does not "
        "follow or replace: remove it (or choose another -o folder)"
    )


def _open_lock_file(folder: Path, path: Path) -> int:
    """Open (or create) the lock file itself, never what a symbolic link names."""
    nofollow = getattr(os, "O_NOFOLLOW", 0)
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | nofollow | os.O_NONBLOCK, 0o666)
    except OSError as exc:
        if os.path.islink(path):
            raise _not_ours(folder, path, f"a symbolic link (to {os.readlink(path)})") from exc
        if os.path.lexists(path) and not os.path.isfile(path):
            raise _not_ours(folder, path, "not a regular file") from exc
        raise SettingsError(
            f"output folder {folder}: cannot open its lock file {path}: {exc.strerror or exc}"
        ) from exc
    if not stat.S_ISREG(os.fstat(fd).st_mode):  # a FIFO or a device: opened, never written
        os.close(fd)
        raise _not_ours(folder, path, "not a regular file")
    os.set_blocking(fd, True)
    return fd


def lock_folder(folder: str | Path) -> FolderLock:
    """Take the output folder's lock, or refuse: one batch writes into a folder at a time.

    Parameters
    ----------
    folder : str or Path
        The output folder (it must exist).

    Returns
    -------
    FolderLock
        Release it with :meth:`FolderLock.release` when the batch ends. Its ``note`` names
        the dead batch whose stale lock was taken over, if any.

    Raises
    ------
    SettingsError
        Another batch holds the folder (the message names the folder and its PID).
    """
    folder = Path(folder)
    path = folder / LOCK_NAME
    for _ in range(100):  # a retry only when the owner removed the file meanwhile
        fd = _open_lock_file(folder, path)
        locked = _try_flock(fd)
        owner = _read_owner(fd)
        if locked is False or (locked is None and _held_by_other(fd, owner)):
            if not owner:  # the owner has created the file but not written it yet
                time.sleep(0.2)
                owner = _read_owner(fd)
            os.close(fd)
            raise SettingsError(
                f"output folder {folder} is in use by another dsph-post run "
                f"({owner_text(owner)}): wait for it to end or choose another -o folder"
            )
        if not _same_file(path, fd):
            os.close(fd)
            continue
        break
    else:  # pragma: no cover - a folder whose lock file keeps vanishing
        raise SettingsError(f"output folder {folder}: cannot take its lock {path}")
    note = ""
    if owner:
        note = (
            f"output folder {folder}: took over the stale lock of a dsph-post run that ended "
            f"without releasing it ({owner_text(owner)}; killed?)"
        )
    mine = {
        "pid": os.getpid(),
        "host": socket.gethostname(),
        "started": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()),
    }
    data = json.dumps(mine).encode("utf-8")
    os.ftruncate(fd, 0)
    os.pwrite(fd, data, 0)
    return FolderLock(path, fd, note)
