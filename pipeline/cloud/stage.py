"""The cloud stage: a view's observations → its point cloud (camera frame, PLY)."""

from __future__ import annotations

from typing import Any

from pipeline.cloud.build import build_cloud
from pipeline.decode.observations import Observations
from pipeline.formats.ply import write_ply
from pipeline.stages import StageContext, StageSpec, register


def work(ctx: StageContext) -> dict[str, Any]:
    obs = Observations.load(ctx.input("decode", "observations", ctx.view))
    cloud = build_cloud(obs.x, obs.y, obs.column, obs.quality, obs.white, ctx.session.calibration, ctx.params)
    write_ply(ctx.output("cloud"), cloud.points, normals=cloud.normals, grey=cloud.grey,
              comments=("p3d cloud, camera frame, mm",))
    return {"points": int(len(cloud.points)), **{k: v for k, v in cloud.stats.items()}}


SPEC = register(StageSpec(
    name="cloud", per_view=True, needs=("decode",),
    outputs={"cloud": "view-{view}.ply"},
    work=work, uses_calibration=True,
    description="Triangulate each view's observations into a point cloud in the camera frame.",
))
