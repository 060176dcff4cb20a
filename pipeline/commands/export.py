"""``p3d export SESSION [--format F …] [--ascii-stl]``: the export stage with its own options."""

from __future__ import annotations

from typing import Annotated, Optional

import typer

from pipeline.commands.common import (
    CalibrationOpt,
    ForceOpt,
    NoWaitOpt,
    ProfileOpt,
    SessionArg,
    SetOpt,
    fail,
    say_waiting,
)
from pipeline.errors import ConfigError, P3dError


def format_overrides(formats: list[str] | None, ascii_stl: bool) -> list[str]:
    """``--set`` overrides for the chosen formats (checked against the known ones)."""
    from pipeline.export.outputs import ALL_FORMATS

    sets = []
    if formats:
        chosen = [f.strip().lower() for f in formats]
        unknown = [f for f in chosen if f not in ALL_FORMATS]
        if unknown:
            raise ConfigError(
                f"unknown export format {unknown[0]!r}; known formats: {', '.join(ALL_FORMATS)}", key="--format"
            )
        sets.append(f"export.formats=[{', '.join(dict.fromkeys(chosen))}]")
    if ascii_stl:
        sets.append("export.stl_ascii=true")
    return sets


def export_command(
    session: SessionArg,
    formats: Annotated[
        Optional[list[str]],
        typer.Option(
            "--format",
            "-f",
            help="A format to write (dxf, stl, iges, obj, 3ds, xyz, ply, e57, glb, 3mf, texture); may be "
            "repeated. Default: export.formats from the config (the first seven, and texture: a colour "
            "session's textured mesh).",
        ),
    ] = None,
    ascii_stl: Annotated[bool, typer.Option("--ascii-stl", help="Write ASCII STL instead of binary.")] = False,
    profile: ProfileOpt = None,
    sets: SetOpt = None,
    force: ForceOpt = False,
    calibration: CalibrationOpt = None,
    no_wait: NoWaitOpt = False,
) -> None:
    """Write the cloud and the mesh to SESSION/exports/ (the files are named after the session)."""
    from pipeline import actions
    from pipeline.commands.terminal import StageProgress, print_results

    try:
        extra = format_overrides(formats, ascii_stl)
        with StageProgress() as progress:
            results = actions.run(
                session,
                ["export"],
                profile=profile,
                sets=list(sets or []) + extra,
                force=force,
                calibration=calibration,
                progress=progress,
                wait=not no_wait,
                on_wait=say_waiting,
            )
    except P3dError as exc:
        fail(exc)
    print_results(results)
    for name in results[-1].metrics.get("files", []):
        typer.echo(f"{'':<10} {session / 'exports' / name}")
    tex = results[-1].metrics.get("texture")
    if isinstance(tex, dict) and "texel_mm" in tex:
        w, h = tex["texture_size"]
        typer.echo(
            f"texture    {w}x{h} texels, {tex['texel_mm']:.3f} mm per texel; camera pixel on the surface "
            f"{tex['camera_pixel_mm']:.3f} mm ({tex['texels_per_camera_pixel']:.2f} texels per pixel)"
        )
