"""Overlap between the cloud fused so far and a new view, and meeting in the middle.

Steps (1) and (2) of the 2010 fusion: every new point whose nearest neighbour in the
accumulated cloud is close enough forms a pair with it; both points of a pair then move
along the pair's normal by half the gap, so the two layers meet in the middle.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree


@dataclass
class Pairs:
    """Overlapping pairs, one per new point that has a partner.

    old : (p,) int, index into the accumulated cloud (an old point may appear in several pairs).
    new : (p,) int, index into the new cloud, each at most once.
    normal : (p, 3) float64, unit, the pair's normal (the normalised sum of both normals).
    gap : (p,) float64 mm, ``(P_old − P_new) · normal``: the signed distance between the layers.
    """

    old: np.ndarray
    new: np.ndarray
    normal: np.ndarray
    gap: np.ndarray

    def __len__(self) -> int:
        return len(self.new)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-12)


def find_pairs(
    old_points: np.ndarray,
    old_normals: np.ndarray,
    new_points: np.ndarray,
    new_normals: np.ndarray,
    max_gap: float,
    max_tangential: float,
    min_normal_cos: float,
    old_alive: np.ndarray | None = None,
) -> Pairs:
    """Pair each new point with its nearest old point when they are the same surface.

    The method's single threshold T on the distance is split in two: the gap along the
    normal must be below ``max_gap`` (registration residual and noise; a larger gap is
    another surface), and the offset across the normal below ``max_tangential`` (about
    the sampling pitch: a new point just beyond the edge of the old cloud extends the
    cloud, and pairing it would cut it away). The normals must lie within
    ``arccos(min_normal_cos)`` (the two sides of a thin part never pair). The nearest
    neighbour is searched within ``hypot(max_gap, max_tangential)``.

    old_points, old_normals : (m, 3) float64 mm and unit; new_points, new_normals : (n, 3);
    old_alive : (m,) bool or None, the old points that may pair (None: all).
    """
    empty = Pairs(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros(0))
    if len(old_points) == 0 or len(new_points) == 0:
        return empty
    reach = float(np.hypot(max_gap, max_tangential))
    # Only old points inside the new view's box (grown by the reach) can pair: a kd-tree
    # over them is cheaper than one over the whole accumulated cloud.
    lo = new_points.min(axis=0) - reach
    hi = new_points.max(axis=0) + reach
    inside = np.all((old_points >= lo) & (old_points <= hi), axis=1)
    near = np.flatnonzero(inside if old_alive is None else inside & old_alive)
    if near.size == 0:
        return empty
    tree = cKDTree(old_points[near], leafsize=32, balanced_tree=False, compact_nodes=False)
    dist, j = tree.query(new_points, k=1, distance_upper_bound=reach, workers=-1)
    new = np.flatnonzero(np.isfinite(dist))
    old = near[j[new]]
    n_old, n_new = old_normals[old], new_normals[new]
    normal = _unit(n_old + n_new)
    diff = old_points[old] - new_points[new]
    gap = np.einsum("ij,ij->i", diff, normal)
    tangential2 = np.einsum("ij,ij->i", diff, diff) - gap * gap
    ok = (
        (np.einsum("ij,ij->i", n_old, n_new) >= min_normal_cos)
        & (np.abs(gap) <= max_gap)
        & (tangential2 <= max_tangential**2)
    )
    return Pairs(old[ok], new[ok], normal[ok], gap[ok])


def meet_in_the_middle(
    old_points: np.ndarray, new_points: np.ndarray, pairs: Pairs
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Move both points of each pair half the gap along the pair normal.

    With d = P_old − P_new and N the pair normal: P_new' = P_new + ½ (d·N) N and
    P_old' = P_old − ½ (d·N) N, so along N both land on the midpoint. An old point in
    several pairs moves by the mean of its pairs' shifts.

    Returns (old_index (k,) the distinct old points of the overlap, old_moved (k, 3),
    new_moved (p, 3) in the order of ``pairs.new``).
    """
    half = 0.5 * pairs.gap[:, None] * pairs.normal
    new_moved = new_points[pairs.new] + half
    old_index, inverse, count = np.unique(pairs.old, return_inverse=True, return_counts=True)
    shift = (
        np.stack([np.bincount(inverse, weights=half[:, c], minlength=len(old_index)) for c in range(3)], axis=1)
        / count[:, None]
    )
    old_moved = old_points[old_index] - shift
    return old_index, old_moved, new_moved
