"""``p3d import``: turn a capture made by another tool into a p3d session folder."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from pipeline.commands.common import fail
from pipeline.errors import P3dError, SessionError


def import_command(
    source: Annotated[Path, typer.Argument(help="The foreign capture folder (it is only read).", show_default=False)],
    dest: Annotated[
        Path, typer.Argument(help="The new session folder to create; it must not exist.", show_default=False)
    ],
    kind: Annotated[
        str,
        typer.Option(
            "--kind",
            help="The tool that made the capture: kamino410 "
            "(kamino410/procam-calibration: capture_N/ folders and "
            "calibration_result.xml) or slstudio (SLStudio: a frameSeq_NN "
            "sequence or calseqN/ folders, with calibration.xml).",
        ),
    ] = "kamino410",
    projector: Annotated[
        str, typer.Option("--projector", help="The projector's size in pattern pixels, WIDTHxHEIGHT.")
    ] = "1024x768",
    projector_scale: Annotated[
        float,
        typer.Option(
            "--projector-scale",
            help="Projector pixels of the capture's calibration per pattern pixel (2 for the tool's sample data).",
        ),
    ] = 2.0,
    board: Annotated[
        str,
        typer.Option(
            "--board",
            help="The chessboard's inner corners, COLUMNSxROWS "
            "(slstudio: 13x9 of 10 mm unless --board or --square-mm is given).",
        ),
    ] = "9x7",
    square_mm: Annotated[
        float, typer.Option("--square-mm", help="The chessboard's square side, in the calibration's length unit.")
    ] = 75.0,
    codec: Annotated[
        str | None,
        typer.Option(
            "--codec",
            help="slstudio: the sequence's codec, gray, 2x3 or 3ps (default: from the frame count, 12, 6 or 3).",
        ),
    ] = None,
    calibration_xml: Annotated[
        Path | None,
        typer.Option(
            "--calibration-xml",
            help="slstudio: its calibration.xml (default: beside the frames, else ../calibration/).",
        ),
    ] = None,
    projector_distortion: Annotated[
        str,
        typer.Option(
            "--projector-distortion",
            help="slstudio: 'ignored' "
            "writes the projector's distortion as zero, as SLStudio triangulates; "
            "'xml' keeps the file's kp.",
        ),
    ] = "ignored",
) -> None:
    """Import a foreign capture as a new calibration session (written whole or not at all)."""
    from typing import Any

    from pipeline.importers import IMPORTERS

    try:
        if kind not in IMPORTERS:
            raise SessionError(f"unknown capture kind {kind!r}; known: {', '.join(IMPORTERS)}", source)
        importer: Any = IMPORTERS[kind]  # each importer takes its own options
        if kind == "slstudio":  # its board defaults to the example's (13 x 9 inner corners, 10 mm)
            chosen = {"type": "chessboard", "inner_corners": list(_pair(board, "--board")), "square_mm": square_mm}
            out = importer(
                source,
                dest,
                codec=codec,
                calibration_xml=calibration_xml,
                projector_distortion=projector_distortion,
                board=chosen if (board, square_mm) != ("9x7", 75.0) else None,
            )
        else:
            out = importer(
                source,
                dest,
                projector_size=_pair(projector, "--projector"),
                projector_scale=projector_scale,
                inner_corners=_pair(board, "--board"),
                square_mm=square_mm,
            )
    except P3dError as exc:
        fail(exc)
    typer.echo(f"imported {source} as {out}")


def _pair(text: str, option: str) -> tuple[int, int]:
    """``"1024x768"`` → (1024, 768); a usage error otherwise."""
    parts = text.lower().split("x")
    if len(parts) != 2 or not all(p.strip().isdigit() and int(p) > 0 for p in parts):
        raise typer.BadParameter(f"expected two positive integers as AxB, got {text!r}", param_hint=option)
    return int(parts[0]), int(parts[1])
