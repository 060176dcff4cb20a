"""The render stage: PNG previews of the result in three display modes (``work/render/``).

Reads ``work/mesh/mesh.ply`` (wireframe, surface) and the fused or simplified cloud
(points), all in the object frame, mm; writes ``<mode>-<view>.png`` for the configured
modes and viewpoints and ``contact-sheet.png``. Offscreen: Embree ray casting and numpy
z-buffers, no display server, no GPU.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from pipeline.cache import write_bytes_atomic
from pipeline.errors import StageError
from pipeline.formats.ply import read_ply
from pipeline.render.params import RenderParams
from pipeline.render.points import point_spacing
from pipeline.render.previews import Cloud, Mesh, render_previews
from pipeline.render.sheet import encode_png
from pipeline.stages import StageContext


def read_mesh(path: Path) -> Mesh:
    """The mesh stage's output as triangles; a missing, empty or inconsistent file is a StageError."""
    if not path.is_file():
        raise StageError("mesh is missing; run `p3d mesh` first", path)
    data = read_ply(path)
    vertices, faces = data.get("points"), data.get("faces")
    if vertices is None or len(vertices) == 0 or faces is None or len(faces) == 0:
        raise StageError("mesh holds no faces; nothing to draw in wireframe or surface mode", path)
    if faces.shape[1] > 3:  # polygons as fans: (0, k, k + 1)
        k = faces.shape[1]
        faces = np.concatenate([faces[:, [0, i, i + 1]] for i in range(1, k - 1)])
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise StageError(f"mesh faces index vertices outside 0 … {len(vertices) - 1}", path)
    normals, support = data.get("normals"), data.get("support")
    if not np.all(np.isfinite(vertices)) or (normals is not None and not np.all(np.isfinite(normals))):
        raise StageError("mesh holds non-finite vertex coordinates or normals", path)
    return Mesh(vertices, faces.astype(np.int64), normals, support)


def read_cloud(path: Path, name: str) -> Cloud:
    """A cloud PLY (points, optional normals and grey); missing, empty or non-finite is a StageError."""
    if not path.is_file():
        raise StageError(f"{name} cloud is missing", path)
    data = read_ply(path)
    points = data.get("points")
    if points is None or len(points) == 0:
        raise StageError(f"{name} cloud holds no points; nothing to draw in points mode", path)
    normals = data.get("normals")
    if not np.all(np.isfinite(points)) or (normals is not None and not np.all(np.isfinite(normals))):
        raise StageError(f"{name} cloud holds non-finite coordinates or normals", path)
    return Cloud(points, normals, data.get("grey"), name)


def work(ctx: StageContext[RenderParams]) -> dict[str, Any]:
    params = ctx.params
    mesh = cloud = bridged_mm = None
    if {"wireframe", "surface"} & set(params.modes):
        mesh = read_mesh(ctx.input("mesh", "mesh"))
    if "points" in params.modes:
        source = ("fuse", "fused") if params.cloud == "fused" else ("simplify", "simplified")
        cloud = read_cloud(ctx.input(*source), params.cloud)
    if "surface" in params.modes and mesh is not None and mesh.support is not None and params.bridged_spacings > 0:
        # The mesh is made from the simplified cloud: its spacing is the scale of "far from the data".
        data = (
            cloud
            if params.cloud == "simplified" and cloud is not None
            else read_cloud(ctx.input("simplify", "simplified"), "simplified")
        )
        bridged_mm = params.bridged_spacings * point_spacing(data.points)
    result = render_previews(params, mesh, cloud, title=f"p3d previews: {ctx.session.root.name}", bridged_mm=bridged_mm)
    for (mode, view), image in result.pictures.items():
        path = ctx.output(f"{mode}-{view}")
        write_bytes_atomic(path, encode_png(image, str(path)), durable=False)
    path = ctx.output("contact_sheet")
    write_bytes_atomic(path, encode_png(result.sheet, str(path)), durable=False)
    return result.stats
