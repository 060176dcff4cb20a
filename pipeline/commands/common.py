"""What every ``p3d`` command shares: typed options with their help, and error reporting."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, NoReturn, Optional

import typer

from pipeline.errors import P3dError, write_failed

SessionArg = Annotated[Path, typer.Argument(help="The session folder to work on.", show_default=False)]
ProfileOpt = Annotated[
    Optional[str],
    typer.Option("--profile", "-p", help="A config profile from configs/ layered over configs/default.yaml."),
]
SetOpt = Annotated[
    Optional[list[str]],
    typer.Option("--set", "-s", help="Override one parameter, e.g. --set decode.subpixel=parabolic; may be repeated."),
]
ForceOpt = Annotated[bool, typer.Option("--force", help="Recompute even the units that are fresh.")]
CalibrationOpt = Annotated[
    Optional[Path], typer.Option("--calibration", "-c", help="Use this calibration.json instead of the session's own.")
]
NoWaitOpt = Annotated[
    bool,
    typer.Option(
        "--no-wait",
        help="Fail at once (exit 7) if another p3d process is running on the session, instead of waiting for it.",
    ),
]
VerifyOpt = Annotated[
    bool,
    typer.Option(
        "--verify",
        help="Read and digest every captured file and every output again, trusting no "
        "index; an output changed on disk makes its unit stale.",
    ),
]

#: Set by the ``--debug`` global option: show tracebacks instead of one-line messages.
DEBUG = {"on": False}


def fail(exc: P3dError) -> NoReturn:
    """Report ``exc`` as one line on stderr and exit with its code (or re-raise under --debug)."""
    if DEBUG["on"]:
        raise exc
    typer.echo(f"error: {exc}", err=True)
    raise typer.Exit(exc.exit_code)


def say_waiting(holder) -> None:
    """Tell the user that the command waits for another process's lock on the session."""
    typer.echo(f"waiting: {holder}", err=True)


def run_stage_names(
    session: Path,
    names: list[str],
    profile: str | None,
    sets: list[str] | None,
    force: bool,
    calibration: Path | None,
    no_wait: bool = False,
) -> None:
    """Run the named stages on ``session`` with progress, then print what each did.

    Holds the session's lock: waits for another process on it (saying so), or with
    ``no_wait`` fails at once naming it.
    """
    from pipeline import actions
    from pipeline.commands.terminal import StageProgress, print_results

    try:
        with StageProgress() as progress:
            results = actions.run(
                session,
                names,
                profile=profile,
                sets=sets or [],
                force=force,
                calibration=calibration,
                progress=progress,
                wait=not no_wait,
                on_wait=say_waiting,
            )
        print_results(results)
    except P3dError as exc:
        fail(exc)
    except OSError as exc:  # a write outside the cache's atomic writers (they raise DiskError)
        disk = write_failed(exc, exc.filename or session)
        if disk is None:
            raise
        fail(disk)
