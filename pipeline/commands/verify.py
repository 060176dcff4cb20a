"""``p3d verify SESSION``: acceptance test with a known artefact (VDI/VDE 2634 Part 2)."""

from __future__ import annotations

import typer

from pipeline.commands.common import CalibrationOpt, ForceOpt, ProfileOpt, SessionArg, SetOpt, fail
from pipeline.errors import P3dError


def verify_command(
    session: SessionArg,
    profile: ProfileOpt = None,
    sets: SetOpt = None,
    force: ForceOpt = False,
    calibration: CalibrationOpt = None,
) -> None:
    """Fit the artefact named in session.json (sphere, ball_bar, plane) in every view and report PF, PS, SD
    or F against their maximum permissible errors; writes SESSION/work/verify/verify.json and residual maps."""
    from pipeline.commands.terminal import StageProgress
    from pipeline.metrology.actions import quantity_rows, run_verify

    try:
        with StageProgress() as progress:
            path, result = run_verify(
                session, profile=profile, sets=list(sets or []), force=force, calibration=calibration, progress=progress
            )
    except P3dError as exc:
        fail(exc)
    for view, key, value, mpe, ok in quantity_rows(result):
        typer.echo(f"view {view}  {key:<5} {value:+9.1f} µm   MPE {mpe:g} µm   {'pass' if ok else 'FAIL'}")
    typer.echo(f"{'PASS' if result['pass'] else 'FAIL'}: {path}")
    if not result["pass"]:
        raise typer.Exit(1)  # a failed acceptance test (4 means the session was busy)
