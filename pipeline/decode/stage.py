"""The decode stage: a view's pattern images → its line observations (.npz)."""

from __future__ import annotations

from typing import Any

from pipeline.decode import decode_view_files
from pipeline.decode.images import check_png_header
from pipeline.errors import SessionError
from pipeline.parallel import DEFAULT_THREADS
from pipeline.session import Session
from pipeline.stages import StageContext, StageSpec, register

SUPPORTED_PATTERN_SETS = ("gray10-lineshift8",)


def raw_inputs(session: Session, view: int | None) -> list:
    assert view is not None
    return [session.view_manifest_path(view), *session.image_paths(view)]


def check_pattern_set(session: Session) -> None:
    manifest = session.manifest
    if manifest.pattern_set not in SUPPORTED_PATTERN_SETS:
        raise SessionError(f"the decode stage handles pattern set {', '.join(SUPPORTED_PATTERN_SETS)}, "
                           f"not {manifest.pattern_set!r}", session.manifest_path, "pattern_set")


def preflight(session: Session, views: list[int]) -> None:
    """Pattern set, and every image's header, before any view is decoded."""
    check_pattern_set(session)
    cam = session.manifest.camera
    for view in views:
        for path in session.image_paths(view):
            check_png_header(path, cam.width, cam.height)


def work(ctx: StageContext) -> dict[str, Any]:
    session, view = ctx.session, ctx.view
    manifest = session.manifest
    check_pattern_set(session)
    # Decoding overlaps reading: each image is worked on as it arrives.
    obs = decode_view_files(session.image_paths(view), manifest.camera.width, manifest.camera.height,
                            ctx.params, projector_width=manifest.projector.width, threads=DEFAULT_THREADS)
    obs.save(ctx.output("observations"))
    return {"observations": int(len(obs.x)), "rejected": {k: int(v) for k, v in obs.rejected.items()}}


SPEC = register(StageSpec(
    name="decode", per_view=True, needs=(),
    outputs={"observations": "view-{view}.npz"},
    work=work, raw_inputs=raw_inputs, preflight=preflight,
    description="Decode each view's Gray code and line shifts into sub-pixel observations.",
))
