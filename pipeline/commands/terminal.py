"""What the commands print on the terminal: progress bars on a terminal, plain lines otherwise, result tables."""

from __future__ import annotations

import sys
from typing import Any

from pipeline.session import view_name
from pipeline.stages import UnitResult, UnitStatus


def _rich_bar(label: str):
    """A started rich progress display when stderr is a terminal, else None (plain lines)."""
    if not sys.stderr.isatty():
        return None
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    bar = Progress(TextColumn(label), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
    bar.__enter__()
    return bar


class StageProgress:
    """Callable progress sink for :func:`pipeline.stages.run_stages`."""

    def __enter__(self) -> "StageProgress":
        self._bar = _rich_bar("{task.description:<10}")
        self._tasks: dict[str, Any] = {}
        return self

    def __exit__(self, *exc: Any) -> None:
        if self._bar is not None:
            self._bar.__exit__(*exc)

    def __call__(self, stage: str, view: int | None, done: int, total: int, event: str) -> None:
        if self._bar is not None:
            if stage not in self._tasks:
                self._tasks[stage] = self._bar.add_task(stage, total=total)
            self._bar.update(self._tasks[stage], completed=done)
        elif event != "start":
            where = f" view {view_name(view)}" if view is not None else ""
            print(f"{stage}{where}: {event} ({done}/{total})", file=sys.stderr, flush=True)


class CaptureProgress:
    """Callable progress sink for a capture: a bar on a terminal, a line per view otherwise."""

    def __enter__(self) -> "CaptureProgress":
        self._bar = _rich_bar("capture   ")
        self._task = None
        return self

    def __exit__(self, *exc: Any) -> None:
        if self._bar is not None:
            self._bar.__exit__(*exc)

    def __call__(self, view_index: int, total: int) -> None:
        """Called after view ``view_index`` (0-based) of ``total`` is written."""
        if self._bar is not None:
            if self._task is None:
                self._task = self._bar.add_task("capture", total=total)
            self._bar.update(self._task, completed=view_index + 1)
        else:
            print(
                f"capture: view {view_name(view_index)} written ({view_index + 1}/{total})", file=sys.stderr, flush=True
            )


def print_results(results: list[UnitResult]) -> None:
    by_stage: dict[str, list[UnitResult]] = {}
    for r in results:
        by_stage.setdefault(r.stage, []).append(r)
    for stage, rows in by_stage.items():
        computed = [r for r in rows if r.status == "computed"]
        secs = sum(r.seconds for r in computed)
        print(
            f"{stage:<10} {len(computed)} computed, {len(rows) - len(computed)} fresh"
            + (f", {secs:.2f} s" if computed else "")
        )
        # A stage may name what it left out (register: excluded views); fresh units repeat it.
        for r in rows:
            for warning in r.metrics.get("warnings", []):
                print(f"{'':<10} warning: {warning}")


def print_status(rows: list[UnitStatus]) -> None:
    for r in rows:
        where = f"view {view_name(r.view)}" if r.view is not None else "session"
        print(f"{r.stage:<10} {where:<9} {r.state}{': ' + r.reason if r.reason else ''}")
