"""The batch itself: a Dask cluster, one task per unit with its dependencies, results as they come.

Every unit of every session becomes one task (:func:`pipeline.batch.tasks.run_unit_task`)
whose arguments include the results of the units it needs, so Dask runs it after them and
anywhere: the views of one session spread over the workers. The cache stays the only
source of truth: a task whose unit is fresh (its stamp's key matches) skips it, so a rerun of
a batch that was killed continues where it stopped.

Dask is imported here, inside functions: ``p3d --help`` never loads it.
"""

from __future__ import annotations

import contextlib
import logging
import os
import secrets
import time
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

from pipeline.batch.plan import SessionPlan, plan_batch
from pipeline.errors import ConfigError, P3dError
from pipeline.session import view_name

#: Times Dask runs a task again after an unexpected exception (not a P3dError: bad input fails
#: the same way every time). A worker lost mid-task is rescheduled by the scheduler itself, up
#: to ``distributed.scheduler.allowed-failures`` times.
RETRIES = 2
#: The module a worker imports when it starts (``dask worker --preload``).
PRELOAD = "pipeline.batch.preload"


@dataclass
class UnitOutcome:
    """What became of one unit of session ``session`` (its index in the batch) at ``path``: ``status`` computed | fresh | failed | skipped (an upstream
    unit failed), ``seconds`` of work (computed), ``wall`` (the task), ``error`` (one line)."""

    session: int
    path: Path
    stage: str
    view: int | None
    status: str
    seconds: float = 0.0
    wall: float = 0.0
    error: str | None = None
    exit_code: int = 0
    metrics: dict[str, Any] = field(default_factory=dict)
    pid: int | None = None  #: the worker process that ran it (None: it never ran)

    @property
    def name(self) -> str:
        return self.stage + (f" view {view_name(self.view)}" if self.view is not None else "")


@dataclass
class BatchResult:
    """A finished batch: the sessions' plans, every unit's outcome, the wall time and the cluster."""

    plans: list[SessionPlan]
    outcomes: list[UnitOutcome]
    seconds: float
    cluster: str
    #: session index → why its report was not written (``--report``; absent: written or not asked)
    report_errors: dict[int, str] = field(default_factory=dict)

    def session_error(self, i: int) -> str | None:
        """The one line saying why session ``i`` failed (its plan's, else its first failed unit's)."""
        if self.plans[i].error:
            return self.plans[i].error
        failed = [o for o in self.outcomes if o.session == i and o.status == "failed"]
        return f"{failed[0].name}: {failed[0].error}" if failed else None

    @property
    def failed(self) -> list[int]:
        return [i for i in range(len(self.plans)) if self.session_error(i)]

    def session_exit_code(self, i: int) -> int:
        """Session ``i``'s exit code: 0, its plan's, or its first failed unit's."""
        if self.plans[i].error:
            return self.plans[i].exit_code or 1
        return next((o.exit_code or 1 for o in self.outcomes if o.session == i and o.status == "failed"), 0)

    @property
    def exit_code(self) -> int:
        """0 when every session succeeded; else the failures' exit code if they share one, else 1."""
        codes = {self.session_exit_code(i) for i in self.failed}
        return 0 if not codes else codes.pop() if len(codes) == 1 else 1


#: progress(done, total, outcome): called once with (0, total, None), then after every unit.
BatchProgressFn = Callable[[int, int, UnitOutcome | None], None]


def worker_environment(threads: int) -> dict[str, str]:
    """The environment of a local worker process: its cores (``P3D_THREADS``, which
    :mod:`pipeline.parallel` reads) and the thread pools of numba and OpenMP to match."""
    return {"P3D_THREADS": str(threads), "NUMBA_NUM_THREADS": str(threads), "OMP_NUM_THREADS": str(threads)}


@contextlib.contextmanager
def open_client(
    scheduler: str | None = None, workers: int | None = None, threads_per_worker: int = 1
) -> Iterator[tuple[Any, str]]:
    """A Dask client and a description of its cluster, for the block.

    scheduler : address of an existing scheduler (``tcp://host:8786``); its workers are its own.
    Else a local cluster of ``workers`` processes (default: the machine's cores divided by
    ``threads_per_worker``) of ``threads_per_worker`` threads each.
    """
    from distributed import Client

    if threads_per_worker < 1 or (workers is not None and workers < 1):
        raise ConfigError("--workers and --threads-per-worker must be at least 1")
    if scheduler is not None:
        if workers is not None:
            raise ConfigError(
                "--workers sizes a local cluster; the workers of --scheduler are started with it (docs/batch.md)"
            )
        try:
            client = Client(scheduler, timeout=20)
        except (OSError, TimeoutError) as exc:
            raise ConfigError(f"cannot reach the Dask scheduler at {scheduler} ({exc})") from None
        with client:
            n = len(client.scheduler_info().get("workers", {}))
            yield client, f"{scheduler} ({n} workers)"
        return
    n = workers or max(1, (os.cpu_count() or 1) // threads_per_worker)
    with local_cluster(n, threads_per_worker) as cluster, Client(cluster) as client:
        yield (
            client,
            f"local: {n} worker process{'es' if n > 1 else ''} × {threads_per_worker} thread"
            f"{'s' if threads_per_worker > 1 else ''}",
        )


@contextlib.contextmanager
def local_cluster(workers: int, threads_per_worker: int = 1) -> Iterator[Any]:
    """A ``distributed.LocalCluster`` of ``workers`` processes on this machine, for the block.

    Each worker has ``threads_per_worker`` threads, the environment of
    :func:`worker_environment` and the preload :data:`PRELOAD`. Workers are forked from a
    server that has imported every stage once (on its main thread, as the preload needs),
    rather than spawned and importing it all each: measured on the loaded 2-core machine, the
    cluster is up in 10.2 s instead of 11.1-11.9 s and down in 0.2 s instead of 2.0-2.2 s. A
    worker restarted after a loss comes from the same server.
    """
    import multiprocessing

    import dask
    from distributed import LocalCluster

    # The scheduler's HTTP server (health checks; no dashboard) moves off a taken port itself.
    warnings.filterwarnings("ignore", message="Port .* is already in use", category=UserWarning)
    multiprocessing.set_forkserver_preload([PRELOAD, "distributed"])
    with (
        dask.config.set({"distributed.worker.multiprocessing-method": "forkserver"}),
        LocalCluster(
            n_workers=workers,
            threads_per_worker=threads_per_worker,
            processes=True,
            dashboard_address=None,
            silence_logs=logging.ERROR,
            env=worker_environment(threads_per_worker),
            preload=[PRELOAD],
        ) as cluster,
    ):
        yield cluster


def run_batch(
    paths: Sequence[Path | str],
    names: list[str],
    profile: str | None = None,
    sets: Sequence[str] = (),
    force: bool = False,
    client: Any = None,
    scheduler: str | None = None,
    workers: int | None = None,
    threads_per_worker: int = 1,
    progress: BatchProgressFn | None = None,
    retries: int = RETRIES,
    reports: bool = False,
) -> BatchResult:
    """Run the stages ``names`` on every session at ``paths``; returns every unit's outcome.

    client : a Dask client to use (tests, benches); else one is opened by :func:`open_client`
    from ``scheduler`` / ``workers`` / ``threads_per_worker``. A session that fails its
    pre-flight checks runs nothing; a unit that fails stops its session's dependents only.
    reports : write each session's ``report.html`` after its units (not when one failed).
    """
    plans = plan_batch([Path(p) for p in paths], names, profile, list(sets))
    if all(plan.error for plan in plans):
        return BatchResult(plans, [], 0.0, "none started: no session can run")
    if client is not None:
        return _run(client, str(client.scheduler.address), plans, force, progress, retries, reports)
    with open_client(scheduler, workers, threads_per_worker) as (opened, description):
        return _run(opened, description, plans, force, progress, retries, reports)


def _run(
    client: Any,
    description: str,
    plans: list[SessionPlan],
    force: bool,
    progress: BatchProgressFn | None,
    retries: int,
    reports: bool = False,
) -> BatchResult:
    from distributed import as_completed

    from pipeline.batch.tasks import report_task, run_unit_task

    started = time.perf_counter()
    token = secrets.token_hex(4)  # two batches of the same units are two sets of tasks
    futures: dict[Any, tuple[int, Any]] = {}
    report_futures: dict[int, Any] = {}
    for i, plan in enumerate(plans):
        if plan.error:
            continue
        by_unit: dict[tuple[str, int | None], Any] = {}
        root = os.path.abspath(plan.path)  # workers may start elsewhere
        for unit in plan.units:
            key = f"p3d-{unit.stage}-{unit.view}-s{i}-{token}"
            future = client.submit(
                run_unit_task,
                root,
                plan.config,
                unit.stage,
                unit.view,
                force,
                *[by_unit[n] for n in unit.needs],
                key=key,
                retries=retries,
                pure=False,
            )
            by_unit[(unit.stage, unit.view)] = future
            futures[future] = (i, unit)
        if reports:
            report_futures[i] = client.submit(
                report_task, root, *by_unit.values(), key=f"p3d-report-s{i}-{token}", retries=retries, pure=False
            )
    total = len(futures)
    if progress:
        progress(0, total, None)
    outcomes: dict[tuple[int, str, int | None], UnitOutcome] = {}
    try:
        for done, future in enumerate(as_completed(list(futures)), 1):
            i, unit = futures[future]
            outcome = _outcome(i, plans[i].path, unit, future)
            outcomes[(i, unit.stage, unit.view)] = outcome
            if progress:
                progress(done, total, outcome)
        report_errors = {i: _report_error(f) for i, f in report_futures.items()}
    except BaseException:
        client.cancel([*futures, *report_futures.values()])
        raise
    ordered = []
    for i, plan in enumerate(plans):
        for unit in plan.units if not plan.error else []:
            outcome = outcomes[(i, unit.stage, unit.view)]
            # Dask fails the dependents of a task that raised with its exception: they never ran.
            if outcome.status == "failed" and any(
                outcomes[(i, *n)].status in ("failed", "skipped") for n in unit.needs
            ):
                outcome.status, outcome.error, outcome.exit_code = "skipped", "upstream failed", 0
            ordered.append(outcome)
    return BatchResult(
        plans, ordered, time.perf_counter() - started, description, {i: e for i, e in report_errors.items() if e}
    )


def _report_error(future: Any) -> str | None:
    """Why a session's report was not written, or None when it was."""
    try:
        r = future.result()
    except Exception as exc:  # noqa: BLE001 - the batch's outcome stands; the report is an extra
        return f"{type(exc).__name__}: {exc}".splitlines()[0]
    return {"written": None, "skipped": "a unit failed"}.get(r["status"], r.get("error"))


def _outcome(i: int, path: Path, unit: Any, future: Any) -> UnitOutcome:
    if future.status == "finished":
        r = future.result()
        return UnitOutcome(
            i,
            path,
            unit.stage,
            unit.view,
            r["status"],
            r.get("seconds", 0.0),
            r.get("wall", 0.0),
            r.get("error"),
            r.get("exit_code", 0),
            r.get("metrics", {}),
            r.get("pid"),
        )
    exc = future.exception()
    if type(exc).__name__ == "KilledWorker":
        error = "its worker died every time it ran (out of memory, or killed)"
    elif isinstance(exc, P3dError):
        error = str(exc)
    else:
        error = f"{type(exc).__name__}: {exc}"
    return UnitOutcome(
        i, path, unit.stage, unit.view, "failed", error=error.splitlines()[0] if error else "", exit_code=1
    )
