"""How well posed scans fit one another, by one measure independent of any registration's
rules (:class:`PairFit`; the registration benchmark and tests compare poses with it)."""

from __future__ import annotations

import numpy as np

from pipeline.importers.stanford_bunny import RING_PAIRS


class PairFit:
    """The common measure of how well posed scans fit, independent of any registration's rules.

    For each pair (i, j), every point of i placed in j's frame and every point of j in i's,
    the nearest point of the other scan within ``distance`` mm, the residual along that
    point's normal (PCA, 12 neighbours); no rim rule, no normal test, no weights.
    points : list of (n_k, 3) mm, scanner frames.
    """

    def __init__(self, points: list[np.ndarray], distance: float = 1.0):
        from scipy.spatial import cKDTree

        from pipeline.register.normals import estimate_normals_pca

        self.points, self.distance = points, distance
        self.trees = [cKDTree(p) for p in points]
        self.normals = [estimate_normals_pca(p, 12, tree=t) for p, t in zip(points, self.trees)]

    def __call__(self, poses: np.ndarray, pairs=RING_PAIRS) -> dict[tuple[int, int], tuple[float, float]]:
        """{pair: (share of both scans' points matched, RMS point-to-plane residual mm)} at ``poses`` (N, 4, 4)."""
        from pipeline.register.rigid import invert

        out = {}
        for i, j in pairs:
            sq, hit, total = 0.0, 0, 0
            for s, t in ((i, j), (j, i)):
                rel = invert(poses[t]) @ poses[s]
                P = self.points[s] @ rel[:3, :3].T + rel[:3, 3]
                d, idx = self.trees[t].query(P, distance_upper_bound=self.distance, workers=-1)
                ok = np.isfinite(d)
                r = np.einsum("ij,ij->i", P[ok] - self.points[t][idx[ok]], self.normals[t][idx[ok]])
                sq, hit, total = sq + float(r @ r), hit + int(ok.sum()), total + len(P)
            out[(i, j)] = (hit / total, float(np.sqrt(sq / hit)) if hit else float("nan"))
        return out
