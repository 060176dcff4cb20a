"""The simplify stage: the fused cloud → fewer points (``work/simplify/simplified.ply``, object frame)."""

from __future__ import annotations

from typing import Any

import numpy as np

from pipeline.colour.carry import from_ply, ply_properties
from pipeline.errors import StageError
from pipeline.formats.ply import read_ply, write_ply
from pipeline.simplify.params import SimplifyParams
from pipeline.simplify.simplify import simplify_cloud
from pipeline.stages import StageContext


def work(ctx: StageContext[SimplifyParams]) -> dict[str, Any]:
    path = ctx.input("fuse", "fused")
    cloud = read_ply(path)
    points, normals = cloud.get("points"), cloud.get("normals")
    if points is None or len(points) == 0:
        raise StageError("fused cloud holds no points; nothing to simplify", path)
    if normals is None:
        raise StageError("fused cloud has no normals (nx, ny, nz); the clusters' normals are oriented by them", path)
    if not (np.all(np.isfinite(points)) and np.all(np.isfinite(normals))):
        raise StageError("fused cloud holds non-finite coordinates or normals", path)
    result = simplify_cloud(points, normals, cloud.get("grey"), ctx.params, colour=from_ply(cloud))
    c = result.cloud
    write_ply(
        ctx.output("simplified"),
        c.points,
        normals=c.normals,
        grey=c.grey,
        extra={"cluster_size": c.size.astype(np.int32), **ply_properties(c.colour)},
        comments=(f"p3d simplified cloud ({ctx.params.method}), object frame, mm",),
    )
    return result.stats
