"""Coarse alignment of two clouds with no prior: FPFH correspondences and RANSAC.

Every point of the moving cloud is paired with the point of the fixed cloud whose descriptor is
nearest (and, when there are enough, only mutual nearest pairs are kept). RANSAC then draws three
pairs at a time, rejects triangles whose side lengths differ between the two clouds (a rigid
motion keeps them), fits the motion in closed form and counts the pairs it brings within the
inlier distance. The best few hypotheses, told apart by the share of *all* moving points that land
near the fixed cloud, are returned for refinement: a near-symmetric object can fool the pair count
but not the overlap after ICP. Hypotheses are evaluated in batches (numpy), seeded, so a run is
repeatable.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from pipeline.register.icp import kabsch

#: Triangle side lengths may differ by this fraction between the clouds (Open3D's 0.9 test).
EDGE_SIMILARITY = 0.9
#: RANSAC stops once the chance of never having drawn three inliers is below 1 - CONFIDENCE ...
CONFIDENCE = 0.99999
#: ... and after at least this many draws.
MIN_DRAWS = 2000
#: Hypothesis × pair evaluations per batch (the work is vectorised over a batch; ~100 MB).
BATCH_CELLS = 4_000_000


@dataclass
class Hypothesis:
    """A rigid motion (4, 4) moving → fixed, with the share of moving points it overlaps."""

    matrix: np.ndarray
    pair_inliers: int
    overlap: float


def correspondences(f_moving: np.ndarray, f_fixed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Descriptor matches (k,) moving index, (k,) fixed index: mutual nearest neighbours in
    descriptor space, or every moving point's nearest when fewer than 30 are mutual."""
    _, to_fixed = cKDTree(f_fixed).query(f_moving, k=1, workers=-1)
    _, to_moving = cKDTree(f_moving).query(f_fixed, k=1, workers=-1)
    src = np.arange(len(f_moving))
    mutual = to_moving[to_fixed] == src
    if mutual.sum() >= 30:
        return src[mutual], to_fixed[mutual]
    return src, to_fixed


def _kabsch_batch(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Rigid motions (h, 4, 4) mapping triangles A (h, 3, 3) onto B (h, 3, 3) (SVD, no reflections)."""
    ca, cb = A.mean(axis=1, keepdims=True), B.mean(axis=1, keepdims=True)
    S = np.einsum("hki,hkj->hij", A - ca, B - cb)
    U, _, Vt = np.linalg.svd(S)
    det = np.sign(np.linalg.det(np.einsum("hji,hkj->hik", Vt, U)))
    D = np.repeat(np.eye(3)[None], len(A), axis=0)
    D[:, 2, 2] = det
    R = np.einsum("hji,hjk,hlk->hil", Vt, D, U)
    T = np.repeat(np.eye(4)[None], len(A), axis=0)
    T[:, :3, :3] = R
    T[:, :3, 3] = cb[:, 0] - np.einsum("hij,hj->hi", R, ca[:, 0])
    return T


def ransac(
    moving: np.ndarray,
    fixed: np.ndarray,
    src: np.ndarray,
    dst: np.ndarray,
    inlier_mm: float,
    iterations: int,
    seed: int,
    keep: int = 8,
) -> list[tuple[np.ndarray, int]]:
    """The ``keep`` best motions (4, 4) by pair inliers, each refitted to its inlier pairs.

    At most ``iterations`` triangles are drawn; fewer once enough have been for the best inlier
    share found (:data:`CONFIDENCE`, :data:`MIN_DRAWS`).

    moving, fixed : (n, 3), (m, 3) mm; src, dst : (k,) the paired indices; inlier_mm : a pair is
    an inlier when the motion brings its points within this distance.
    """
    rng = np.random.default_rng(seed)
    P, Q = moving[src], fixed[dst]
    k = len(P)
    if k < 3:
        return []
    found: list[tuple[int, np.ndarray]] = []
    batch = max(50, BATCH_CELLS // k)
    for start in range(0, iterations, batch):
        h = min(batch, iterations - start)
        pick = rng.integers(0, k, size=(h, 3))
        A, B = P[pick], Q[pick]
        ea = np.linalg.norm(A - A[:, [1, 2, 0]], axis=2)
        eb = np.linalg.norm(B - B[:, [1, 2, 0]], axis=2)
        similar = np.all(np.minimum(ea, eb) >= EDGE_SIMILARITY * np.maximum(ea, eb), axis=1)
        # Degenerate triangles (near-collinear or tiny) fix no rotation.
        similar &= np.min(ea, axis=1) > 2 * inlier_mm
        if not similar.any():
            continue
        T = _kabsch_batch(A[similar], B[similar])
        moved = np.matmul(P[None], T[:, :3, :3].transpose(0, 2, 1)) + T[:, None, :3, 3]
        moved -= Q[None]
        inliers = (np.einsum("hki,hki->hk", moved, moved) < inlier_mm**2).sum(axis=1)
        for t in np.argsort(-inliers)[:keep]:
            found.append((int(inliers[t]), T[t]))
        found = sorted(found, key=lambda x: -x[0])[: 4 * keep]
        # Adaptive stop: the draws needed to pick three inliers at least once with CONFIDENCE,
        # given the best inlier share so far (Fischler & Bolles 1981), never fewer than MIN_DRAWS.
        share = found[0][0] / k
        needed = np.log(1 - CONFIDENCE) / np.log(max(1e-12, 1 - share**3)) if share < 1 else 0
        if start + h >= max(MIN_DRAWS, needed):
            break
    out: list[tuple[np.ndarray, int]] = []
    for count, T in found:
        # Refit on its inlier pairs (twice: the set grows as the fit improves).
        for _ in range(2):
            d = np.linalg.norm(P @ T[:3, :3].T + T[:3, 3] - Q, axis=1)
            inl = d < inlier_mm
            if inl.sum() < 3:
                break
            T = kabsch(P[inl], Q[inl], np.ones(int(inl.sum())))
        if not any(_same(T, other, inlier_mm, moving) for other, _ in out):
            out.append((T, count))
        if len(out) == keep:
            break
    return out


def _same(T: np.ndarray, U: np.ndarray, tol_mm: float, points: np.ndarray) -> bool:
    """Whether two motions place ``points`` within ``tol_mm`` of each other (RMS)."""
    d = points @ (T[:3, :3] - U[:3, :3]).T + (T[:3, 3] - U[:3, 3])
    return float(np.sqrt(np.mean(np.sum(d * d, axis=1)))) < tol_mm


def overlap_share(moving: np.ndarray, T: np.ndarray, fixed_tree: cKDTree, distance_mm: float) -> float:
    """Share of ``moving`` (n, 3) points that ``T`` (4, 4) brings within ``distance_mm`` of the fixed tree."""
    d, _ = fixed_tree.query(moving @ T[:3, :3].T + T[:3, 3], k=1, distance_upper_bound=distance_mm, workers=-1)
    return float(np.isfinite(d).mean()) if len(d) else 0.0
