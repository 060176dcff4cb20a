"""``p3d calibrate SESSION -o calibration.json``: camera, projector and turntable from a calibration session."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from pipeline.commands.common import fail
from pipeline.errors import P3dError


def calibrate_command(
    session: Annotated[
        Path,
        typer.Argument(
            help="The calibration session folder (kind calibration, pattern set gray-colrow-inv).", show_default=False
        ),
    ],
    output: Annotated[Path, typer.Option("--output", "-o", help="Where to write the recovered calibration.json.")],
    distortion: Annotated[
        str,
        typer.Option(
            "--distortion",
            help="Lens model: brown (OpenCV's k1, k2, p1, p2, k3) or radial1 (the original one-parameter radial model, stored as its best Brown equivalent).",
        ),
    ] = "brown",
    report: Annotated[
        Optional[Path],
        typer.Option(
            "--report", help="Where to write the text report (default: beside the output, <name>.report.txt)."
        ),
    ] = None,
    free_k3: Annotated[
        bool,
        typer.Option(
            "--free-k3", help="Also estimate the sixth-order radial coefficient k3 (kept at zero by default)."
        ),
    ] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="Do not print the report.")] = False,
) -> None:
    """Calibrate camera, projector and turntable from a chessboard calibration session."""
    from pydantic import ValidationError

    from pipeline.calibrate.params import CalibrateParams
    from pipeline.calibrate.solve import solve, write_result
    from pipeline.errors import ConfigError

    try:
        try:
            params = CalibrateParams.model_validate({"distortion": distortion, "fix_k3": not free_k3})
        except ValidationError:
            raise ConfigError(f"--distortion must be brown or radial1, not {distortion!r}") from None
        result = solve(session, params)
        report_path = report or output.with_name(output.stem + ".report.txt")
        write_result(result, output, report_path)
    except P3dError as exc:
        fail(exc)
    if not quiet:
        typer.echo(result.report(), nl=False)
    for w in result.warnings:
        typer.echo(f"warning: {w}", err=True)
    typer.echo(f"wrote {output} and {report_path}")
