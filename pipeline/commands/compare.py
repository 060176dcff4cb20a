"""``p3d compare SESSION REFERENCE``: deviation of the scan from a reference model."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from pipeline.commands.common import CalibrationOpt, ForceOpt, ProfileOpt, SessionArg, SetOpt, fail
from pipeline.errors import P3dError


def compare_command(
    session: SessionArg,
    reference: Annotated[
        Path,
        typer.Argument(help="The reference model: STL, PLY, OBJ, or STEP/IGES (through gmsh).", show_default=False),
    ],
    units: Annotated[
        str, typer.Option("--units", help="Units of the reference's coordinates: mm, cm, m, um or in.")
    ] = "mm",
    profile: ProfileOpt = None,
    sets: SetOpt = None,
    force: ForceOpt = False,
    calibration: CalibrationOpt = None,
) -> None:
    """Align the scan to REFERENCE (robust ICP) and measure every point's signed deviation; writes
    SESSION/work/compare/compare.json, a colour map, a histogram and the deviations."""
    from pipeline.commands.terminal import StageProgress
    from pipeline.metrology.actions import run_compare

    try:
        with StageProgress() as progress:
            path, result = run_compare(
                session,
                reference,
                units=units,
                profile=profile,
                sets=list(sets or []),
                force=force,
                calibration=calibration,
                progress=progress,
            )
    except P3dError as exc:
        fail(exc)
    d = result["deviation"]
    typer.echo(
        f"deviation of {d['n']:,} points: median {d['median_um']:+.1f} µm, RMS {d['rms_um']:.1f} µm, "
        f"5-95 % {d['p5_um']:+.1f} … {d['p95_um']:+.1f} µm; within ±{d['tolerance_um']:g} µm: "
        f"{d['within_tolerance']:.1%}"
    )
    typer.echo(f"compare: {path}")
