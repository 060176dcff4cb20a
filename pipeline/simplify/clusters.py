"""Clusters of a cloud to one point each: centroid, PCA normal, mean grey.

Shared by both simplification methods, so they differ only in how they cluster.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.simplify.pca import smallest_eigenvector


@dataclass
class Simplified:
    """The simplified cloud: one point per cluster.

    points : (c, 3) float64 mm, the clusters' centroids.
    normals : (c, 3) float64 unit, the normal of the cluster's best-fit plane (the
        covariance's smallest eigenvector), turned to agree with the input normals; the
        normalised mean input normal for clusters of fewer than 3 points.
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
    normal = smallest_eigenvector(cov)
    mean_normal = _sums(labels, normals.astype(np.float64), c)
    normal = np.where((np.einsum("ij,ij->i", normal, mean_normal) < 0)[:, None], -normal, normal)
    small = size < 3
    normal[small] = mean_normal[small]
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
    out_grey = None
    if grey is not None:
        out_grey = (np.bincount(labels, weights=grey, minlength=c) / size).astype(np.float32)
    return Simplified(points[first] + mean_rel, normal, out_grey, size)
