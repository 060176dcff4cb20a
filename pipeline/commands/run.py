"""``p3d run``, ``p3d status`` and ``p3d <stage>``: the commands that run or check the stages."""

from __future__ import annotations

from typing import Annotated, Callable, Optional

import typer

from pipeline.commands.common import (
    CalibrationOpt,
    ForceOpt,
    NoWaitOpt,
    ProfileOpt,
    SessionArg,
    SetOpt,
    VerifyOpt,
    fail,
    run_stage_names,
)
from pipeline.errors import P3dError


def stage_command(name: str) -> Callable[..., None]:
    """The command that runs the one stage ``name`` (every stage without a command of its own)."""

    def command(
        session: SessionArg,
        profile: ProfileOpt = None,
        sets: SetOpt = None,
        force: ForceOpt = False,
        calibration: CalibrationOpt = None,
        no_wait: NoWaitOpt = False,
    ) -> None:
        run_stage_names(session, [name], profile, sets, force, calibration, no_wait)

    return command


def run_command(
    session: SessionArg,
    start: Annotated[Optional[str], typer.Option("--from", help="First stage to run (default: the first).")] = None,
    stop: Annotated[Optional[str], typer.Option("--to", help="Last stage to run (default: the last).")] = None,
    profile: ProfileOpt = None,
    sets: SetOpt = None,
    force: ForceOpt = False,
    calibration: CalibrationOpt = None,
    no_wait: NoWaitOpt = False,
) -> None:
    """Run every stage from --from to --to in order, skipping what is fresh."""
    from pipeline.stages import select_stages

    try:
        names = select_stages(start, stop)
    except P3dError as exc:
        fail(exc)
    run_stage_names(session, names, profile, sets, force, calibration, no_wait)


def status_command(
    session: SessionArg,
    profile: ProfileOpt = None,
    sets: SetOpt = None,
    calibration: CalibrationOpt = None,
    verify: VerifyOpt = False,
) -> None:
    """Show every stage and view as fresh, stale or missing, computing nothing."""
    from pipeline import actions
    from pipeline.commands.terminal import print_status

    try:
        from pipeline.merge.session import MergeSession, is_merge

        rows = actions.status(session, profile=profile, sets=sets or [], calibration=calibration, verify=verify)
        pattern = (
            f"a merge of {', '.join(r for r, _ in MergeSession(session).passes)}"
            if is_merge(session)
            else actions.open_session(session, calibration).codec.describe()
        )
    except P3dError as exc:
        fail(exc)
    print(f"{'patterns':<10} {'session':<9} {pattern}")
    print_status(rows)
