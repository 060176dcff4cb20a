"""What a batch worker runs: one unit of one session, or a note that its upstream failed.

A task returns a small dict (never raises for a :class:`~pipeline.errors.P3dError`: bad input
is not retried, and its dependents see the failure and are skipped). Anything else raised
(a bug, memory) propagates, so Dask retries the task; a worker lost mid-task has its task
rescheduled by the scheduler. Either way the unit's commit protocol leaves no half-written
output: temporaries are removed by the next run of the unit, the stamp is written last.
"""

from __future__ import annotations

import os
import time
from typing import Any

_threads_set = False


def _follow_worker_share() -> None:
    """Once per process: OpenCV's pool follows ``P3D_THREADS`` (the worker's share of the
    cores, set by the cluster), as :mod:`pipeline.parallel` does. numba's pool is sized by
    ``NUMBA_NUM_THREADS`` in the worker's environment (no kernel runs in parallel today)."""
    global _threads_set
    if _threads_set:
        return
    _threads_set = True
    import cv2

    from pipeline.parallel import CORES

    cv2.setNumThreads(CORES)


def run_unit_task(
    session_dir: str, config: dict[str, Any], stage: str, view: int | None, force: bool, *upstream: dict[str, Any]
) -> dict[str, Any]:
    """Run one planned unit (:func:`pipeline.stages.run_planned_unit`) on this worker.

    upstream : the results of the units it needs (passed so Dask orders the tasks); if one
    failed or was skipped, this unit is skipped. Returns ``status`` (computed, fresh, failed,
    skipped), ``seconds`` (its work, when computed), ``wall`` (the task's own time),
    ``metrics``, ``error`` and ``exit_code`` (failed), ``pid`` (the worker process).
    """
    began = time.perf_counter()
    base = {"stage": stage, "view": view, "pid": os.getpid()}
    blocked = [u for u in upstream if u["status"] in ("failed", "skipped")]
    if blocked:
        return {
            **base,
            "status": "skipped",
            "error": blocked[0].get("root", _name(blocked[0])) + " failed",
            "root": blocked[0].get("root", _name(blocked[0])),
            "wall": 0.0,
        }
    from pipeline.batch import preload  # noqa: F401  (every stage; workers should preload it: see there)

    _follow_worker_share()
    from pipeline.config import PipelineConfig
    from pipeline.errors import P3dError
    from pipeline.session import Session
    from pipeline.stages import run_planned_unit

    try:
        result = run_planned_unit(Session(session_dir), PipelineConfig.model_validate(config), stage, view, force=force)
    except P3dError as exc:
        return {
            **base,
            "status": "failed",
            "error": str(exc),
            "exit_code": exc.exit_code,
            "wall": time.perf_counter() - began,
        }
    return {
        **base,
        "status": result.status,
        "seconds": result.seconds,
        "metrics": result.metrics,
        "wall": time.perf_counter() - began,
    }


def _name(result: dict[str, Any]) -> str:
    from pipeline.session import view_name

    view = result.get("view")
    return result["stage"] + (f" view {view_name(view)}" if view is not None else "")


def report_task(session_dir: str, *units: dict[str, Any]) -> dict[str, Any]:
    """Write the session's ``report.html`` once its units are done (``p3d batch --report``).

    Returns ``status`` written (with ``path``), skipped (a unit failed) or failed (``error``).
    """
    if any(u["status"] in ("failed", "skipped") for u in units):
        return {"status": "skipped"}
    from pipeline.batch import preload  # noqa: F401
    from pipeline.errors import P3dError
    from pipeline.report_html import write_report

    try:
        path, _report = write_report(session_dir)
    except P3dError as exc:
        return {"status": "failed", "error": str(exc)}
    return {"status": "written", "path": str(path)}
