"""Processing while capturing: decode → cloud of each new view, and register over the views so far.

A worker (a thread, or a process so that it cannot stall the capture) waits for "view N
was written" notices and runs the ordinary stage runner (``pipeline.actions.run``) on the
session, so what it computes is exactly what ``p3d run`` would: content-keyed units with
their stamps. A later ``p3d run`` therefore recomputes nothing that is already fresh.

Per-view units come first; the register stage (over every view so far) runs only when no
newer view is waiting, and once more after the last view. When capture finishes,
:meth:`BackgroundProcessor.finish` waits for that final registration and reports when the
registered cloud was ready.
"""

from __future__ import annotations

import multiprocessing as mp
import queue
import threading
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

PER_VIEW = ["decode", "cloud"]
MIN_REGISTER_VIEWS = 2


@dataclass
class ProcessingReport:
    """What the worker did; times are ``time.monotonic()`` (one clock per machine, shared by processes)."""

    views: list[int] = field(default_factory=list)  #: views registered at the end
    registered: bool = False  #: the final registration succeeded
    ready_at: float | None = None  #: when it was written
    computed: dict[str, int] = field(default_factory=dict)  #: units computed, per stage
    busy_s: float = 0.0  #: seconds spent running stages
    errors: list[str] = field(default_factory=list)  #: problems of decode/cloud, and of the final registration
    last_register_problem: str | None = None  #: why the latest registration of the views so far failed


def _run(session: str, names: list[str], profile, sets, calibration, report: ProcessingReport) -> list:
    from pipeline import actions

    t = time.perf_counter()
    try:
        results = actions.run(session, names, profile=profile, sets=list(sets), calibration=calibration)
    finally:
        report.busy_s += time.perf_counter() - t
    for r in results:
        if r.status == "computed":
            report.computed[r.stage] = report.computed.get(r.stage, 0) + 1
    return results


def worker_loop(
    session: str, profile: str | None, sets: tuple[str, ...], calibration: str | None, register: bool, inbox, outbox
) -> None:
    """The worker: ``("view", i)`` notices in, one ``("done", ProcessingReport)`` out after ``("finish",)``.

    ``("stop",)`` ends it without the final registration. Works with ``queue.Queue`` (thread)
    and ``multiprocessing`` queues (process) alike.
    """
    from pipeline.errors import P3dError
    from pipeline.session import Session

    report = ProcessingReport()
    finish = False
    while not finish:
        msgs = [inbox.get()]
        while True:  # take every notice that is already there: one run covers them all
            try:
                msgs.append(inbox.get_nowait())
            except queue.Empty:
                break
        if any(m[0] == "stop" for m in msgs):
            outbox.put(("done", report))
            return
        finish = any(m[0] == "finish" for m in msgs)
        try:
            _run(session, PER_VIEW, profile, sets, calibration, report)
            n = len(Session(session).view_indices())
        except P3dError as exc:
            report.errors.append(str(exc))
            continue
        except Exception:  # noqa: BLE001 - the capture goes on; the report carries the traceback
            report.errors.append(traceback.format_exc(limit=3))
            continue
        if not register or n < MIN_REGISTER_VIEWS or not (finish or inbox.empty()):
            continue
        try:
            _run(session, ["register"], profile, sets, calibration, report)
        except P3dError as exc:
            # A few views may not register yet (too little overlap); only the final pass counts.
            report.last_register_problem = str(exc)
            if finish:
                report.errors.append(str(exc))
            continue
        report.last_register_problem = None
        if finish:
            report.registered, report.ready_at = True, time.monotonic()
            report.views = Session(session).view_indices()
    outbox.put(("done", report))


class BackgroundProcessor:
    """Run :func:`worker_loop` beside a capture.

    mode : "process" (default; a spawned interpreter, its own memory and GIL) or "thread".
    register : also register the views so far (else decode and cloud only).
    """

    def __init__(
        self,
        session: Path | str,
        profile: str | None = None,
        sets: tuple[str, ...] = (),
        calibration: Path | str | None = None,
        register: bool = True,
        mode: str = "process",
    ):
        if mode not in ("process", "thread"):
            raise ValueError(f"mode must be 'process' or 'thread', not {mode!r}")
        self.mode = mode
        self._args = (
            str(session),
            profile,
            tuple(sets or ()),
            None if calibration is None else str(calibration),
            register,
        )
        self._worker: Any = None
        self.report: ProcessingReport | None = None

    def start(self) -> "BackgroundProcessor":
        self._inbox: Any
        self._outbox: Any  # queue.Queue (thread) or multiprocessing's Queue (process): the same methods
        if self.mode == "thread":
            self._inbox, self._outbox = queue.Queue(), queue.Queue()
            self._worker = threading.Thread(
                target=worker_loop, args=(*self._args, self._inbox, self._outbox), name="p3d-background", daemon=True
            )
        else:
            ctx = mp.get_context("spawn")  # no fork of a process that holds Embree and BLAS threads
            self._inbox, self._outbox = ctx.Queue(), ctx.Queue()
            self._worker = ctx.Process(
                target=worker_loop, args=(*self._args, self._inbox, self._outbox), name="p3d-background", daemon=True
            )
        self._worker.start()
        return self

    def view_added(self, index: int) -> None:
        self._inbox.put(("view", index))

    def _wait(self, timeout: float | None) -> ProcessingReport:
        deadline = None if timeout is None else time.monotonic() + timeout
        report = None
        while report is None:
            try:
                _, report = self._outbox.get(timeout=0.5)
            except queue.Empty:
                if not self._worker.is_alive():  # it died without a word (killed, out of memory)
                    code = getattr(self._worker, "exitcode", None)
                    report = ProcessingReport(
                        errors=[
                            f"the background worker ended unexpectedly (exit code {code}); run `p3d run` on the session"
                        ]
                    )
                elif deadline is not None and time.monotonic() > deadline:
                    report = ProcessingReport(errors=[f"background processing did not finish in {timeout:g} s"])
        self._worker.join(timeout=5.0)
        if self.mode == "process" and self._worker.is_alive():
            self._worker.terminate()  # the runner commits atomically: nothing half-written remains
        self.report = report
        return report

    def finish(self, timeout: float | None = None) -> ProcessingReport:
        """Process what is left, register every view, and return the report."""
        self._inbox.put(("finish",))
        return self._wait(timeout)

    def stop(self, timeout: float = 60.0) -> ProcessingReport:
        """Stop after the unit in progress (a capture that failed); no final registration."""
        self._inbox.put(("stop",))
        return self._wait(timeout)
