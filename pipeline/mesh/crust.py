"""The Crust (Amenta, Bern & Kamvysselis 1998): Delaunay triangles of samples and poles whose
corners are all samples.

The poles of a sample are the two farthest vertices of its Voronoi cell on either side of the
surface; they approximate the medial axis, so a second Delaunay tetrahedralisation of samples
plus poles keeps only triangles that no medial ball separates, those hugging the surface.
"""

from __future__ import annotations

import numpy as np

from pipeline.mesh.delaunay import Tetrahedralisation, tetrahedralise
from pipeline.mesh.manifold import circumradii, extract_manifold, normal_filter


def _farthest(sample: np.ndarray, radius: np.ndarray, n: int) -> np.ndarray:
    """(n,) index into the rows of ``sample`` of each sample's largest ``radius``, -1 if none."""
    best = np.full(n, -1, dtype=np.int64)
    if len(sample):
        order = np.lexsort((-radius, sample))
        first = np.ones(len(order), dtype=bool)
        first[1:] = sample[order[1:]] != sample[order[:-1]]
        best[sample[order[first]]] = order[first]
    return best


def poles(tet: Tetrahedralisation, normals: np.ndarray) -> np.ndarray:
    """Poles of every sample, (k, 3) float64 mm (at most two per sample).

    The distance from a sample to the circumcentre of a tetrahedron it belongs to is that
    tetrahedron's circumradius, so the farthest vertex of its Voronoi cell is the centre of its
    biggest tetrahedron. On the convex hull the cell is unbounded and p+ lies at infinity
    along the outward normal; the given normal then stands for it, and only p- is added.
    Centres farther than the cloud's extent (near-flat tetrahedra) are left out.
    """
    p = tet.points
    n = len(p)
    extent = float(np.linalg.norm(p.max(axis=0) - p.min(axis=0)))
    sample = tet.tets.ravel()
    cell = np.repeat(np.arange(len(tet.tets)), 4)
    radius = tet.radii[cell]
    good = np.isfinite(radius) & (radius < extent)
    sample, cell, radius = sample[good], cell[good], radius[good]

    on_hull = np.zeros(n, dtype=bool)
    on_hull[tet.faces[tet.face_tets[:, 1] < 0].ravel()] = True
    plus = _farthest(sample, radius, n)
    has_plus = (plus >= 0) & ~on_hull
    direction = normals.copy()
    direction[has_plus] = tet.centres[cell[plus[has_plus]]] - p[has_plus]

    # p-: the farthest Voronoi vertex on the other side of p from p+.
    opposite = np.einsum("ij,ij->i", tet.centres[cell] - p[sample], direction[sample]) < 0
    minus = _farthest(sample[opposite], radius[opposite], n)
    out = [tet.centres[cell[plus[has_plus]]]]
    has_minus = minus >= 0
    out.append(tet.centres[cell[opposite][minus[has_minus]]])
    return np.unique(np.concatenate(out), axis=0)


def crust_surface(
    points: np.ndarray, normals: np.ndarray, filter_deg: float = 90.0, max_circumradius_mm: float = np.inf
) -> tuple[np.ndarray, dict]:
    """Crust triangles of a cloud, made manifold and oriented along the normals.

    points : (n, 3) float64 mm; normals : (n, 3) unit, oriented outward (for the hull's poles,
    the orientation and the optional filter); triangles wider than ``max_circumradius_mm`` or
    tilted more than ``filter_deg`` from a corner's normal are dropped.
    Returns (faces (m, 3) int64 indices into ``points``, stats).
    """
    first = tetrahedralise(points)
    pole = poles(first, normals)
    del first
    both = tetrahedralise(np.concatenate([points, pole]))
    n = len(points)
    faces = both.faces[np.all(both.faces < n, axis=1)]
    del both
    keep = circumradii(points, faces) <= max_circumradius_mm
    if filter_deg < 90.0:
        keep &= normal_filter(points, normals, faces, np.radians(filter_deg))
    candidates = len(faces)
    faces, stats = extract_manifold(points, normals, faces[keep])
    return faces, {"poles": int(len(pole)), "candidates": int(candidates), "filtered": int(np.sum(~keep)), **stats}
