"""The export stage: the cloud and the mesh written to ``exports/`` for other tools.

Files are named after the session folder: ``exports/<session>-cloud.<ext>`` for the point
formats and ``exports/<session>-mesh.<ext>`` for the mesh formats (DXF and PLY write
both). Like every stage output they are written to temporaries and renamed into place
when all of them are whole; the stamp stays in ``work/export/``.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from pipeline.colour.carry import from_ply, ply_properties, unpremultiply
from pipeline.colour.space import srgb8_to_linear
from pipeline.errors import StageError
from pipeline.export.outputs import FORMAT_OUTPUTS, OUTPUTS
from pipeline.export.params import ExportParams
from pipeline.formats.dxf import write_dxf
from pipeline.formats.e57 import write_e57
from pipeline.formats.gltf import write_glb
from pipeline.formats.iges import write_iges
from pipeline.formats.obj import write_obj
from pipeline.formats.obj_textured import encode_png, write_mtl, write_textured_obj
from pipeline.formats.ply import read_ply, write_ply
from pipeline.formats.stl import write_stl
from pipeline.formats.tds import write_3ds
from pipeline.formats.tmf import write_3mf
from pipeline.formats.xyz import write_xyz
from pipeline.session import Session
from pipeline.stages import StageContext


def _load_cloud(ctx: StageContext[ExportParams]) -> dict[str, Any]:
    path = ctx.input("fuse", "fused") if ctx.params.cloud == "fused" else ctx.input("simplify", "simplified")
    cloud = read_ply(path)
    points = cloud.get("points")
    if points is None or len(points) == 0:
        raise StageError("the cloud holds no points; nothing to export", path)
    if not np.all(np.isfinite(points)):
        raise StageError("the cloud holds non-finite coordinates", path)
    return {"path": path, **cloud}


def _load_mesh(ctx: StageContext[ExportParams]) -> dict[str, Any]:
    path = ctx.input("mesh", "trimmed" if ctx.params.mesh == "trimmed" else "mesh")
    if not path.is_file():
        if ctx.params.mesh == "trimmed":
            raise StageError(
                "the mesh stage wrote no trimmed mesh (only mesh.method poisson trims); "
                "set export.mesh=watertight or mesh.method=poisson",
                path,
            )
        raise StageError("there is no mesh to export; run `p3d mesh` first", path)
    mesh = read_ply(path)
    vertices, faces = mesh.get("points"), mesh.get("faces")
    if vertices is None or faces is None or len(faces) == 0:
        raise StageError("the mesh holds no faces; nothing to export", path)
    if faces.shape[1] != 3:
        raise StageError(f"the mesh's faces have {faces.shape[1]} corners; the exports need triangles", path)
    if not np.all(np.isfinite(vertices)):
        raise StageError("the mesh holds non-finite coordinates", path)
    normals = mesh.get("normals")
    out: dict[str, Any] = {"path": path, **mesh}
    if normals is not None and not np.all(np.isfinite(normals)):
        out["normals"] = None  # OBJ then computes its own
    return out


def _texture(ctx: StageContext[ExportParams], mesh: dict[str, Any]):
    """The textured mesh of a colour session's mesh (``pipeline.texture``), from its registered views."""
    from pipeline.formats._common import vertex_normals
    from pipeline.fuse.poses import load_poses
    from pipeline.texture.textured import texture_mesh

    session = ctx.session
    # The poses are not a declared input: the fused cloud, and so the mesh, already change with them.
    poses_path = session.stage_dir("register") / "poses.json"
    poses = {v: p.matrix for v, p in load_poses(poses_path, session.view_indices()).items() if p.matrix is not None}
    if not poses:
        raise StageError("no registered view to bake the texture from", poses_path)
    normals = mesh.get("normals")
    if normals is None:
        normals = vertex_normals(mesh["points"], mesh["faces"])
    try:
        return texture_mesh(
            session,
            poses,
            mesh["points"],
            mesh["faces"],
            normals,
            from_ply(mesh),
            ctx.params.texture_max_size,
            ctx.params.texture_texels_per_pixel,
        )
    except ValueError as exc:
        raise StageError(f"cannot texture the mesh: {exc}", mesh["path"]) from exc


def _writers(ctx: StageContext[ExportParams], cloud, mesh, made: dict[str, Any]) -> dict[str, Callable[[Path], Any]]:
    """Output name → a function writing that file to the path it is given. The textured mesh
    and its PNG are made once, on first use, for its four files, and kept in ``made``."""
    p = ctx.params
    name = ctx.session.name
    w: dict[str, Callable[[Path], Any]] = {}

    def textured():
        if "mesh" not in made:
            made["mesh"] = _texture(ctx, mesh)
            made["png"] = encode_png(made["mesh"].image, ctx.spec.output_path(ctx.session, "texture_png", None))
        return made["mesh"]

    def png(path: Path) -> None:
        textured()
        path.write_bytes(made["png"])

    def glb(path: Path) -> None:
        tm = textured()
        write_glb(path, tm.vertices, tm.faces, tm.normals, name=name, uv=tm.uv, texture_png=made["png"])

    if cloud is not None:
        points, normals, grey = cloud["points"], cloud.get("normals"), cloud.get("grey")
        w["dxf_cloud"] = lambda path: write_dxf(path, points=points)
        w["iges"] = lambda path: write_iges(
            path, points, name=name, file_name=OUTPUTS["iges"].format(session=name), description=f"{p.cloud} cloud"
        )
        w["xyz"] = lambda path: write_xyz(path, points, normals)
        cloud_colour = ply_properties(from_ply(cloud))
        w["ply_cloud"] = lambda path: write_ply(
            path,
            points,
            normals=normals,
            grey=grey,
            extra=cloud_colour,
            comments=(f"p3d {p.cloud} cloud, object frame, mm",),
        )
        w["e57"] = lambda path: write_e57(path, points, normals, grey, name=name)
    if mesh is not None:
        vertices, faces, vnormals = mesh["points"], mesh["faces"], mesh.get("normals")
        mesh_colour = from_ply(mesh)
        mesh_props = ply_properties(mesh_colour)
        srgb = None if mesh_colour is None else np.column_stack([mesh_props[c] for c in ("red", "green", "blue")])
        linear = None
        if mesh_colour is not None:  # where no colour was measured, the same neutral grey as the sRGB files
            albedo, weight = unpremultiply(mesh_colour)
            linear = np.where(weight[:, None] > 0, albedo, srgb8_to_linear(np.full(3, 128, np.uint8)))
        w["dxf_mesh"] = lambda path: write_dxf(path, vertices=vertices, faces=faces)
        w["stl"] = lambda path: write_stl(path, vertices, faces, ascii=p.stl_ascii, name=name)
        w["obj"] = lambda path: write_obj(
            path, vertices, faces, vnormals, comments=(f"p3d mesh of {name}, object frame, mm",), colours=srgb
        )
        w["3ds"] = lambda path: write_3ds(path, vertices, faces)
        w["ply_mesh"] = lambda path: write_ply(
            path,
            vertices,
            normals=vnormals,
            grey=mesh.get("grey"),
            faces=faces,
            extra=mesh_props,
            comments=(f"p3d {p.mesh} mesh, object frame, mm",),
        )
        w["glb"] = lambda path: write_glb(path, vertices, faces, vnormals, name=name, colours=linear)
        w["3mf"] = lambda path: write_3mf(path, vertices, faces, name=name)
        w["texture_obj"] = lambda path: write_textured_obj(
            path,
            textured().vertices,
            textured().faces,
            textured().uv,
            textured().normals,
            mtl_name=OUTPUTS["texture_mtl"].format(session=name),
            comments=(f"p3d textured {p.mesh} mesh of {name}, object frame, mm",),
        )
        w["texture_mtl"] = lambda path: write_mtl(path, OUTPUTS["texture_png"].format(session=name))
        w["texture_png"] = png
        w["texture_glb"] = glb
    return w


CLOUD_OUTPUTS = {"dxf_cloud", "iges", "xyz", "ply_cloud", "e57"}


def work(ctx: StageContext[ExportParams]) -> dict[str, Any]:
    """Write every chosen format to its temporary path; the runner renames them together."""
    names = ctx.spec.output_names(ctx.params, ctx.session)
    if not names:
        if "texture" in ctx.params.formats:
            raise StageError("the texture format needs a colour session (session.json names no colour)")
        raise StageError("no export format chosen (export.formats is empty)")
    cloud = _load_cloud(ctx) if CLOUD_OUTPUTS & set(names) else None
    mesh = _load_mesh(ctx) if set(names) - CLOUD_OUTPUTS else None
    made: dict[str, Any] = {}
    writers = _writers(ctx, cloud, mesh, made)
    folder = ctx.session.exports_dir
    seconds: dict[str, float] = {}
    for name in names:
        final = ctx.spec.output_path(ctx.session, name, None)
        started = time.perf_counter()
        try:
            tmp = ctx.output(name)
            writers[name](tmp)
        except OSError as exc:
            # An unwritable or full folder, or exports/ being a file: one line naming it.
            raise StageError(f"cannot write the exports ({exc.strerror or exc})", folder) from exc
        except ValueError as exc:  # data the format cannot hold (too many points, say)
            raise StageError(str(exc).removeprefix(f"{tmp}: "), final) from exc
        seconds[final.name] = round(time.perf_counter() - started, 3)
    metrics: dict[str, Any] = {"files": list(seconds), "seconds": seconds}
    if cloud is not None:
        metrics["points"] = int(len(cloud["points"]))
    if mesh is not None:
        metrics.update(vertices=int(len(mesh["points"])), faces=int(len(mesh["faces"])))
    if "mesh" in made:
        metrics["texture"] = made["mesh"].stats
    elif "texture" in ctx.params.formats and not set(FORMAT_OUTPUTS["texture"]) & set(names):
        metrics["texture"] = "skipped: the session has no colour"
    return metrics


def preflight(session: Session, views: list[int]) -> None:
    """Refuse an exports folder that cannot be written before any stage computes anything."""
    folder = session.exports_dir
    if folder.exists() and not folder.is_dir():
        raise StageError("cannot write the exports: this is a file, not a folder", folder)
    target = folder if folder.is_dir() else session.root
    if not os.access(target, os.W_OK | os.X_OK):
        raise StageError("cannot write the exports (permission denied)", folder)
