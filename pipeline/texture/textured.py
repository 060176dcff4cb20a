"""A colour session's mesh with a UV atlas and its baked albedo texture (the export's ``texture``)."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pipeline.colour.carry import unpremultiply
from pipeline.colour.space import srgb8
from pipeline.texture.atlas import PADDING, build_atlas
from pipeline.texture.bake import Occluder, bake
from pipeline.texture.fill import dilate, pull_push
from pipeline.texture.raster import interpolate, texels
from pipeline.texture.resolution import camera_sampling

#: sRGB shown where no colour was measured at all (the exports' neutral grey).
NEUTRAL = 128


@dataclass
class TexturedMesh:
    """vertices : (k, 3) float64 mm and normals (k, 3): the atlas's vertices (a mesh vertex once
    per chart it borders); faces : (m, 3) int64 into them; uv : (k, 2) in [0, 1], v downwards
    (the image's rows); image : (H, W, 3) uint8 sRGB albedo; stats : figures for the stamp."""

    vertices: np.ndarray
    normals: np.ndarray
    faces: np.ndarray
    uv: np.ndarray
    image: np.ndarray
    stats: dict[str, Any] = field(default_factory=dict)


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=1, keepdims=True)
    return np.divide(v, n, out=np.zeros_like(v), where=n > 0)


def texture_mesh(
    session,
    poses: dict[int, np.ndarray],
    vertices: np.ndarray,
    faces: np.ndarray,
    normals: np.ndarray,
    vertex_colour: np.ndarray | None,
    max_side: int,
    texels_per_pixel: float = 1.0,
) -> TexturedMesh:
    """Atlas, bake and pad the texture of a mesh.

    session : the colour session; poses : view → (4, 4) camera → object of its registered
    views; vertices (n, 3) mm, faces (m, 3), normals (n, 3) unit, object frame;
    vertex_colour : (n, 4) premultiplied vertex colour (the mesh stage's), used where no view
    sees a texel, or None; max_side : the texture's largest side, texels; texels_per_pixel :
    texels per camera pixel along each direction (1: texel = the camera's footprint).
    """
    clock = {"start": time.perf_counter()}

    def lap(name: str) -> None:
        now = time.perf_counter()
        clock[name] = round(now - clock.pop("last", clock["start"]), 3)
        clock["last"] = now

    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    if faces.ndim != 2 or len(faces) == 0:
        raise ValueError("the mesh has no faces to lay out in a texture")
    normals = _unit(np.asarray(normals, dtype=np.float64))
    sampling = camera_sampling(vertices, normals, faces, poses, session.calibration)
    atlas = build_atlas(vertices, faces, sampling.camera_mm / texels_per_pixel, max_side)
    lap("atlas_s")
    t = texels(atlas)
    a_vertices, a_normals = vertices[atlas.source], normals[atlas.source]
    points = interpolate(a_vertices, atlas.faces, t)
    point_normals = _unit(interpolate(a_normals, atlas.faces, t))
    lap("raster_s")
    edges = np.linalg.norm(vertices[faces] - vertices[np.roll(faces, 1, axis=1)], axis=2)
    occluder = Occluder(vertices, faces)
    baked = bake(session, poses, points, point_normals, occluder, float(np.median(edges)))
    lap("bake_s")

    albedo = baked.albedo.astype(np.float32)
    have = baked.weight > 0
    fallback = ~have
    if vertex_colour is not None and fallback.any():
        sub = interpolate(np.asarray(vertex_colour)[atlas.source], atlas.faces, _subset(t, fallback))
        vertex_albedo, vertex_weight = unpremultiply(sub.astype(np.float32))
        albedo[fallback] = np.where(vertex_weight[:, None] > 0, vertex_albedo, np.nan)
    from pipeline.colour.space import srgb8_to_linear

    neutral = srgb8_to_linear(np.full(3, NEUTRAL, np.uint8)).astype(np.float32)
    albedo = np.where(np.isnan(albedo), neutral, albedo)
    h, w = atlas.height, atlas.width
    image = np.zeros((h * w, 3), np.float32)
    image[t.index] = albedo
    filled = np.zeros(h * w, bool)
    filled[t.index] = True
    image, filled2 = dilate(image.reshape(h, w, 3), filled.reshape(h, w), PADDING)
    image = pull_push(image, filled2)
    rgb8 = srgb8(image.reshape(-1, 3)).reshape(h, w, 3)
    lap("fill_s")

    inside = t.inside
    stats = {
        "texture_size": [w, h],
        "texel_mm": round(atlas.texel_mm, 5),
        "camera_pixel_mm": round(sampling.camera_mm, 5),
        "texels_per_camera_pixel": round(sampling.camera_mm / atlas.texel_mm, 3),
        "charts": atlas.charts,
        "atlas_utilisation": round(atlas.utilisation, 4),
        "texels": int(np.count_nonzero(inside)),
        "texels_from_views": round(float(have[inside].mean()) if inside.any() else 0.0, 4),
        "texels_per_view": baked.per_view,
        "seconds": {k: v for k, v in clock.items() if k.endswith("_s")},
    }
    return TexturedMesh(a_vertices, a_normals, atlas.faces, atlas.uv, rgb8, stats)


def _subset(t, mask: np.ndarray):
    from pipeline.texture.raster import Texels

    return Texels(t.index[mask], t.face[mask], t.bary[mask], t.inside[mask])
