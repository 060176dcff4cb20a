"""``p3d capture-calibration``: render a chessboard calibration session with the virtual rig."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from pipeline.commands.common import fail
from pipeline.errors import P3dError


def capture_calibration_command(
    session: Annotated[
        Path,
        typer.Argument(help="The calibration session folder to create (must not hold views yet).", show_default=False),
    ],
    width: Annotated[int, typer.Option("--width", help="Camera width in pixels (the height follows 4:3).")] = 2048,
    seed: Annotated[int, typer.Option("--seed", help="Random seed of the board poses and the sensor noise.")] = 0,
    free_views: Annotated[int, typer.Option("--free-views", help="Number of hand-held board poses.")] = 14,
    table_angles: Annotated[
        Optional[list[float]],
        typer.Option(
            "--table-angle",
            help="A turntable angle (degrees) at which the board lies on the table; repeatable "
            "(default -40, -20, 0, 20, 40; these views give the turntable axis).",
        ),
    ] = None,
) -> None:
    """Render a calibration session of the virtual rig (a chessboard under the 42 gray-colrow-inv patterns);
    then `p3d calibrate SESSION -o calibration.json`."""
    from capture.run import capture_calibration_sim
    from pipeline.commands.terminal import CaptureProgress
    from pipeline.session import Session

    angles = {"table_angles_deg": tuple(table_angles)} if table_angles else {}
    try:
        with CaptureProgress() as progress:
            path = capture_calibration_sim(
                session, width=width, seed=seed, free_views=free_views, progress=progress, **angles
            )
    except P3dError as exc:
        fail(exc)
    typer.echo(
        f"captured {path} (calibration, {len(Session(path).view_indices())} views); "
        f"next: p3d calibrate {path} -o calibration.json"
    )
