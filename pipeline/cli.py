"""The ``p3d`` command line: parses options, calls plain functions, reports.

No algorithm lives here. Every :class:`~pipeline.errors.P3dError` becomes one
line on stderr and its exit code; ``--debug`` shows the traceback instead.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated, Optional

import typer

from pipeline.errors import P3dError

app = typer.Typer(
    name="p3d",
    help="Structured-light turntable 3-D profiler: capture a session, then run its stages.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

SessionArg = Annotated[Path, typer.Argument(help="The session folder to work on.", show_default=False)]
ProfileOpt = Annotated[Optional[str], typer.Option("--profile", "-p",
                       help="A config profile from configs/ layered over configs/default.yaml.")]
SetOpt = Annotated[Optional[list[str]], typer.Option("--set", "-s",
                   help="Override one parameter, e.g. --set decode.subpixel=parabolic; may be repeated.")]
ForceOpt = Annotated[bool, typer.Option("--force", help="Recompute even the units that are fresh.")]
CalibrationOpt = Annotated[Optional[Path], typer.Option("--calibration", "-c",
                           help="Use this calibration.json instead of the session's own.")]

_debug = False


@app.callback()
def _main(debug: Annotated[bool, typer.Option("--debug", help="Show the full traceback on errors.")] = False) -> None:
    """Structured-light turntable 3-D profiler."""
    global _debug
    _debug = debug


def _fail(exc: P3dError) -> None:
    if _debug:
        raise exc
    typer.echo(f"error: {exc}", err=True)
    raise typer.Exit(exc.exit_code)


def _run(session: Path, names: list[str], profile: str | None, sets: list[str] | None, force: bool,
         calibration: Path | None) -> None:
    from pipeline import actions
    from pipeline.report import StageProgress, print_results

    try:
        with StageProgress() as progress:
            results = actions.run(session, names, profile=profile, sets=sets or [], force=force,
                                  calibration=calibration, progress=progress)
        print_results(results)
    except P3dError as exc:
        _fail(exc)


def _stage_command(name: str, help_text: str) -> None:
    def command(session: SessionArg, profile: ProfileOpt = None, sets: SetOpt = None,
                force: ForceOpt = False, calibration: CalibrationOpt = None) -> None:
        _run(session, [name], profile, sets, force, calibration)

    app.command(name=name, help=help_text)(command)


def _register_stage_commands() -> None:
    from pipeline.all_stages import STAGES

    for spec in STAGES.values():
        _stage_command(spec.name, spec.description)


_register_stage_commands()


@app.command("run")
def run_command(
    session: SessionArg,
    start: Annotated[Optional[str], typer.Option("--from", help="First stage to run (default: the first).")] = None,
    stop: Annotated[Optional[str], typer.Option("--to", help="Last stage to run (default: the last).")] = None,
    profile: ProfileOpt = None, sets: SetOpt = None, force: ForceOpt = False,
    calibration: CalibrationOpt = None,
) -> None:
    """Run every stage from --from to --to in order, skipping what is fresh."""
    from pipeline.stages import select_stages

    try:
        names = select_stages(start, stop)
    except P3dError as exc:
        _fail(exc)
    _run(session, names, profile, sets, force, calibration)


@app.command("status")
def status_command(session: SessionArg, profile: ProfileOpt = None, sets: SetOpt = None,
                   calibration: CalibrationOpt = None) -> None:
    """Show every stage and view as fresh, stale or missing, computing nothing."""
    from pipeline import actions
    from pipeline.report import print_status

    try:
        rows = actions.status(session, profile=profile, sets=sets or [], calibration=calibration)
    except P3dError as exc:
        _fail(exc)
    print_status(rows)


@app.command("capture")
def capture_command(
    session: Annotated[Path, typer.Argument(help="The session folder to create (must not hold views yet).")],
    rig: Annotated[str, typer.Option("--rig", help="Which rig captures: 'sim' renders with the virtual rig.")] = "sim",
    views: Annotated[Optional[int], typer.Option("--views", help="Number of views around the turn.")] = None,
    width: Annotated[Optional[int], typer.Option("--width", help="Camera width in pixels (the height follows 4:3).")] = None,
    seed: Annotated[Optional[int], typer.Option("--seed", help="Random seed of the virtual rig (noise, jitter).")] = None,
    rig_config: Annotated[Optional[Path], typer.Option("--rig-config",
                          help="A rig YAML file (default: configs/rig-<rig>.yaml).")] = None,
) -> None:
    """Capture a session: every view's 20 pattern images and its turntable angle."""
    from pipeline import actions
    from pipeline.report import CaptureProgress

    try:
        with CaptureProgress() as progress:
            path = actions.capture(session, rig=rig, views=views, width=width, seed=seed,
                                   rig_config=rig_config, progress=progress)
    except P3dError as exc:
        _fail(exc)
    typer.echo(f"captured {path}")


def main() -> None:  # pragma: no cover - console entry
    app()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(app())
