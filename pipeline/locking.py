"""One writer per session: an advisory lock on ``work/.lock``.

Usage::

    with session_lock(session_dir, wait=True, on_wait=lambda holder: print(holder)):
        ...  # compute and commit stage outputs

The lock is ``fcntl.flock`` on ``<session>/work/.lock``; its holder writes its PID into the
file, so a second process can name it. The kernel drops the lock when the holder exits,
killed or not, so a crashed run never leaves the session locked. Two different sessions
have two different files and never wait for each other.

Within one process the lock is re-entrant (a thread that holds it may take it again) and
threads of the process take turns, so a runner that calls another runner is safe. A forked
child does not inherit the hold: it takes the lock like any other process.

A session whose ``work/.lock`` cannot be created (read-only media) is used without the
lock: no process can write there either.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import threading
import time
from pathlib import Path
from typing import Callable, Iterator

from pipeline.errors import P3dError

LOCK_NAME = ".lock"


class SessionBusyError(P3dError):
    """Another process holds the session's lock (``--no-wait``)."""

    exit_code = 7


class LockHolder:
    """Who holds a session: ``pid`` (None if it has not written it yet) and the lock file."""

    def __init__(self, pid: int | None, path: Path):
        self.pid = pid
        self.path = path

    def __str__(self) -> str:
        who = f"p3d process {self.pid}" if self.pid is not None else "another p3d process"
        return f"the session is in use by {who} (lock {self.path})"


class _ProcessLock:
    """The process's hold on one session: a re-entrant thread lock over one flock'd file."""

    def __init__(self) -> None:
        self.thread_lock = threading.RLock()
        self.depth = 0
        self.fd: int | None = None


_locks: dict[str, _ProcessLock] = {}
_locks_guard = threading.Lock()


def _forget_in_child() -> None:
    # A forked child shares the parent's locked file description: it must neither think it
    # holds the lock nor keep it alive after the parent lets go.
    for hold in _locks.values():
        if hold.fd is not None:
            with contextlib.suppress(OSError):
                os.close(hold.fd)
    _locks.clear()


os.register_at_fork(after_in_child=_forget_in_child)


def lock_path(session_dir: Path | str) -> Path:
    """The lock file of the session at ``session_dir``."""
    return Path(session_dir) / "work" / LOCK_NAME


def _read_holder(path: Path, tries: int = 20) -> LockHolder:
    """The holder named in the lock file; a holder that has just taken it is given 0.2 s to write."""
    for _ in range(tries):
        try:
            text = path.read_text(encoding="ascii").strip()
        except (OSError, ValueError):
            text = ""
        if text.isdigit():
            return LockHolder(int(text), path)
        time.sleep(0.01)
    return LockHolder(None, path)


def _open_lock_file(path: Path) -> int | None:
    """A descriptor of the lock file (created if need be), or None on read-only media."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        return os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
    except OSError as exc:
        if exc.errno not in (errno.EROFS, errno.EACCES, errno.EPERM):
            raise
    try:
        return os.open(path, os.O_RDONLY | os.O_CLOEXEC)  # flock works on a read-only descriptor
    except OSError:
        return None


@contextlib.contextmanager
def session_lock(
    session_dir: Path | str, wait: bool = True, on_wait: Callable[[LockHolder], None] | None = None
) -> Iterator[None]:
    """Hold the session's lock for the block.

    wait : when another process holds it, block until it is free (``on_wait(holder)`` is
        called once first, to say so); ``False`` raises :class:`SessionBusyError` at once.
    Raises SessionBusyError (``wait=False``) naming the holder's PID and the lock file.
    """
    path = lock_path(session_dir)
    key = os.path.realpath(path)
    with _locks_guard:
        hold = _locks.setdefault(key, _ProcessLock())
    if not hold.thread_lock.acquire(blocking=False):
        # Another thread of this process runs on the session.
        if not wait:
            raise SessionBusyError(str(LockHolder(os.getpid(), path)))
        if on_wait is not None:
            on_wait(LockHolder(os.getpid(), path))
        hold.thread_lock.acquire()
    try:
        if hold.depth == 0:
            hold.fd = _take_file_lock(path, wait, on_wait)
        hold.depth += 1
        try:
            yield
        finally:
            hold.depth -= 1
            if hold.depth == 0 and hold.fd is not None:
                with contextlib.suppress(OSError):
                    os.ftruncate(hold.fd, 0)  # no stale PID for the next waiter to name
                os.close(hold.fd)  # releases the flock
                hold.fd = None
    finally:
        hold.thread_lock.release()


def _take_file_lock(path: Path, wait: bool, on_wait: Callable[[LockHolder], None] | None) -> int | None:
    fd = _open_lock_file(path)
    if fd is None:
        return None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _read_holder(path)
            if not wait:
                raise SessionBusyError(str(holder)) from None
            if on_wait is not None:
                on_wait(holder)
            fcntl.flock(fd, fcntl.LOCK_EX)
        try:
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()}\n".encode("ascii"), 0)
        except OSError:
            pass  # a read-only descriptor: the lock holds, the PID is just not named
        return fd
    except BaseException:
        os.close(fd)
        raise
