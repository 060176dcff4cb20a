"""The mesh stage: the simplified cloud → ``work/mesh/mesh.ply`` (object frame, mm).

Poisson also writes ``work/mesh/trimmed.ply``: the same surface without the faces far from
any sample. ``mesh.ply`` stays watertight and carries each vertex's distance to the nearest
sample as the property ``support`` (mm), so a later step can tell measured from bridged.
"""

from __future__ import annotations

from typing import Any

from pipeline.colour.carry import ColourSamples, from_ply, ply_properties
from pipeline.errors import StageError
from pipeline.formats.ply import read_ply, write_ply
from pipeline.mesh.inputs import check_cloud
from pipeline.mesh.params import MeshParams
from pipeline.mesh.reconstruct import Surface, reconstruct
from pipeline.stages import StageContext


def _write(path, surface: Surface, comment: str, samples=None) -> None:
    """samples : the coloured cloud's ``ColourSamples`` or None: each vertex then takes the
    blend of its nearest samples' colours (``pipeline.colour.carry``)."""
    colour = None if samples is None else samples.at(surface.vertices)
    write_ply(
        path,
        surface.vertices,
        normals=surface.normals,
        grey=surface.grey,
        faces=surface.faces,
        extra={"support": surface.support.astype("f4"), **ply_properties(colour)},
        comments=(comment,),
    )


def work(ctx: StageContext[MeshParams]) -> dict[str, Any]:
    path = ctx.input("simplify", "simplified")
    cloud = read_ply(path)
    points, normals = cloud.get("points"), cloud.get("normals")
    check_cloud(points, normals, path, needs_normals=True)
    assert points is not None and normals is not None  # check_cloud raised otherwise
    params = ctx.params
    result = reconstruct(points, normals, cloud.get("grey"), params)
    if len(result.mesh.faces) == 0:
        raise StageError(f"{params.method} found no surface in the simplified cloud", path)
    result = _finished(result, params)
    colour = from_ply(cloud)
    samples = None if colour is None else ColourSamples(points, colour)
    _write(
        ctx.output("mesh"),
        result.mesh,
        f"p3d mesh ({params.method}), object frame, mm; support = distance to the nearest sample, mm",
        samples,
    )
    if result.trimmed is not None:
        _write(
            ctx.output("trimmed"),
            result.trimmed,
            f"p3d mesh ({params.method}) trimmed beyond {params.trim_spacings} sample spacings, object frame, mm",
            samples,
        )
    return result.stats


def _finished(result, params: MeshParams):
    """The reconstruction with the finishing steps applied to each surface (none by default)."""
    from pipeline.mesh.finish import finish, is_active

    if not is_active(params):
        return result
    result.mesh, stats = finish(result.mesh, params)
    result.stats["finish"] = {"mesh": stats}
    if result.trimmed is not None:
        result.trimmed, stats = finish(result.trimmed, params)
        result.stats["finish"]["trimmed"] = stats
    return result
