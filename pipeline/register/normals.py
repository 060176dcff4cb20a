"""PCA normals for clouds that come without them (imported range scans, test data).

The cloud stage gives every point a normal from its decode grid; other clouds (the
Stanford bunny's range scans, a third-party rig's) may have none, and point-to-plane ICP
and the normal-compatibility test need one.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from pipeline.parallel import CORES
from pipeline.sym3 import smallest_eigen, upper_triangle


def estimate_normals_pca(
    points: np.ndarray, neighbours: int = 12, viewpoint: np.ndarray | None = None, tree: cKDTree | None = None
) -> np.ndarray:
    """Unit normals from the covariance of each point's nearest neighbours.

    points : (n, 3) float64, mm. neighbours : k, the point itself included (at least 3).
    viewpoint : (3,) the normals are turned to face it; default the frame's origin (a
        camera frame's centre), which is where a scanner looks from.
    tree : a cKDTree of ``points`` if one is at hand.
    Returns (n, 3) float64 unit normals: the eigenvector of the smallest eigenvalue of
    each neighbourhood's covariance.
    """
    points = np.asarray(points, dtype=np.float64)
    n = len(points)
    if n < 3:
        return np.tile([0.0, 0.0, 1.0], (n, 1))
    k = int(min(max(neighbours, 3), n))
    tree = tree if tree is not None else cKDTree(points)
    _, idx = tree.query(points, k=k, workers=CORES)
    nb = points[idx]  # (n, k, 3)
    centred = nb - nb.mean(axis=1, keepdims=True)
    cov = np.einsum("nki,nkj->nij", centred, centred)  # (n, 3, 3), unnormalised: eigenvectors only
    normals = smallest_eigen(*upper_triangle(cov))[2]
    view = np.zeros(3) if viewpoint is None else np.asarray(viewpoint, dtype=np.float64)
    flip = np.einsum("ij,ij->i", normals, view - points) < 0
    normals[flip] *= -1.0
    return normals
