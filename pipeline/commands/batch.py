"""``p3d batch SESSION…``: many sessions at once on a Dask cluster (``docs/batch.md``)."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated, Any

import typer

from pipeline.commands.common import ForceOpt, ProfileOpt, SetOpt, fail
from pipeline.errors import P3dError


class BatchProgress:
    """One display over the whole batch: a bar with units done / total and the ETA on a
    terminal; otherwise a line per unit."""

    def __enter__(self) -> BatchProgress:
        self._bar: Any = None
        self._task: Any = None
        if sys.stderr.isatty():
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )

            self._bar = Progress(
                TextColumn("batch"),
                BarColumn(),
                MofNCompleteColumn(),
                TextColumn("units"),
                TimeElapsedColumn(),
                TextColumn("ETA"),
                TimeRemainingColumn(),
            )
            self._bar.__enter__()
        return self

    def __exit__(self, *exc: Any) -> None:
        if self._bar is not None:
            self._bar.__exit__(*exc)

    def __call__(self, done: int, total: int, outcome) -> None:
        if self._bar is not None:
            if self._task is None:
                self._task = self._bar.add_task("batch", total=total)
            self._bar.update(self._task, completed=done)
        elif outcome is not None:
            error = f": {outcome.error}" if outcome.status == "failed" else ""
            print(
                f"[{done}/{total}] {outcome.path} {outcome.name}: {outcome.status}{error}", file=sys.stderr, flush=True
            )


def print_summary(result) -> None:
    """The session × stage table, then one line per failed session and the totals."""
    from pipeline.batch.summary import SUMMARY_HEADER, summary_rows

    rows = [SUMMARY_HEADER, *summary_rows(result)]
    widths = [max(len(r[c]) for r in rows) for c in range(len(SUMMARY_HEADER) - 1)]
    for r in rows:
        print(
            "  ".join(cell.ljust(w) for cell, w in zip(r, widths)).rstrip()
            + (f"  {r[-1]}" if r[-1] and r is not rows[0] else "")
        )
    failed = result.failed
    for i in failed:
        print(f"failed: {result.plans[i].path}: {result.session_error(i)}", file=sys.stderr)
    for i, error in result.report_errors.items():
        if i not in failed:
            print(f"report not written: {result.plans[i].path}: {error}", file=sys.stderr)
    n = len(result.plans)
    print(
        f"{n - len(failed)} of {n} sessions ok, {len(result.outcomes)} units in {result.seconds:.1f} s "
        f"({result.cluster})"
    )


def batch_command(
    sessions: Annotated[list[Path], typer.Argument(help="The session folders to run.", show_default=False)],
    start: Annotated[str | None, typer.Option("--from", help="First stage to run (default: the first).")] = None,
    stop: Annotated[str | None, typer.Option("--to", help="Last stage to run (default: the last).")] = None,
    profile: ProfileOpt = None,
    sets: SetOpt = None,
    force: ForceOpt = False,
    scheduler: Annotated[
        str | None,
        typer.Option(
            "--scheduler",
            help="Address of a running Dask scheduler (tcp://host:8786); default: a local cluster on this machine.",
        ),
    ] = None,
    workers: Annotated[
        int | None,
        typer.Option(
            "--workers", min=1, help="Worker processes of the local cluster (default: cores / threads per worker)."
        ),
    ] = None,
    threads: Annotated[
        int,
        typer.Option(
            "--threads-per-worker",
            min=1,
            help="Threads (and cores) of each local worker; a unit's own threads follow it.",
        ),
    ] = 1,
    html: Annotated[Path, typer.Option("--html", help="Where to write the batch's page.")] = Path("batch.html"),
    report: Annotated[
        bool, typer.Option("--report", help="Write each session's report.html (p3d report) once its stages are done.")
    ] = False,
) -> None:
    """Run the stages of many sessions at once on Dask, skipping what is fresh; a session
    with bad input fails alone. Writes a summary table and batch.html."""
    from pipeline.batch.run import run_batch
    from pipeline.batch.summary import write_batch_html
    from pipeline.stages import select_stages

    try:
        names = select_stages(start, stop)
        with BatchProgress() as progress:
            result = run_batch(
                sessions,
                names,
                profile,
                sets or [],
                force=force,
                scheduler=scheduler,
                workers=workers,
                threads_per_worker=threads,
                progress=progress,
                reports=report,
            )
        page = write_batch_html(result, html)
    except P3dError as exc:
        fail(exc)
    print_summary(result)
    print(f"page: {page}")
    if result.exit_code:
        raise typer.Exit(result.exit_code)
