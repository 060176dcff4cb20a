"""The mesh stage: the simplified cloud → ``work/mesh/mesh.ply`` (object frame, mm).

Poisson also writes ``work/mesh/trimmed.ply``: the same surface without the faces far from
any sample. ``mesh.ply`` stays watertight and carries each vertex's distance to the nearest
sample as the property ``support`` (mm), so a later step can tell measured from bridged.
"""

from __future__ import annotations

from typing import Any

from pipeline.errors import StageError
from pipeline.formats.ply import read_ply, write_ply
from pipeline.mesh.inputs import check_cloud
from pipeline.mesh.params import MeshParams
from pipeline.mesh.reconstruct import Surface, reconstruct
from pipeline.stages import StageContext, StageSpec, register


def _write(path, surface: Surface, comment: str) -> None:
    write_ply(path, surface.vertices, normals=surface.normals, grey=surface.grey, faces=surface.faces,
              extra={"support": surface.support.astype("f4")}, comments=(comment,))


def work(ctx: StageContext) -> dict[str, Any]:
    path = ctx.input("simplify", "simplified")
    cloud = read_ply(path)
    points, normals = cloud.get("points"), cloud.get("normals")
    check_cloud(points, normals, path, needs_normals=True)
    params: MeshParams = ctx.params
    result = reconstruct(points, normals, cloud.get("grey"), params)
    if len(result.mesh.faces) == 0:
        raise StageError(f"{params.method} found no surface in the simplified cloud", path)
    _write(ctx.output("mesh"), result.mesh, f"p3d mesh ({params.method}), object frame, mm; support = "
                                            "distance to the nearest sample, mm")
    if result.trimmed is not None:
        _write(ctx.output("trimmed"), result.trimmed,
               f"p3d mesh ({params.method}) trimmed beyond {params.trim_spacings} sample spacings, object "
               "frame, mm")
    return result.stats


def _active(params: MeshParams) -> tuple[str, ...]:
    return ("mesh", "trimmed") if params.method == "poisson" else ("mesh",)


SPEC = register(StageSpec(
    name="mesh", per_view=False, needs=("simplify",),
    outputs={"mesh": "mesh.ply", "trimmed": "trimmed.ply"},
    work=work, active_outputs=_active,
    description="Mesh the simplified cloud: screened Poisson (watertight, plus a copy trimmed to the data), "
                "Crust, Cocone or ball pivoting.",
))
