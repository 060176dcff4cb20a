"""``p3d capture``: capture a session with a rig (virtual or real), optionally processing as it goes."""

from __future__ import annotations

import contextlib
import sys
from pathlib import Path
from typing import Annotated, Optional

import typer

from pipeline.commands.common import CalibrationOpt, ProfileOpt, SetOpt, fail
from pipeline.errors import P3dError


def capture_command(
    session: Annotated[
        Path,
        typer.Argument(help="The session folder to create (must not hold views yet), or to continue with --resume."),
    ],
    rig: Annotated[
        str,
        typer.Option(
            "--rig",
            help="Which rig captures: configs/rig-<name>.yaml ('sim' is the virtual rig); ignored with --rig-config.",
        ),
    ] = "sim",
    rig_config: Annotated[
        Optional[Path],
        typer.Option(
            "--rig-config",
            help="A rig YAML file (default: configs/rig-<rig>.yaml; on --resume the one recorded in the session).",
        ),
    ] = None,
    views: Annotated[
        Optional[int], typer.Option("--views", help="Number of views around the turn (overrides capture.views).")
    ] = None,
    step: Annotated[
        Optional[float],
        typer.Option("--step", help="Table turn between views in degrees (overrides capture.step_deg)."),
    ] = None,
    width: Annotated[
        Optional[int],
        typer.Option("--width", help="Virtual rig only: camera width in pixels (the height follows 4:3)."),
    ] = None,
    seed: Annotated[
        Optional[int], typer.Option("--seed", help="Virtual rig only: random seed (noise, angle errors).")
    ] = None,
    interactive: Annotated[
        Optional[bool],
        typer.Option(
            "--interactive/--auto",
            help="Turn the table by hand and press Enter per view, or let a motorised table turn (default: capture.mode).",
        ),
    ] = None,
    resume: Annotated[
        bool, typer.Option("--resume", help="Continue an interrupted capture after its last complete view.")
    ] = False,
    process: Annotated[
        bool,
        typer.Option(
            "--process/--no-process",
            help="Decode, triangulate and register each view in the background while the next is captured.",
        ),
    ] = False,
    board: Annotated[
        Optional[str],
        typer.Option(
            "--board",
            help="Capture a calibration session of this chessboard instead of a scan: inner corners "
            "across x down x square mm, e.g. 9x6x20 (interactive; t marks a board on the table).",
        ),
    ] = None,
    pattern_set: Annotated[
        Optional[str],
        typer.Option(
            "--pattern-set",
            help="The pattern set a scan projects: gray10-lineshift8 (default), phase-gray, "
            "gray-colrow-inv (docs/pattern-sets.md).",
        ),
    ] = None,
    pattern: Annotated[
        Optional[list[str]],
        typer.Option(
            "--pattern", help="A parameter of the pattern set, KEY=VALUE (phase-gray: steps=8, period=8); repeatable."
        ),
    ] = None,
    object_pose: Annotated[
        Optional[str],
        typer.Option(
            "--object-pose",
            help="Virtual rig only: how the object rests for this pass: upright (default), "
            "upside-down, on-side, or random:SEED (a stable rest pose); the truth records it.",
        ),
    ] = None,
    colour: Annotated[
        bool,
        typer.Option(
            "--colour",
            help="Virtual rig only: paint the object in colour (hue blotches, a lettered label) and write "
            "each view's colour white image, so that `p3d run` measures its albedo and writes a textured "
            "mesh (docs/colour.md). Renders the whole session at once: not with --resume, --process or --interactive.",
        ),
    ] = False,
    profile: ProfileOpt = None,
    sets: SetOpt = None,
    calibration: CalibrationOpt = None,
) -> None:
    """Capture a session: every view's pattern images and its turntable angle."""
    from capture.run import board_from_text, capture_mode, capture_session, pattern_from_text
    from pipeline.commands.terminal import CaptureProgress

    def say(text: str) -> None:
        typer.echo(text, err=True)

    mode = None if interactive is None else ("interactive" if interactive else "auto")
    try:
        # Interactive mode draws its own status line; a progress bar would fight it.
        board_spec = board_from_text(board) if board is not None else None
        pattern_params = pattern_from_text(pattern) if pattern else None
        interactive_run = capture_mode(session, rig, rig_config, resume, mode) == "interactive"
        with contextlib.nullcontext() if interactive_run else CaptureProgress() as progress:
            result = capture_session(
                session,
                rig=rig,
                views=views,
                width=width,
                seed=seed,
                rig_config=rig_config,
                progress=progress,
                resume=resume,
                mode=mode,
                step_deg=step,
                process=process,
                profile=profile,
                sets=sets or [],
                calibration=calibration,
                say=say,
                board=board_spec,
                pattern_set=pattern_set,
                pattern=pattern_params,
                object_pose=object_pose,
                colour=colour,
            )
    except P3dError as exc:
        fail(exc)
    typer.echo(f"captured {result.path}: {len(result.views)} view(s) written now")
    rep = result.processing
    if rep is not None:
        done = ", ".join(f"{k} {v}" for k, v in sorted(rep.computed.items())) or "nothing"
        if rep.registered and result.last_view_at is not None:
            typer.echo(
                f"processed while capturing ({done} computed); registered cloud of {len(rep.views)} views "
                f"ready {rep.ready_at - result.last_view_at:.1f} s after the last view"
            )
        else:
            typer.echo(
                f"processed while capturing ({done} computed); no registered cloud: "
                + (rep.errors[-1] if rep.errors else "too few views"),
                err=True,
            )
    sys.stdout.flush()
