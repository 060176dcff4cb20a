"""``p3d merge``: several passes of one object (turned over between them) aligned and merged into one model."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from pipeline.commands.common import ForceOpt, NoWaitOpt, ProfileOpt, SetOpt, fail, say_waiting
from pipeline.errors import P3dError


def merge_command(
    out: Annotated[
        Path, typer.Argument(help="The merge folder to write (merge.json, work/, exports/).", show_default=False)
    ],
    sessions: Annotated[
        Optional[list[Path]],
        typer.Argument(
            help="The passes, each a session; the first stays fixed (every output is in its object frame). "
            "Leave out to rerun the merge OUT names.",
            show_default=False,
        ),
    ] = None,
    start: Annotated[
        Optional[str],
        typer.Option(
            "--from", help="First merge stage to run: align, fuse, simplify, mesh, export, render (default: align)."
        ),
    ] = None,
    stop: Annotated[Optional[str], typer.Option("--to", help="Last merge stage to run (default: render).")] = None,
    profile: ProfileOpt = None,
    sets: SetOpt = None,
    force: ForceOpt = False,
    no_wait: NoWaitOpt = False,
) -> None:
    """Align passes of one object with no prior pose and merge them: fused cloud, mesh, exports (docs/merge.md)."""
    from pipeline.commands.terminal import StageProgress, print_results
    from pipeline.merge.run import merge

    try:
        with StageProgress() as progress:
            results = merge(
                out,
                sessions or None,
                start,
                stop,
                profile=profile,
                sets=sets or [],
                force=force,
                progress=progress,
                wait=not no_wait,
                on_wait=say_waiting,
                pass_progress=progress,
            )
        print_results(results)
    except P3dError as exc:
        fail(exc)
    for r in results:
        if r.stage == "align":
            for p in r.metrics.get("passes", []):
                typer.echo(
                    f"pass {p['session']}: {p['status']}"
                    + (
                        f", overlap {p['overlap']:.1%}, residual {p['rms_mm'] * 1e3:.1f} µm"
                        if p["status"] == "aligned" and p["rms_mm"] is not None
                        else ""
                    )
                )
    typer.echo(f"merged {out}: exports in {out / 'exports'}")
