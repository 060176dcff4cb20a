"""The decode stage: a view's pattern images → its observations (.npz).

The session's pattern set (``pipeline.patterns``, named in session.json) decodes its own
images: line centres, stripe edges or per-pixel phase.
"""

from __future__ import annotations

from typing import Any

from pipeline.decode.images import check_png_header
from pipeline.decode.params import DecodeParams
from pipeline.errors import SessionError, StageError
from pipeline.parallel import DEFAULT_THREADS
from pipeline.session import Session
from pipeline.stages import StageContext


def check_pattern_set(session: Session) -> None:
    """A scan's pattern set with valid parameters (SessionError naming session.json's key)."""
    manifest = session.manifest
    codec = session.codec
    if manifest.kind != "scan" or "scan" not in codec.kinds:
        raise SessionError(
            f"the decode stage decodes scans; this is a {manifest.kind} session of pattern set "
            f"{manifest.pattern_set!r}",
            session.manifest_path,
            "kind" if manifest.kind != "scan" else "pattern_set",
        )


def preflight(session: Session, views: list[int]) -> None:
    """Pattern set, and every image's header, before any view is decoded."""
    check_pattern_set(session)
    cam = session.manifest.camera
    for view in views:
        for path in session.image_paths(view):
            check_png_header(path, cam.width, cam.height)


def work(ctx: StageContext[DecodeParams]) -> dict[str, Any]:
    session, view = ctx.session, ctx.view
    assert view is not None  # decode is a per-view stage
    manifest = session.manifest
    check_pattern_set(session)
    # Decoding overlaps reading: each image is worked on as it arrives.
    obs = session.codec.decode_files(
        session.image_paths(view), manifest.camera.width, manifest.camera.height, ctx.params, threads=DEFAULT_THREADS
    )
    if obs.valid_pixels == 0:  # an all-black or saturated view: a capture fault, not an empty scene
        raise StageError(
            "no pixel of the view has contrast: the white image is nowhere brighter than the black "
            f"one by decode.min_contrast ({ctx.params.min_contrast:g} grey levels); check the "
            "projector and the exposure",
            session.image_path(view, 0),
        )
    obs.save(ctx.output("observations"))
    return {
        "observations": int(len(obs.x)),
        "kind": obs.kind,
        "pattern_set": session.codec.describe(),
        "rejected": {k: int(v) for k, v in obs.rejected.items()},
    }
