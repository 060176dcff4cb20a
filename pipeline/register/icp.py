"""ICP building blocks: scans, correspondences, robust weights, linearised errors, SVD.

Every view is a :class:`Scan` in its own camera frame with a kd-tree built once; a
view's pose ``T`` (4, 4) maps its camera frame to the object frame. Correspondences
are found by taking one view's sampled points, placed by its pose, into the other
view's camera frame and querying that view's tree, so trees never need rebuilding as
poses change. Errors are linearised in twists applied on the left of the poses
(object frame), see :mod:`pipeline.register.rigid`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from pipeline.parallel import CORES
from pipeline.register.normals import estimate_normals_pca

#: Robust spread of residuals is never taken below this (mm): a perfect fit must not
#: make every weight collapse.
MIN_SPREAD_MM = 1e-4
#: Neighbourhood size and centroid shift of the boundary test (:meth:`Scan.is_boundary`).
BOUNDARY_NEIGHBOURS = 16
BOUNDARY_SHIFT = 0.3
#: Matching at distances from COARSE_FROM_MM (mm) up uses each scan thinned to COARSE_POINTS.
COARSE_FROM_MM = 2.0
COARSE_POINTS = 30000


@dataclass
class Scan:
    """One view's cloud, ready for matching.

    points : (n, 3) float64, mm, the view's camera frame.
    normals : (n, 3) float64, unit.
    tree : kd-tree of ``points``.
    """

    points: np.ndarray
    normals: np.ndarray
    tree: cKDTree
    _boundary: np.ndarray | None = None
    _coarse: "Scan | None" = None

    @classmethod
    def build(cls, points: np.ndarray, normals: np.ndarray | None = None, pca_neighbours: int = 12) -> "Scan":
        """A scan from points (n, 3) mm and optional normals (n, 3); missing or zero normals are estimated."""
        points = np.ascontiguousarray(points, dtype=np.float64)
        # An unbalanced tree builds about 3x faster and queries as fast on scan data.
        tree = cKDTree(points, balanced_tree=False, compact_nodes=False)
        if normals is None or len(normals) != len(points):
            normals = estimate_normals_pca(points, pca_neighbours, tree=tree)
        else:
            normals = np.asarray(normals, dtype=np.float64)
            length = np.linalg.norm(normals, axis=1)
            bad = ~(length > 0.5)  # zero (no normal) or NaN
            if bad.any():
                normals = normals.copy()
                normals[bad] = estimate_normals_pca(points, pca_neighbours, tree=tree)[bad]
                length[bad] = 1.0
            normals = normals / length[:, None]
        return cls(points, normals, tree)

    @classmethod
    def empty(cls) -> "Scan":
        """A scan without points (an empty cloud): it matches nothing and is excluded."""
        points = np.zeros((0, 3))
        return cls(points, np.zeros((0, 3)), cKDTree(points))

    def __len__(self) -> int:
        return len(self.points)

    @property
    def coarse(self) -> "Scan":
        """This scan thinned to at most :data:`COARSE_POINTS` points (every k-th), for matching
        at coarse distances, where a finer target changes nothing but the kd-tree's cost."""
        if self._coarse is None:
            step = -(-len(self.points) // COARSE_POINTS)
            if step <= 1:
                self._coarse = self
            else:
                points = np.ascontiguousarray(self.points[::step])
                self._coarse = Scan(
                    points, self.normals[::step], cKDTree(points, balanced_tree=False, compact_nodes=False)
                )
        return self._coarse

    def for_distance(self, distance_mm: float) -> "Scan":
        """The scan to match against at this correspondence distance: coarse from :data:`COARSE_FROM_MM` up."""
        return self.coarse if distance_mm >= COARSE_FROM_MM else self

    def is_boundary(self, idx: np.ndarray) -> np.ndarray:
        """(len(idx),) bool: whether each of these points lies on the scan's boundary.

        A point is on the boundary (the rim of what the scanner saw, or the edge of a
        self-occluded region) when its :data:`BOUNDARY_NEIGHBOURS` nearest neighbours lie to
        one side: their centroid, projected onto the tangent plane, is farther from it than
        :data:`BOUNDARY_SHIFT` times their mean distance (about 0.64 for a half disc, near
        0 inside). Computed lazily, only for points that ICP matches, and remembered.
        """
        if self._boundary is None:
            self._boundary = np.full(len(self.points), -1, dtype=np.int8)
        todo = np.unique(idx[self._boundary[idx] < 0])
        if len(todo):
            k = min(BOUNDARY_NEIGHBOURS, len(self.points))
            dist, nb = self.tree.query(self.points[todo], k=k, workers=workers_for(len(todo) * k))
            offset = self.points[nb].mean(axis=1) - self.points[todo]
            n = self.normals[todo]
            tangential = offset - np.einsum("ij,ij->i", offset, n)[:, None] * n
            shift = np.linalg.norm(tangential, axis=1)
            self._boundary[todo] = shift > BOUNDARY_SHIFT * dist[:, 1:].mean(axis=1)
        return self._boundary[idx] == 1

    def sample(
        self, m: int, rng: np.random.Generator, leverage: np.ndarray | None = None, share: float = 0.0
    ) -> "Sample":
        """A sample of at most ``m`` points (gathered once: ICP reuses it every step): even and
        random, but for ``share`` of it, taken where ``leverage`` (n,) is largest."""
        idx = sample_indices(len(self.points), m, rng, leverage, share)
        return Sample(self.points[idx], self.normals[idx])

    def axis_leverage(self, point: np.ndarray, direction: np.ndarray) -> np.ndarray:
        """(n,) mm: how far each point's tangent plane moves when the view turns by one radian
        about the axis through ``point`` along unit ``direction`` (camera frame),
        ``|n · (a × (p − o))|``. On a surface of revolution about that axis it is zero but
        where the surface breaks the symmetry (knobs, edges, engraving): only those points
        fix the turntable angle."""
        arm = np.cross(direction, self.points - point)
        return np.abs(np.einsum("ij,ij->i", arm, self.normals))


@dataclass
class Sample:
    """The points of a view that take part in ICP: points, normals (m, 3), camera frame."""

    points: np.ndarray
    normals: np.ndarray

    def __len__(self) -> int:
        return len(self.points)


def workers_for(n_queries: int) -> int:
    """kd-tree query threads: all its cores (:data:`pipeline.parallel.CORES`) for large queries; one for small ones, where
    starting threads costs more than it saves (a busy machine makes that worse)."""
    return CORES if n_queries >= 16384 else 1


def sample_indices(
    n: int, m: int, rng: np.random.Generator, leverage: np.ndarray | None = None, share: float = 0.0
) -> np.ndarray:
    """``min(n, m)`` distinct indices of ``range(n)``, sorted: an even random sample, but for
    ``round(share · m)`` of them, the indices of the largest ``leverage`` (n,)."""
    if m >= n:
        return np.arange(n)
    k = int(round(share * m))
    if leverage is None or k <= 0:
        return np.sort(rng.choice(n, size=m, replace=False))
    top = np.argpartition(leverage, n - k)[n - k :]
    rest = np.setdiff1d(np.arange(n), top, assume_unique=True)
    return np.sort(np.concatenate([top, rng.choice(rest, size=m - k, replace=False)]))


@dataclass
class Matches:
    """Correspondences from a source view's samples to a target view, object frame, mm.

    P : (m, 3) source points. Q : (m, 3) their nearest target points.
    N : (m, 3) target normals at Q. source : (m,) indices into the source's sample.
    """

    P: np.ndarray
    Q: np.ndarray
    N: np.ndarray
    source: np.ndarray

    def __len__(self) -> int:
        return len(self.P)


def match(
    P: np.ndarray,
    P_normals: np.ndarray,
    target: Scan,
    T_target: np.ndarray,
    max_distance_mm: float,
    min_normal_cos: float,
) -> Matches:
    """Nearest neighbours in ``target`` of source points already in the object frame.

    P, P_normals : (m, 3) source points and their unit normals, object frame.
    T_target : (4, 4) the target's pose. Pairs farther apart than ``max_distance_mm``,
    or whose normals make an angle whose cosine is below ``min_normal_cos`` (sign
    ignored: imported scans may have normals of either orientation), are dropped.
    """
    R, t = T_target[:3, :3], T_target[:3, 3]
    local = (P - t) @ R  # R^T (P - t): into the target's camera frame
    dist, idx = target.tree.query(local, k=1, distance_upper_bound=max_distance_mm, workers=workers_for(len(local)))
    ok = np.isfinite(dist)
    src = np.flatnonzero(ok)
    idx = idx[ok]
    N = target.normals[idx] @ R.T
    keep = np.abs(np.einsum("ij,ij->i", N, P_normals[src])) >= min_normal_cos
    # A source point beyond the target's rim finds its nearest neighbour on the rim and
    # would pull the views toward more overlap (Turk & Levoy 1994): drop such pairs.
    keep[keep] = ~target.is_boundary(idx[keep])
    src, idx, N = src[keep], idx[keep], N[keep]
    Q = target.points[idx] @ R.T + t
    return Matches(P[src], Q, N, src)


def robust_weights(r: np.ndarray, kind: str, k: float) -> np.ndarray:
    """IRLS weights (m,) for residual magnitudes ``r`` (m,) mm.

    The threshold is ``k`` times the robust spread ``1.4826 · median |r|`` (floored at
    :data:`MIN_SPREAD_MM`). ``huber``: 1 inside, ``c/|r|`` outside; ``tukey``:
    ``(1 - (r/c)²)²`` inside, 0 outside; ``none``: all 1.
    """
    a = np.abs(r)
    if kind == "none" or len(a) == 0:
        return np.ones_like(a)
    c = k * max(1.4826 * float(np.median(a)), MIN_SPREAD_MM)
    if kind == "huber":
        return np.minimum(1.0, c / np.maximum(a, 1e-300))
    if kind == "tukey":
        u = np.minimum(a / c, 1.0)
        return (1.0 - u * u) ** 2
    raise ValueError(f"unknown robust weight {kind!r}")


def residuals(m: Matches, method: str) -> np.ndarray:
    """Residual magnitudes (m,) mm: distance to the target's tangent plane, or to the target point."""
    d = m.P - m.Q
    if method == "point_to_plane":
        return np.einsum("ij,ij->i", d, m.N)
    return np.linalg.norm(d, axis=1)


def linearised(m: Matches, method: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rows of the linearised error in the source's and the target's twists.

    Returns Ji, Jj : (rows, 6), r : (rows,), one row per match for point-to-plane and three
    for point-to-point, with ``r + Ji·xi_source + Jj·xi_target`` the error to first order.
    Point-to-plane: ``r = N·(P - Q)``; moving the target also turns its normal, which makes
    its row exactly the negative of the source's (moving both together changes nothing).
    """
    if method == "point_to_plane":
        J = np.concatenate([np.cross(m.P, m.N), m.N], axis=1)
        return J, -J, np.einsum("ij,ij->i", m.P - m.Q, m.N)
    n = len(m.P)
    eye = np.broadcast_to(np.eye(3), (n, 3, 3))
    Ji = np.concatenate([-_skew(m.P), eye], axis=2).reshape(3 * n, 6)
    Jj = np.concatenate([_skew(m.Q), -eye], axis=2).reshape(3 * n, 6)
    return Ji, Jj, (m.P - m.Q).reshape(3 * n)


def _skew(v: np.ndarray) -> np.ndarray:
    """(n, 3, 3) cross-product matrices ``[v]×`` of (n, 3) vectors."""
    z = np.zeros(len(v))
    return np.stack(
        [np.stack([z, -v[:, 2], v[:, 1]], 1), np.stack([v[:, 2], z, -v[:, 0]], 1), np.stack([-v[:, 1], v[:, 0], z], 1)],
        1,
    )


def accumulate(
    H: np.ndarray, g: np.ndarray, i: int, j: int, Ji: np.ndarray, Jj: np.ndarray, r: np.ndarray, w: np.ndarray
) -> None:
    """Add one edge's weighted rows to the normal equations, in place.

    H : (6N, 6N), g : (6N,), views ``i`` (source) and ``j`` (target); Ji, Jj : (rows, 6);
    r, w : (rows,). Minimising ``Σ w (r + J·xi)²`` gives ``H xi = -g``.
    """
    a, b = slice(6 * i, 6 * i + 6), slice(6 * j, 6 * j + 6)
    wJi, wJj = Ji * w[:, None], Jj * w[:, None]
    H[a, a] += Ji.T @ wJi
    H[b, b] += Jj.T @ wJj
    cross = Ji.T @ wJj
    H[a, b] += cross
    H[b, a] += cross.T
    g[a] += wJi.T @ r
    g[b] += wJj.T @ r


def kabsch(A: np.ndarray, B: np.ndarray, w: np.ndarray) -> np.ndarray:
    """The rigid motion (4, 4) that best maps points ``A`` onto ``B`` (closed form, SVD).

    A, B : (m, 3) mm, paired; w : (m,) weights. Minimises ``Σ w |R A + t - B|²``
    (Arun, Huang & Blostein 1987; Besl & McKay's ICP step).
    """
    w = w / w.sum()
    ca, cb = w @ A, w @ B
    S = (A - ca).T @ ((B - cb) * w[:, None])
    U, _, Vt = np.linalg.svd(S)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])  # no reflections
    R = Vt.T @ D @ U.T
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = cb - R @ ca
    return T
