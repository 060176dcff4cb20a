"""The Cocone surface (Amenta, Choi, Dey & Leekha 2000): Delaunay triangles whose dual
Voronoi edge crosses the cocone of each of its corners.

The cocone of a sample p is the part of its Voronoi cell within ``angle`` of the plane through
p perpendicular to its pole vector: the near-tangent band where the surface must pass. The
original estimates the pole vector from the farthest vertex of p's Voronoi cell; a scanner's
cloud carries oriented normals, which serve directly (they are better estimates on noisy data,
and they keep the unbounded hull cells from needing a special case). One Delaunay of the
samples suffices, against the Crust's second one of samples and poles.
"""

from __future__ import annotations

import numpy as np

from pipeline.mesh.delaunay import Tetrahedralisation, tetrahedralise
from pipeline.mesh.manifold import circumradii, extract_manifold, normal_filter


def crosses_cocone(
    points: np.ndarray, normals: np.ndarray, corner: np.ndarray, a: np.ndarray, b: np.ndarray, angle_rad: float
) -> np.ndarray:
    """Whether the segment a-b meets the cocone of sample ``corner``, per row.

    points, normals : (n, 3) samples and unit pole vectors; corner : (f,) int;
    a, b : (f, 3) ends of the segments. Returns (f,) bool.

    The complement of the cocone is a double cone around the pole vector; each half is
    convex and they meet only at the apex, so a segment misses the cocone exactly when both
    its ends lie in the same half.
    """
    p, v = points[corner], normals[corner]
    limit = np.sin(angle_rad)

    def side(x: np.ndarray) -> np.ndarray:
        d = x - p
        with np.errstate(invalid="ignore", divide="ignore"):
            c = np.einsum("ij,ij->i", d, v) / np.linalg.norm(d, axis=1)
        return np.where(c > limit, 1, np.where(c < -limit, -1, 0))  # NaN (far end undefined) -> 0

    sa, sb = side(a), side(b)
    return ~((sa == sb) & (sa != 0))


def cocone_candidates(tet: Tetrahedralisation, normals: np.ndarray, angle_rad: float) -> np.ndarray:
    """(f,) bool: the Delaunay triangles whose dual edge crosses the cocone at all three corners."""
    a = tet.centres[tet.face_tets[:, 0]]
    b = tet.far_point
    ok = np.isfinite(a).all(axis=1) & np.isfinite(b).all(axis=1)
    for k in range(3):
        ok &= crosses_cocone(tet.points, normals, tet.faces[:, k], a, b, angle_rad)
    return ok


def cocone_surface(
    points: np.ndarray,
    normals: np.ndarray,
    angle_deg: float = 22.5,
    filter_deg: float = 90.0,
    max_circumradius_mm: float = np.inf,
) -> tuple[np.ndarray, dict]:
    """Cocone triangles of a cloud, made manifold and oriented along the normals.

    points : (n, 3) float64 mm; normals : (n, 3) unit, oriented outward; triangles wider than
    ``max_circumradius_mm`` or tilted more than ``filter_deg`` from a corner's normal are dropped.
    Returns (faces (m, 3) int64 indices into ``points``, stats).
    """
    tet = tetrahedralise(points)
    chosen = cocone_candidates(tet, normals, np.radians(angle_deg))
    faces = tet.faces[chosen]
    del tet
    keep = circumradii(points, faces) <= max_circumradius_mm
    if filter_deg < 90.0:
        keep &= normal_filter(points, normals, faces, np.radians(filter_deg))
    faces, stats = extract_manifold(points, normals, faces[keep])
    return faces, {"candidates": int(chosen.sum()), "filtered": int(np.sum(~keep)), **stats}
