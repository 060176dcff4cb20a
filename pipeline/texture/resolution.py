"""How finely the camera samples the surface, and the texel size that keeps up with it.

A camera pixel at depth z covers ``z / f`` mm of a surface facing it (f the focal length in
pixels). Each mesh vertex is sampled best by the view that sees it from nearest; the
camera's sampling of the surface is the area-weighted median of that over the vertices the
views face. The texture's texel is that size (or finer), so the texture holds every detail
the camera recorded; it is coarser only where the texture would exceed its size bound.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Sampling:
    """camera_mm : the camera pixel's footprint on the surface, mm (area-weighted median of each
    vertex's best view); per_view_mm : {view: median footprint on the vertices it faces}."""

    camera_mm: float
    per_view_mm: dict[int, float]


def vertex_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(n,) a third of the area of the faces around each vertex, mm²."""
    tri = vertices[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    return np.bincount(faces.ravel(), weights=np.repeat(area / 3.0, 3), minlength=len(vertices))


def weighted_median(values: np.ndarray, weights: np.ndarray) -> float:
    order = np.argsort(values)
    cum = np.cumsum(weights[order])
    return float(values[order][np.searchsorted(cum, 0.5 * cum[-1])])


def camera_sampling(
    vertices: np.ndarray, normals: np.ndarray, faces: np.ndarray, poses: dict[int, np.ndarray], calib
) -> Sampling:
    """The camera's sampling of the mesh.

    vertices, normals : (n, 3), object frame, mm and unit; faces : (m, 3); poses : view →
    (4, 4) camera → object; calib : ``pipeline.session.Calibration`` (its camera's K and size).
    A vertex counts for a view when it lies in front of the camera, inside the image and
    faces it (occlusion is not checked: this is a scale, not a visibility).
    """
    from pipeline.geometry import project

    cam = calib.camera
    K, dist = cam.K_array, cam.dist_array
    f = float(np.sqrt(K[0, 0] * K[1, 1]))
    best = np.full(len(vertices), np.inf)
    per_view = {}
    for view, M in poses.items():
        R, t = M[:3, :3], M[:3, 3]
        p = (vertices - t) @ R  # object → camera: Rᵀ (X − t)
        facing = np.einsum("nd,nd->n", normals, t - vertices) > 0
        uv = project(p, K, dist)
        with np.errstate(invalid="ignore"):
            inside = (uv[:, 0] >= 0) & (uv[:, 0] < cam.width) & (uv[:, 1] >= 0) & (uv[:, 1] < cam.height)
        ok = facing & inside & (p[:, 2] > 0)
        if not ok.any():
            continue
        footprint = p[:, 2] / f
        per_view[int(view)] = float(np.median(footprint[ok]))
        best = np.where(ok, np.minimum(best, footprint), best)
    seen = np.isfinite(best)
    if not seen.any():
        raise ValueError("no view faces the mesh")
    area = vertex_areas(vertices, faces)
    return Sampling(weighted_median(best[seen], area[seen]), per_view)
