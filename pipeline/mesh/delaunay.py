"""The 3-D Delaunay tetrahedralisation (qhull through scipy) and its Voronoi dual, as arrays.

Every Delaunay triangle is dual to a Voronoi edge: the segment between the circumcentres
of its two tetrahedra, or, on the convex hull, a ray from the one circumcentre outward.
The Crust and Cocone surfaces are chosen from these triangles.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import Delaunay, QhullError

from pipeline.errors import StageError

#: Vertex opposite to local face i of a tetrahedron is i; these are the other three, in order.
_FACE_CORNERS = np.array([[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]])


@dataclass
class Tetrahedralisation:
    """points : (n, 3) float64 mm; tets : (t, 4) int vertex indices; centres : (t, 3) circumcentres
    (non-finite for flat tetrahedra); radii : (t,) circumradii, mm;
    faces : (f, 3) int, each Delaunay triangle once; face_tets : (f, 2) int, its two tetrahedra
    (the second -1 on the convex hull); far_point : (f, 3) the dual Voronoi edge's other end,
    the second circumcentre, or on the hull a point far out along the ray."""

    points: np.ndarray
    tets: np.ndarray
    centres: np.ndarray
    radii: np.ndarray
    faces: np.ndarray
    face_tets: np.ndarray
    far_point: np.ndarray


def circumcentres(points: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """Circumcentres of tetrahedra, (t, 3) float64; non-finite where a tetrahedron is flat.

    points : (n, 3) float64; tets : (t, 4) int.
    """
    a = points[tets[:, 0]]
    u, v, w = (points[tets[:, k]] - a for k in (1, 2, 3))
    vw, wu, uv = np.cross(v, w), np.cross(w, u), np.cross(u, v)
    num = (
        np.einsum("ij,ij->i", u, u)[:, None] * vw
        + np.einsum("ij,ij->i", v, v)[:, None] * wu
        + np.einsum("ij,ij->i", w, w)[:, None] * uv
    )
    den = 2.0 * np.einsum("ij,ij->i", u, vw)
    with np.errstate(divide="ignore", invalid="ignore"):
        return a + num / den[:, None]


def tetrahedralise(points: np.ndarray) -> Tetrahedralisation:
    """Delaunay tetrahedralisation of ``points`` (n, 3) float64 mm, with its dual edges."""
    try:
        tri = Delaunay(points)
    except QhullError as exc:  # flat or too few points; check_cloud catches the usual cases first
        raise StageError(f"qhull cannot tetrahedralise the cloud ({str(exc).splitlines()[0]})") from exc
    tets = tri.simplices.astype(np.int64)
    centres = circumcentres(points, tets)
    radii = np.linalg.norm(centres - points[tets[:, 0]], axis=1)

    # Each interior triangle is seen from both its tetrahedra; keep it from the lower index.
    t = len(tets)
    owner = np.repeat(np.arange(t), 4)
    local = np.tile(np.arange(4), t)
    other = tri.neighbors.astype(np.int64).ravel()
    keep = (other == -1) | (other > owner)
    owner, local, other = owner[keep], local[keep], other[keep]
    faces = tets[owner[:, None], _FACE_CORNERS[local]]

    # The far end of each dual edge: the neighbour's circumcentre, or a point out along the
    # hull face's outward normal (away from the owner's fourth vertex), beyond the cloud.
    far = np.empty((len(faces), 3))
    inner = other >= 0
    far[inner] = centres[other[inner]]
    hull = ~inner
    if np.any(hull):
        f = faces[hull]
        n = np.cross(points[f[:, 1]] - points[f[:, 0]], points[f[:, 2]] - points[f[:, 0]])
        opposite = points[tets[owner[hull], local[hull]]]
        n *= np.sign(np.einsum("ij,ij->i", n, points[f[:, 0]] - opposite))[:, None]
        n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-300
        reach = 10.0 * float(np.linalg.norm(points.max(axis=0) - points.min(axis=0)))
        start = centres[owner[hull]]
        far[hull] = np.where(np.isfinite(start), start, points[f[:, 0]]) + reach * n
    return Tetrahedralisation(
        points=points,
        tets=tets,
        centres=centres,
        radii=radii,
        faces=faces,
        face_tets=np.stack([owner, other], axis=1),
        far_point=far,
    )
