"""The fuse stage: registered per-view clouds → one fused cloud (``work/fuse/fused.ply``, object frame)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.colour.carry import from_ply, ply_properties
from pipeline.errors import StageError
from pipeline.formats.ply import read_ply, write_ply
from pipeline.fuse.fusion import FusionSettings, fuse_views, median_spacing
from pipeline.fuse.params import FuseParams
from pipeline.fuse.poses import load_poses
from pipeline.fuse.weighted import WeightedCloud, view_in_object_frame
from pipeline.stages import StageContext


def read_view_cloud(path: Path) -> dict[str, np.ndarray] | None:
    """A view's cloud (points, normals, grey), or None when it holds no points.

    Raises StageError naming the file when it has points but no normals (fusion moves
    points along their normals) or non-finite values.
    """
    cloud = read_ply(path)
    points = cloud.get("points")
    if points is None or len(points) == 0:
        return None
    normals = cloud.get("normals")
    if normals is None:
        raise StageError("cloud has no normals (nx, ny, nz); fusion moves points along their normals", path)
    if not (np.all(np.isfinite(points)) and np.all(np.isfinite(normals))):
        raise StageError("cloud holds non-finite coordinates or normals", path)
    return cloud


def load_views(ctx: StageContext[FuseParams], params: FuseParams) -> tuple[list[int], list[WeightedCloud], list[dict]]:
    """The registered, non-empty views in order, in the object frame; and the skipped ones with why."""
    poses_path = ctx.input("register", "poses")
    poses = load_poses(poses_path, ctx.views)
    used, clouds, skipped = [], [], []
    for v in ctx.views:
        pose = poses[v]
        if pose.status != "registered":
            skipped.append({"view": v, "reason": f"excluded by register: {pose.reason or 'no reason given'}"})
            continue
        cloud = read_view_cloud(ctx.input("cloud", "cloud", v))
        if cloud is None:
            skipped.append({"view": v, "reason": "empty cloud"})
            continue
        used.append(v)
        assert pose.matrix is not None  # a registered view has its pose
        clouds.append(
            view_in_object_frame(
                cloud["points"],
                cloud["normals"],
                cloud.get("grey"),
                pose.matrix,
                params.min_weight,
                params.weighting,
                colour=from_ply(cloud),
            )
        )
    return used, clouds, skipped


def work(ctx: StageContext[FuseParams]) -> dict[str, Any]:
    params = ctx.params
    started = time.perf_counter()
    used, clouds, skipped = load_views(ctx, params)
    if not clouds:
        why = "; ".join(f"view {s['view']:03d}: {s['reason']}" for s in skipped) or "the session has no views"
        raise StageError(f"no view is left to fuse ({why})", ctx.input("register", "poses"))
    loaded = time.perf_counter()
    # The radius follows the sampling: any first view stands for all (one rig, one resolution).
    spacing = median_spacing(clouds[0].points) if len(clouds[0]) > 1 else 1.0
    settings = FusionSettings.from_params(params, spacing)
    result = fuse_views(clouds, settings)
    fused = time.perf_counter()
    c = result.cloud
    write_ply(
        ctx.output("fused"),
        c.points,
        normals=c.normals,
        grey=c.grey,
        extra={"fused": result.fused, "weight": c.weight.astype(np.float32), **ply_properties(c.colour)},
        comments=("p3d fused cloud, object frame, mm",),
    )
    return {
        "views": used,
        "skipped": skipped,
        "warnings": [f"view {x['view']:03d} skipped: {x['reason']}" for x in skipped],
        "points_in": int(sum(len(x) for x in clouds)),
        "points": int(len(c)),
        "fused_points": int(result.fused.sum()),
        "cleaned": result.cleaned,
        "spacing_mm": round(spacing, 5),
        "radius_mm": round(settings.radius_mm, 5),
        "band_um": round(result.band_mm * 1e3, 2) if np.isfinite(result.band_mm) else None,
        "steps": [dict(view=v, **s.as_dict()) for v, s in zip(used[1:], result.steps)],
        "seconds": {
            "load": round(loaded - started, 3),
            "fuse": round(fused - loaded, 3),
            "write": round(time.perf_counter() - fused, 3),
        },
    }
