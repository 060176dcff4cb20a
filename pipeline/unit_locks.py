"""Locks for running the units of one session in several processes at once (``p3d batch``).

``p3d run`` holds the session's lock (:func:`pipeline.locking.session_lock`, an exclusive
``flock`` on ``work/.lock``) for the whole run. A batch spreads the views of one session over
workers, so each of its unit tasks holds instead, for the whole unit (compute and commit):

- the session's lock **shared** (``flock(LOCK_SH)`` on the same ``work/.lock``): any number of
  unit tasks on one session run together, while a ``p3d run`` by hand (exclusive) waits for
  them and they wait for it;
- the unit's own lock, exclusive (``work/.locks/<stage>-<view>.lock``): one process at a time
  computes a given unit, so two batches on overlapping sessions never write the same files
  at once (the second finds the unit fresh when its turn comes, and skips it).

Lock order is always session then unit, so two tasks never wait for each other in a cycle.
The kernel drops both when their process dies (a worker killed mid-unit). Read-only media,
where no lock file can be made, run without them (nothing can be written there either).
"""

from __future__ import annotations

import contextlib
import fcntl
import os
from collections.abc import Callable, Iterator
from pathlib import Path

from pipeline.locking import (
    LockHolder,
    SessionBusyError,
    _open_lock_file,
    _read_holder,
    lock_path,
)
from pipeline.session import view_name


@contextlib.contextmanager
def _flock(path: Path, mode: int, wait: bool, on_wait: Callable[[LockHolder], None] | None) -> Iterator[None]:
    fd = _open_lock_file(path)
    if fd is None:
        yield
        return
    try:
        try:
            fcntl.flock(fd, mode | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _read_holder(path, tries=1)
            if not wait:
                raise SessionBusyError(str(holder)) from None
            if on_wait is not None:
                on_wait(holder)
            fcntl.flock(fd, mode)
        yield
    finally:
        os.close(fd)  # releases the flock


@contextlib.contextmanager
def shared_session_lock(
    session_dir: Path | str, wait: bool = True, on_wait: Callable[[LockHolder], None] | None = None
) -> Iterator[None]:
    """Hold ``work/.lock`` shared for the block: other unit tasks may too, ``p3d run`` may not.

    A shared holder writes no PID (several hold it at once), so a waiting ``p3d run`` names
    "another p3d process". Raises SessionBusyError with ``wait=False`` when ``p3d run`` holds it.
    """
    with _flock(lock_path(session_dir), fcntl.LOCK_SH, wait, on_wait):
        yield


def unit_lock_path(session_dir: Path | str, stage: str, view: int | None) -> Path:
    """``work/.locks/cloud-003.lock`` (``register.lock`` for a merged stage): outside the
    stage folders, which hold only outputs and stamps."""
    name = f"{stage}-{view_name(view)}" if view is not None else stage
    return lock_path(session_dir).parent / ".locks" / f"{name}.lock"


@contextlib.contextmanager
def unit_lock(session_dir: Path | str, stage: str, view: int | None) -> Iterator[None]:
    """Hold one unit's own lock (exclusive) for the block, waiting for another holder."""
    with _flock(unit_lock_path(session_dir, stage, view), fcntl.LOCK_EX, True, None):
        yield
