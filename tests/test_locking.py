"""One writer per session: the advisory lock, with real concurrent processes."""

from __future__ import annotations

import hashlib
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from pipeline.locking import SessionBusyError, lock_path, session_lock

ROOT = Path(__file__).resolve().parent.parent
P3D = [sys.executable, "-m", "pipeline.cli"]

HOLDER = """
import sys, time
from pipeline.locking import session_lock
with session_lock(sys.argv[1]):
    print("held", flush=True)
    time.sleep(float(sys.argv[2]))
"""


def hold_lock(session: Path, seconds: float) -> subprocess.Popen:
    """Another process that holds ``session``'s lock for ``seconds`` (returns once it holds it)."""
    proc = subprocess.Popen(
        [sys.executable, "-c", HOLDER, str(session), str(seconds)], cwd=ROOT, stdout=subprocess.PIPE, text=True
    )
    assert proc.stdout.readline().strip() == "held"
    return proc


def test_busy_session_names_the_holder_or_is_waited_for(tmp_path):
    session = tmp_path / "s"
    holder = hold_lock(session, 1.5)
    try:
        with pytest.raises(SessionBusyError, match=f"in use by p3d process {holder.pid} "):
            with session_lock(session, wait=False):
                pass
        told = []
        started = time.monotonic()
        with session_lock(session, wait=True, on_wait=told.append):
            waited = time.monotonic() - started  # until the holder let go, 1.5 s after it took it
        assert [h.pid for h in told] == [holder.pid] and waited > 1.0
    finally:
        holder.kill()
        holder.wait()


def test_other_sessions_are_not_held_up(tmp_path):
    holder = hold_lock(tmp_path / "a", 30)
    try:
        with session_lock(tmp_path / "b", wait=False):
            pass
    finally:
        holder.kill()
        holder.wait()
    # Killed with the lock held: the kernel released it, no stale lock.
    with session_lock(tmp_path / "a", wait=False):
        pass


def test_reentrant_in_one_thread_exclusive_between_threads(tmp_path):
    session = tmp_path / "s"
    order = []
    with session_lock(session):
        with session_lock(session, wait=False):  # the same thread again: fine
            order.append("inner")

        def other():
            with session_lock(session, on_wait=lambda h: order.append("waiting")):
                order.append("other")

        t = threading.Thread(target=other)
        t.start()
        time.sleep(0.3)
        order.append("outer done")
    t.join(10)
    assert order == ["inner", "waiting", "outer done", "other"]
    assert lock_path(session).read_text() == ""  # no PID left behind to be named wrongly


def test_no_wait_fails_at_once_through_the_cli(raw_session):
    holder = hold_lock(raw_session, 60)
    try:
        started = time.monotonic()
        res = subprocess.run(
            [*P3D, "run", str(raw_session), "--no-wait"], capture_output=True, text=True, cwd=ROOT, timeout=120
        )
        assert res.returncode == 7
        assert res.stderr.strip() == (
            f"error: the session is in use by p3d process {holder.pid} (lock {raw_session / 'work' / '.lock'})"
        )
        assert time.monotonic() - started < 60
        assert not (raw_session / "work" / "decode").exists()
    finally:
        holder.kill()
        holder.wait()


def _outputs(session: Path) -> dict[str, str]:
    """Every stage output (stamps, whose times differ, and the lock aside) → sha256."""
    return {
        p.relative_to(session).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted((session / "work").rglob("*"))
        if p.is_file() and not p.name.endswith(".stamp.json") and p.name != ".lock"
    }


def test_two_runs_on_one_session_take_turns_and_match_a_serial_run(raw_session, processed_sample):
    runs = [
        subprocess.Popen(
            [*P3D, "run", str(raw_session), "--to", "cloud"],
            cwd=ROOT,
            text=True,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
        )
        for _ in range(2)
    ]
    out = [p.communicate(timeout=600) for p in runs]
    assert [p.returncode for p in runs] == [0, 0], out
    waited = [err for _o, err in out if "waiting: the session is in use by p3d process" in err]
    assert len(waited) == 1, out
    # One computed everything, the other found it fresh.
    assert sorted(o.count("computed, 0 fresh") for o, _e in out) == [0, 2], out
    serial = _outputs(processed_sample)
    got = _outputs(raw_session)
    assert {k: v for k, v in got.items() if k != "work/raw-digests.json"} == {
        k: v for k, v in serial.items() if k != "work/raw-digests.json"
    }


def test_a_forked_child_does_not_inherit_the_hold(tmp_path):
    import os

    session = tmp_path / "s"
    with session_lock(session):
        pid = os.fork()
        if pid == 0:  # the child: the parent holds the lock, so it must be refused
            try:
                with session_lock(session, wait=False):
                    os._exit(1)
            except SessionBusyError:
                os._exit(0)
            os._exit(2)
        _, status = os.waitpid(pid, 0)
    assert os.waitstatus_to_exitcode(status) == 0
