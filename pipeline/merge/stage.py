"""The merge's own stages: ``align`` (``work/align/alignment.json``) and ``fuse`` (``work/fuse/fused.ply``).

``alignment.json`` holds, per pass, its placement (4, 4: its object frame → the merged frame, the
first pass's), how well it overlaps, or why it was left out; per used view its camera → merged
pose; and the lengths the alignment worked at, all measured on the passes.
"""

from __future__ import annotations

import json
import time
from typing import Any

import numpy as np

from pipeline.cache import open_input, write_json_atomic
from pipeline.errors import StageError
from pipeline.formats.ply import write_ply
from pipeline.fuse.fusion import FusionSettings, fuse_views, median_spacing
from pipeline.fuse.params import FuseParams
from pipeline.fuse.poses import check_pose_matrix
from pipeline.fuse.stage import read_view_cloud
from pipeline.fuse.weighted import view_in_object_frame
from pipeline.merge.align import MergeAlignment, align_passes
from pipeline.merge.params import AlignParams
from pipeline.merge.passes import load_pass
from pipeline.registry import STAGES
from pipeline.stages import StageContext

ALIGNMENT_FORMAT = "p3d-merge-alignment/1"


def _matrix(m: np.ndarray | None) -> list[list[float]] | None:
    return None if m is None else [[float(x) for x in row] for row in m]


def alignment_document(result: MergeAlignment, passes) -> dict[str, Any]:
    """``alignment.json`` of an alignment (``passes``: the PassData in manifest order)."""
    out = []
    for k, (p, a) in enumerate(zip(passes, result.passes)):
        entry: dict[str, Any] = {
            "index": k,
            "session": p.name,
            "status": "aligned" if a.matrix is not None else "excluded",
            "reason": a.reason,
            "matrix": _matrix(a.matrix),
            "overlap": None if not np.isfinite(a.overlap) else round(float(a.overlap), 6),
            "rms_mm": None if not np.isfinite(a.rms_mm) else round(float(a.rms_mm), 6),
            "pair_inliers": a.pair_inliers,
            "candidates": a.candidates,
            "seconds": round(a.seconds, 3),
            "views": [{"index": v, "matrix": _matrix(result.view_poses.get((k, v)))} for v in p.views],
            "skipped_views": [{"index": v, "reason": r} for v, r in sorted(p.skipped.items())],
        }
        out.append(entry)
    return {
        "format": ALIGNMENT_FORMAT,
        "frame": f"object frame of {passes[0].name}",
        "passes": out,
        "scales_mm": result.scales.as_dict(),
        "joint": result.joint,
        "seconds": {k: round(v, 3) for k, v in result.seconds.items()},
    }


def align_work(ctx: StageContext[AlignParams]) -> dict[str, Any]:
    session = ctx.session
    passes = []
    for rel, s in session.passes:  # type: ignore[attr-defined]
        try:
            passes.append(load_pass(s, rel))
        except StageError as exc:  # a pass with nothing registered: name the manifest and the pass too
            raise StageError(f"pass {rel}: {exc}", session.manifest_path) from None
    result = align_passes(passes, ctx.params)
    left_out = [(p.name, a.reason) for p, a in zip(passes, result.passes) if a.matrix is None]
    if len(left_out) == len(passes) - 1:
        name, reason = left_out[0]
        raise StageError(f"pass {name} cannot be merged: it {reason}", session.manifest_path)
    doc = alignment_document(result, passes)
    write_json_atomic(ctx.output("alignment"), doc)
    return {
        "passes": [
            {"session": e["session"], "status": e["status"], "overlap": e["overlap"], "rms_mm": e["rms_mm"]}
            for e in doc["passes"]
        ],
        "warnings": [f"pass {name} left out: it {reason}" for name, reason in left_out],
        "scales_mm": doc["scales_mm"],
        "joint": result.joint,
        "seconds": doc["seconds"],
    }


def load_alignment(path) -> dict[str, Any]:
    """``alignment.json``, read through the runner's watch; StageError naming it when unreadable."""
    try:
        with open_input(path) as f:
            doc = json.loads(f.read().decode("utf-8"))
    except (OSError, ValueError) as exc:
        raise StageError(f"cannot read the alignment ({exc})", path) from None
    if not isinstance(doc, dict) or doc.get("format") != ALIGNMENT_FORMAT:
        raise StageError(f"not an alignment (format must be {ALIGNMENT_FORMAT!r})", path, "format")
    return doc


def fuse_work(ctx: StageContext[FuseParams]) -> dict[str, Any]:
    params = ctx.params
    started = time.perf_counter()
    path = ctx.input("align", "alignment")
    doc = load_alignment(path)
    sessions = dict(ctx.session.passes)  # type: ignore[attr-defined]
    clouds, used = [], []
    for k, entry in enumerate(doc["passes"]):
        if entry["status"] != "aligned":
            continue
        session = sessions[entry["session"]]
        for n, view in enumerate(entry["views"]):
            if view["matrix"] is None:
                continue
            T = check_pose_matrix(view["matrix"], path, f"passes[{k}].views[{n}].matrix")
            cloud = read_view_cloud(STAGES["cloud"].output_path(session, "cloud", view["index"]))
            if cloud is None:
                continue
            clouds.append(
                view_in_object_frame(
                    cloud["points"], cloud["normals"], cloud.get("grey"), T, params.min_weight, params.weighting
                )
            )
            used.append({"pass": k, "view": view["index"]})
    if not clouds:
        raise StageError("no view of any pass is left to fuse", path)
    loaded = time.perf_counter()
    spacing = median_spacing(clouds[0].points) if len(clouds[0]) > 1 else 1.0
    settings = FusionSettings.from_params(params, spacing)
    result = fuse_views(clouds, settings)
    c = result.cloud
    write_ply(
        ctx.output("fused"),
        c.points,
        normals=c.normals,
        grey=c.grey,
        extra={"fused": result.fused, "weight": c.weight.astype(np.float32)},
        comments=(f"p3d merged cloud of {len(doc['passes'])} passes, {doc['frame']}, mm",),
    )
    return {
        "views": used,
        "points_in": int(sum(len(x) for x in clouds)),
        "points": int(len(c)),
        "fused_points": int(result.fused.sum()),
        "spacing_mm": round(spacing, 5),
        "radius_mm": round(settings.radius_mm, 5),
        "band_um": round(result.band_mm * 1e3, 2) if np.isfinite(result.band_mm) else None,
        "seconds": {"load": round(loaded - started, 3), "fuse": round(time.perf_counter() - loaded, 3)},
    }
