"""The decode stage: a view's pattern images → its observations (.npz).

The session's pattern set (``pipeline.patterns``, named in session.json) decodes its own
images: line centres, stripe edges or per-pixel phase.
"""

from __future__ import annotations

from typing import Any

from pipeline.decode.images import check_png_header
from pipeline.errors import SessionError
from pipeline.session import Session
from pipeline.stages import StageContext, StageSpec, register


def raw_inputs(session: Session, view: int | None) -> list:
    assert view is not None
    return [session.view_manifest_path(view), *session.image_paths(view)]


def check_pattern_set(session: Session) -> None:
    """A scan's pattern set with valid parameters (SessionError naming session.json's key)."""
    manifest = session.manifest
    codec = session.codec
    if manifest.kind != "scan" or "scan" not in codec.kinds:
        raise SessionError(f"the decode stage decodes scans; this is a {manifest.kind} session of pattern set "
                           f"{manifest.pattern_set!r}", session.manifest_path,
                           "kind" if manifest.kind != "scan" else "pattern_set")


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
    obs = session.codec.decode_files(session.image_paths(view), manifest.camera.width, manifest.camera.height,
                                     ctx.params)
    obs.save(ctx.output("observations"))
    return {"observations": int(len(obs.x)), "kind": obs.kind, "pattern_set": session.codec.describe(),
            "rejected": {k: int(v) for k, v in obs.rejected.items()}}


SPEC = register(StageSpec(
    name="decode", version=6, per_view=True, needs=(),  # 6: pattern sets from the registry, observations carry their kind (5: equally bright shift images are not dominant)
    outputs={"observations": "view-{view}.npz"},
    work=work, raw_inputs=raw_inputs, preflight=preflight,
    description="Decode each view's pattern images (the session's pattern set) into sub-pixel observations.",
))
