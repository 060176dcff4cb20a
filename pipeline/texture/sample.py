"""Reading a textured mesh back: the texture's colour where points lie on its surface
(the benchmark and the tests compare it with the points' own colours)."""

from __future__ import annotations

import numpy as np

from pipeline.colour.space import srgb8_to_linear


def bilinear_texture(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Linear RGB (n, 3) of the sRGB texture ``image`` (H, W, 3) uint8 at ``uv`` (n, 2) (v
    downwards), bilinear between texel centres as a viewer's sampler reads it."""
    h, w = image.shape[:2]
    x = np.clip(uv[:, 0] * w - 0.5, 0, w - 1)
    y = np.clip(uv[:, 1] * h - 0.5, 0, h - 1)
    x0 = np.minimum(np.floor(x).astype(np.int64), w - 2)
    y0 = np.minimum(np.floor(y).astype(np.int64), h - 2)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    lin = srgb8_to_linear(image)  # viewers filter the decoded values
    return (1 - fy) * ((1 - fx) * lin[y0, x0] + fx * lin[y0, x0 + 1]) + fy * (
        (1 - fx) * lin[y0 + 1, x0] + fx * lin[y0 + 1, x0 + 1]
    )


def texture_at(
    points: np.ndarray,
    normals: np.ndarray,
    vertices: np.ndarray,
    faces: np.ndarray,
    uv: np.ndarray,
    image: np.ndarray,
    reach_mm: float,
) -> tuple[np.ndarray, np.ndarray]:
    """The texture's linear colour where each point's normal line meets the mesh.

    points, normals : (n, 3) mm, unit; vertices (k, 3), faces (m, 3), uv (k, 2), image
    (H, W, 3) uint8: a textured mesh; reach_mm : how far from the surface a point may lie.
    Returns colour (n, 3) and hit (n,) bool (no surface within ``reach_mm`` along the normal:
    False, colour 0). A ray from ``reach_mm`` below the point along its normal finds the face.
    """
    from embreex import rtcore_scene
    from embreex.mesh_construction import TriangleMesh

    scene = rtcore_scene.EmbreeScene()
    TriangleMesh(scene, np.asarray(vertices, np.float32), np.asarray(faces, np.int32))
    n = np.asarray(normals, np.float64)
    origin = (points - n * reach_mm).astype(np.float32)
    out = scene.run(origin, n.astype(np.float32), dists=np.full(len(points), 2 * reach_mm, np.float32), output=1)
    hit = np.asarray(out["geomID"]) >= 0
    face = np.asarray(out["primID"])[hit]
    b1, b2 = np.asarray(out["u"])[hit].astype(np.float64), np.asarray(out["v"])[hit].astype(np.float64)
    corners = faces[face]
    at = (1 - b1 - b2)[:, None] * uv[corners[:, 0]] + b1[:, None] * uv[corners[:, 1]] + b2[:, None] * uv[corners[:, 2]]
    colour = np.zeros((len(points), 3))
    colour[hit] = bilinear_texture(image, at)
    return colour, hit
