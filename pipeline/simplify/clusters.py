"""Clusters of a cloud to one point each: centroid (optionally lifted onto the surface), PCA normal, mean grey.

Shared by both simplification methods; the PCA method lifts its centroids back onto the
surface (:func:`summarise`, ``lift``), the voxel grid keeps the plain centroid.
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

    points : (c, 3) float64 mm, the clusters' centroids, with ``lift`` moved along the
        normal onto the surface the cluster describes (:func:`summarise`).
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
    #: (c, 4) float32 premultiplied colour, the clusters' means (``pipeline.colour.carry``), or None.
    colour: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.points)


def _sums(labels: np.ndarray, values: np.ndarray, count: int) -> np.ndarray:
    return np.stack(
        [np.bincount(labels, weights=values[:, c], minlength=count) for c in range(values.shape[1])], axis=1
    )


def summarise(
    points: np.ndarray,
    normals: np.ndarray,
    grey: np.ndarray | None,
    labels: np.ndarray,
    lift: bool = False,
    colour: np.ndarray | None = None,
) -> Simplified:
    """One point per label.

    points, normals : (n, 3); grey : (n,) or None; labels : (n,) int in 0 … c−1, every
    label used. Sums run relative to each cluster's first point, so the covariance of a
    cluster 200 mm from the origin loses no precision.

    lift : move each centroid along the cluster's normal N onto the surface its points and
    normals describe. The centroid of a cluster on a bend lies inside it by the mean
    sagitta (ρ²/(4R) for a cluster of radius ρ on a sphere of radius R; on the bust's
    tightest bends as much as the scan's noise). With h(u) the surface's height over the tangent plane and m = −∇h the
    tangential part of the input normals, the Hessian term of h, averaged over the
    cluster, is −½ mean(m_i·u_i) (u_i the tangential offsets from the centroid, since
    m_i − m̄ = −H u_i), so the surface at the centroid lies ½ tr Cov(n, x) above it, from
    the same moment sums as the covariance. A single point is not moved; the input normals
    come from neighbourhoods of ~20 points, so the turn they measure is the surface's, not
    the noise's.
    """
    c = int(labels.max()) + 1 if len(labels) else 0
    size = np.bincount(labels, minlength=c)
    first = np.full(c, len(labels), np.int64)
    first[labels[::-1]] = np.arange(len(labels))[::-1]  # the last write wins: each label's first point
    rel = points - points[first[labels]]
    iu = np.triu_indices(3)
    nrm = normals.astype(np.float64)
    moments = [rel, rel[:, iu[0]] * rel[:, iu[1]]]
    if lift:
        moments += [nrm, np.einsum("ij,ij->i", nrm, rel)[:, None]]
    m = _sums(labels, np.concatenate(moments, axis=1), c) / size[:, None]  # (c, 9) or (c, 13)
    mean_rel, second = m[:, :3], m[:, 3:9]
    cov = second - mean_rel[:, iu[0]] * mean_rel[:, iu[1]]  # (c, 6) upper triangles
    l0, l1, normal = smallest_eigen(*triangle_entries(cov))
    l2 = cov[:, 0] + cov[:, 3] + cov[:, 5] - l0 - l1  # the trace is the sum of the eigenvalues
    mean_normal = m[:, 9:12] if lift else _sums(labels, nrm, c)  # only its direction is used
    normal = np.where((np.einsum("ij,ij->i", normal, mean_normal) < 0)[:, None], -normal, normal)
    planar = (size >= MIN_PLANE_POINTS) & (l1 >= MIN_PLANE_ASPECT * l2) & np.all(np.isfinite(normal), axis=1)
    normal[~planar] = mean_normal[~planar]
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
    centre = points[first] + mean_rel
    if lift:
        # ½ tr Cov(n, x) = ½ (mean(n·x) − mean(n)·mean(x)); its normal-normal part is of
        # second order in the tilt and left out.
        centre = centre + (0.5 * (m[:, 12] - np.einsum("ij,ij->i", m[:, 9:12], mean_rel)))[:, None] * normal
    out_grey = None
    if grey is not None:
        out_grey = (np.bincount(labels, weights=grey, minlength=c) / size).astype(np.float32)
    out_colour = None
    if colour is not None:  # premultiplied: the plain mean weighs each point by its colour weight
        out_colour = (_sums(labels, colour.astype(np.float64), c) / size[:, None]).astype(np.float32)
    return Simplified(centre, normal, out_grey, size, out_colour)
