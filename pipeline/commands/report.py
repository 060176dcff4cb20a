"""``p3d report SESSION``: the session's report, one self-contained HTML page."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from pipeline.commands.common import SessionArg, fail
from pipeline.errors import P3dError


def report_command(
    session: SessionArg,
    output: Annotated[
        Optional[Path], typer.Option("--output", "-o", help="Where to write the page (default: SESSION/report.html).")
    ] = None,
    max_points: Annotated[
        int,
        typer.Option(
            "--max-points",
            min=1000,
            help="Most points of one cloud drawn in the 3-D viewer; more are thinned at random.",
        ),
    ] = 600_000,
    max_faces: Annotated[
        int, typer.Option("--max-faces", min=1000, help="Most mesh triangles drawn in the 3-D viewer; more are merged.")
    ] = 600_000,
    truth: Annotated[
        bool,
        typer.Option(
            "--truth/--no-truth",
            help="Compare with the virtual rig's ground truth beside the session, when there is one.",
        ),
    ] = True,
) -> None:
    """Write a self-contained HTML report of every stage that has run, with a 3-D viewer."""
    from capture.sim.truth import find_truth  # the virtual rig's truth, beside the session: the report is handed it
    from pipeline.report_html import ReportOptions, write_report

    try:
        path, report = write_report(
            session,
            output,
            ReportOptions(max_points=max_points, max_faces=max_faces, truth=find_truth if truth else None),
        )
    except P3dError as exc:
        fail(exc)
    size = path.stat().st_size / 1e6
    missing = f"; not run yet: {', '.join(report.summary.missing)}" if report.summary.missing else ""
    typer.echo(f"report: {path} ({size:.1f} MB, {report.seconds:.1f} s{missing})")
