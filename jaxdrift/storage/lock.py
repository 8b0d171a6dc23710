"""One study at a time in an output folder: a lock file that names its holder.

The lock is an ``flock`` on ``<output>/.study.lock``, which the kernel drops when its
holder dies however it dies (kill -9 included), so a lock left behind is recognised as
stale without guessing. The file holds the holder's pid, host and start time, for the
message that refuses a second study. Where the file system has no ``flock``, the recorded
pid decides: a lock of this host whose process is gone is stale; one of another host is
honoured (it cannot be checked from here) and the message says which file to delete.

The lock file is bookkeeping of the study's own run, not a result, so it is written here
rather than through :mod:`jaxdrift.storage.store`; it is written in place (its inode is
what the ``flock`` holds), so it is opened without following a link (``O_NOFOLLOW``) and
used only when it is a plain file of this user with no other name (a hard link). Were the
output folder another user's, or writable by others, they could plant such a link and
make the study overwrite a file of yours: such a folder is refused, as the caches' are
(:func:`jaxdrift.storage.cache.check_output_folder`).
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import socket
import stat
import time
from pathlib import Path

from jaxdrift.storage.cache import check_output_folder

LOCK_NAME = ".study.lock"


class FolderInUse(ValueError):
    """The output folder is held by another study (the message names its pid and host), or
    its lock file is not one the engine may write (a link, a file of another user)."""


def _describe(holder: dict) -> str:
    since = holder.get("started")
    when = time.strftime(" since %Y-%m-%d %H:%M:%S", time.localtime(since)) if since else ""
    return f"pid {holder.get('pid', '?')} on host {holder.get('host', '?')}{when}"


def _read(fd: int) -> dict:
    try:
        data = json.loads(os.pread(fd, 4096, 0) or b"{}")
    except ValueError:
        return {}
    return data if isinstance(data, dict) else {}


def _alive_here(holder: dict) -> bool:
    """False only for a holder on this host whose process no longer exists."""
    if holder.get("host") != socket.gethostname():
        return True
    try:
        os.kill(int(holder.get("pid", -1)), 0)
    except ProcessLookupError:
        return False
    except (PermissionError, ValueError, OverflowError):
        return True
    return True


class FolderLock:
    """A held study lock; :meth:`release` (or leaving the ``with`` block) gives it up."""

    def __init__(self, path: Path, fd: int):
        self.path, self.fd = path, fd

    def release(self) -> None:
        if self.fd < 0:
            return
        # Unlinked while still locked, so no one can lock this inode after we let go and
        # believe they hold the folder while a newcomer creates a fresh lock file.
        self.path.unlink(missing_ok=True)
        os.close(self.fd)
        self.fd = -1

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.release()


def _not_a_lock(path: Path, fd: int) -> str | None:
    """Why the file open at ``fd`` must not be written as the lock, or None."""
    st = os.fstat(fd)
    if not stat.S_ISREG(st.st_mode):
        return "is not a plain file"
    if st.st_uid != os.geteuid():
        return f"belongs to uid {st.st_uid}, not to this user (uid {os.geteuid()})"
    if st.st_nlink > 1:
        return f"has {st.st_nlink - 1} other names (hard links): writing it would change them"
    return None


def acquire(folder: str | Path, log=print) -> FolderLock:
    """Take the lock of ``folder``, or raise :class:`FolderInUse` (held, or a lock file that
    is a link or not this user's), or :class:`~jaxdrift.storage.cache.CacheDirError` (a
    ``ValueError``: a folder another user could change)."""
    folder = Path(folder)
    path = folder / LOCK_NAME
    check_output_folder(folder)
    while True:
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC, 0o644)
        except IsADirectoryError:
            raise FolderInUse(
                f"{str(path)!r} is a folder, not the study's lock file; remove it and run again"
            ) from None
        except OSError as err:
            if err.errno != errno.ELOOP:
                raise
            raise FolderInUse(
                f"{str(path)!r} is a symbolic link, not the study's lock file "
                "(a study never writes through one); remove it and run "
                "again"
            ) from None
        problem = _not_a_lock(path, fd)
        if problem:
            os.close(fd)
            raise FolderInUse(
                f"{str(path)!r} {problem}; it is not the study's lock file: remove it and run again"
            )
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _read(fd)
            os.close(fd)
            raise FolderInUse(
                f"output {str(folder)!r} is in use by another study ({_describe(holder)}); "
                "wait until it ends, or choose another 'output'"
            ) from None
        except OSError as err:
            if err.errno not in (errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOSYS):
                os.close(fd)
                raise
            holder = _read(fd)  # no flock here: the recorded pid decides
            if holder and _alive_here(holder) and holder.get("pid") != os.getpid():
                os.close(fd)
                raise FolderInUse(
                    f"output {str(folder)!r} is in use by another study ({_describe(holder)});"
                    f" if no study runs there, delete {str(path)!r}"
                ) from None
        # The holder we waited on may have unlinked this file as it let go: lock the file
        # that the path names now, not an orphan.
        try:
            same = os.stat(path).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if not same:
            os.close(fd)
            continue
        holder = _read(fd)
        if holder:
            log(
                f"{path}: a stale lock of {_describe(holder)} (that study ended without "
                "releasing it); taking it over"
            )
        record = {"pid": os.getpid(), "host": socket.gethostname(), "started": time.time()}
        try:
            os.ftruncate(fd, 0)
            os.pwrite(fd, json.dumps(record).encode(), 0)
        except OSError:
            pass  # e.g. a full disk: the flock alone holds the folder, the record is a nicety
        return FolderLock(path, fd)
