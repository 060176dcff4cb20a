"""The ``p3d`` command line: parses options, calls plain functions, reports.

No algorithm lives here. Every :class:`~pipeline.errors.P3dError` becomes one
line on stderr and its exit code; ``--debug`` shows the traceback instead.
"""

from __future__ import annotations

import sys
from typing import Annotated, Optional

import typer

from pipeline.commands import add_all
from pipeline.commands.common import (CalibrationOpt, DEBUG, ForceOpt, NoWaitOpt, ProfileOpt, SessionArg, SetOpt,
                                     VerifyOpt, fail, run_stage_names)
from pipeline.errors import P3dError

app = typer.Typer(
    name="p3d",
    help="Structured-light turntable 3-D profiler: capture a session, then run its stages.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


@app.callback()
def _main(debug: Annotated[bool, typer.Option("--debug", help="Show the full traceback on errors.")] = False) -> None:
    """Structured-light turntable 3-D profiler."""
    DEBUG["on"] = debug


def _stage_command(name: str, help_text: str) -> None:
    def command(session: SessionArg, profile: ProfileOpt = None, sets: SetOpt = None,
                force: ForceOpt = False, calibration: CalibrationOpt = None, no_wait: NoWaitOpt = False) -> None:
        run_stage_names(session, [name], profile, sets, force, calibration, no_wait)

    app.command(name=name, help=help_text)(command)


def _register_commands() -> None:
    """Command modules first; every stage without a command of its own gets the generic one."""
    from pipeline.all_stages import STAGES

    add_all(app)
    taken = {c.name for c in app.registered_commands}
    for spec in STAGES.values():
        if spec.name not in taken:
            _stage_command(spec.name, spec.description)


_register_commands()


@app.command("run")
def run_command(
    session: SessionArg,
    start: Annotated[Optional[str], typer.Option("--from", help="First stage to run (default: the first).")] = None,
    stop: Annotated[Optional[str], typer.Option("--to", help="Last stage to run (default: the last).")] = None,
    profile: ProfileOpt = None, sets: SetOpt = None, force: ForceOpt = False,
    calibration: CalibrationOpt = None, no_wait: NoWaitOpt = False,
) -> None:
    """Run every stage from --from to --to in order, skipping what is fresh."""
    from pipeline.stages import select_stages

    try:
        names = select_stages(start, stop)
    except P3dError as exc:
        fail(exc)
    run_stage_names(session, names, profile, sets, force, calibration, no_wait)


@app.command("status")
def status_command(session: SessionArg, profile: ProfileOpt = None, sets: SetOpt = None,
                   calibration: CalibrationOpt = None, verify: VerifyOpt = False) -> None:
    """Show every stage and view as fresh, stale or missing, computing nothing."""
    from pipeline import actions
    from pipeline.report import print_status

    try:
        rows = actions.status(session, profile=profile, sets=sets or [], calibration=calibration, verify=verify)
    except P3dError as exc:
        fail(exc)
    print_status(rows)


def main() -> None:  # pragma: no cover - console entry
    app()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(app())
