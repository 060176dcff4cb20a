"""Clusters of a cloud to one point each: centroid, PCA normal, mean grey.

Shared by both simplification methods, so they differ only in how they cluster.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.simplify.pca import triangle_entries
from pipeline.sym3 import smallest_eigen

#: A cluster's own plane gives its normal only with at least this many points …
MIN_PLANE_POINTS = 8
#: … and a second principal spread at least this share of the first (not a strip along a
#: scan line). Small or strip-shaped clusters make up most of a 25 % simplification; their
#: smallest eigenvector is noise (on the 8-view bench 17 % of such normals were > 25° off the
#: surface), while the input normals come from neighbourhoods of ~20 points.
MIN_PLANE_ASPECT = 0.1


@dataclass
class Simplified:
    """The simplified cloud: one point per cluster.

    points : (c, 3) float64 mm, the clusters' centroids.
    normals : (c, 3) float64 unit, the normal of the cluster's best-fit plane (the
        covariance's smallest eigenvector), turned to agree with the input normals, where
        the cluster spans a plane well enough to define one (see :func:`summarise`);
        otherwise the normalised mean input normal.
    grey : (c,) float32 or None, the mean grey value.
    size : (c,) int, points per cluster.
    """

    points: np.ndarray
    normals: np.ndarray
    grey: np.ndarray | None
    size: np.ndarray

    def __len__(self) -> int:
        return len(self.points)


def _sums(labels: np.ndarray, values: np.ndarray, count: int) -> np.ndarray:
    return np.stack([np.bincount(labels, weights=values[:, c], minlength=count) for c in range(values.shape[1])],
                    axis=1)


def summarise(points: np.ndarray, normals: np.ndarray, grey: np.ndarray | None, labels: np.ndarray) -> Simplified:
    """One point per label.

    points, normals : (n, 3); grey : (n,) or None; labels : (n,) int in 0 … c−1, every
    label used. Sums run relative to each cluster's first point, so the covariance of a
    cluster 200 mm from the origin loses no precision.
    """
    c = int(labels.max()) + 1 if len(labels) else 0
    size = np.bincount(labels, minlength=c)
    first = np.full(c, len(labels), np.int64)
    first[labels[::-1]] = np.arange(len(labels))[::-1]  # the last write wins: each label's first point
    rel = points - points[first[labels]]
    iu = np.triu_indices(3)
    moments = np.concatenate([rel, rel[:, iu[0]] * rel[:, iu[1]]], axis=1)  # (n, 9)
    m = _sums(labels, moments, c) / size[:, None]
    mean_rel, second = m[:, :3], m[:, 3:]
    cov = second - mean_rel[:, iu[0]] * mean_rel[:, iu[1]]  # (c, 6) upper triangles
    l0, l1, normal = smallest_eigen(*triangle_entries(cov))
    l2 = cov[:, 0] + cov[:, 3] + cov[:, 5] - l0 - l1  # the trace is the sum of the eigenvalues
    mean_normal = _sums(labels, normals.astype(np.float64), c)
    normal = np.where((np.einsum("ij,ij->i", normal, mean_normal) < 0)[:, None], -normal, normal)
    planar = (size >= MIN_PLANE_POINTS) & (l1 >= MIN_PLANE_ASPECT * l2) & np.all(np.isfinite(normal), axis=1)
    normal[~planar] = mean_normal[~planar]
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
    out_grey = None
    if grey is not None:
        out_grey = (np.bincount(labels, weights=grey, minlength=c) / size).astype(np.float32)
    return Simplified(points[first] + mean_rel, normal, out_grey, size)
