"""The cloud stage: a view's observations → its point cloud (camera frame, PLY)."""

from __future__ import annotations

from typing import Any

from pipeline.cloud.build import build_cloud
from pipeline.cloud.params import CloudParams
from pipeline.colour.carry import ply_properties
from pipeline.colour.view import view_colour
from pipeline.decode.observations import Observations
from pipeline.formats.ply import write_ply
from pipeline.stages import StageContext


def work(ctx: StageContext[CloudParams]) -> dict[str, Any]:
    obs = Observations.load(ctx.input("decode", "observations", ctx.view))
    cloud = build_cloud(
        obs.x,
        obs.y,
        obs.column,
        obs.quality,
        obs.white,
        ctx.session.calibration,
        ctx.params,
        grid_column=obs.grid_column(),
    )
    assert ctx.view is not None  # a per-view stage
    colour, colour_stats = view_colour(ctx.session, ctx.view, cloud.points, cloud.normals, cloud.grey)
    write_ply(
        ctx.output("cloud"),
        cloud.points,
        normals=cloud.normals,
        grey=cloud.grey,
        extra=ply_properties(colour),
        comments=("p3d cloud, camera frame, mm",),
    )
    return {"points": int(len(cloud.points)), **{k: v for k, v in cloud.stats.items()}, **colour_stats}
