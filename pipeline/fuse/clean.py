"""Consensus cleaning: unfused points that contradict the fused surface beside them.

Not part of the 2010 method, which keeps every point outside the overlap as it is. A
view's gross errors — a patch decoded with a wrong column, mixed pixels at a jump edge —
lie 0.2 to 1 mm off the surface with normals tilted far from the truth, so they often
find no partner within the gap and normal limits and survive fusion untouched, in a
region the other views cover well. Here every point never fused is compared with the
fused points around it (more evidence than any single view): where enough of them lie
within ``radius`` on the same side (normals less than 90° apart) and the point is
farther than ``band`` from their local plane, it is dropped. A point of a region seen by
one view only has no fused neighbours and is kept; one at the border of an overlap lies
on the same surface as its fused neighbours and is kept too.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from pipeline.fuse.weighted import WeightedCloud


def _plane_distance(cloud: WeightedCloud, query: np.ndarray, j: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Distance of each query point to the weighted plane of its neighbours.

    query : (q, 3); j : (q, k) the neighbours' indices in ``cloud``; w : (q, k) their
    weights (0: not used). A row without weight gets distance 0.
    """
    wsum = np.maximum(w.sum(axis=1), 1e-300)
    centre = (
        np.stack([(w * (cloud.points[:, c][j] - query[:, c : c + 1])).sum(axis=1) for c in range(3)], axis=1)
        / wsum[:, None]
    )  # offsets: no µm lost at 200 mm
    normal = np.stack([(w * cloud.normals[:, c][j]).sum(axis=1) for c in range(3)], axis=1)
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
    return np.abs(np.einsum("ij,ij->i", centre, normal))


def contradicting(
    cloud: WeightedCloud,
    fused: np.ndarray,
    radius: float,
    band: float,
    max_gap: float,
    min_support: int = 3,
    neighbours: int = 6,
) -> np.ndarray:
    """(n,) bool: the unfused points that contradict the fused surface around them.

    cloud : the fused cloud; fused : (n,) bool, which of its points fusion produced;
    radius, band, max_gap : mm; min_support : fused neighbours (of the nearest
    ``neighbours`` within ``radius``) needed to judge a point.

    Two contradictions: the point's normal agrees (< 90°) with most of its fused
    neighbours and it lies farther than ``band`` from their plane (an offset patch); or
    its normal is opposite to most of them and it lies within ``max_gap`` of their plane
    (no real surface faces away from the surface it touches; the back of a part thinner
    than ``max_gap`` could not be told from its front anyway — mixed pixels at jump edges
    look like this).
    """
    out = np.zeros(len(cloud), bool)
    rest = np.flatnonzero(~fused)
    ref = np.flatnonzero(fused)
    if rest.size == 0 or ref.size < min_support:
        return out
    tree = cKDTree(cloud.points[ref], balanced_tree=False, compact_nodes=False)
    k = max(2, min(neighbours, ref.size))  # k = 1 would return 1-D arrays
    _, idx = tree.query(cloud.points[rest], k=k, distance_upper_bound=radius, workers=-1)
    present = idx < ref.size
    j = ref[np.minimum(idx, ref.size - 1)]  # padding reads a real point; it is masked out
    query = cloud.points[rest]
    normals = cloud.normals[rest]
    facing = sum(cloud.normals[:, c][j] * normals[:, c : c + 1] for c in range(3))
    same = present & (facing > 0)
    opposite = present & ~same
    n_same, n_opp = same.sum(axis=1), opposite.sum(axis=1)
    weight = cloud.weight[j]
    offset = (
        (n_same >= min_support)
        & (n_same >= n_opp)
        & (_plane_distance(cloud, query, j, np.where(same, weight, 0.0)) > band)
    )
    flipped = (
        (n_opp >= min_support)
        & (n_opp > n_same)
        & (_plane_distance(cloud, query, j, np.where(opposite, weight, 0.0)) < max_gap)
    )
    out[rest] = offset | flipped
    return out
