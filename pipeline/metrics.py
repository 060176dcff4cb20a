"""Distances between measured points and a true surface, for benchmarks and tests."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def closest_points_on_triangles(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Closest point to each ``p`` on triangle (a, b, c), row by row (Ericson, RTCD 5.1.5).

    p, a, b, c : (n, 3) float64. Returns (n, 3) float64.
    """
    ab, ac, ap = b - a, c - a, p - a
    d1 = np.einsum("ij,ij->i", ab, ap)
    d2 = np.einsum("ij,ij->i", ac, ap)
    bp = p - b
    d3 = np.einsum("ij,ij->i", ab, bp)
    d4 = np.einsum("ij,ij->i", ac, bp)
    cp = p - c
    d5 = np.einsum("ij,ij->i", ab, cp)
    d6 = np.einsum("ij,ij->i", ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = 1.0 / (va + vb + vc)
        v = vb * denom
        w = vc * denom
        out = a + ab * v[:, None] + ac * w[:, None]  # interior
        # Edge regions, then vertex regions (later assignments win, as in the reference order reversed).
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        m = (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0)
        out[m] = (b + (c - b) * t_bc[:, None])[m]
        t_ac = d2 / (d2 - d6)
        m = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
        out[m] = (a + ac * t_ac[:, None])[m]
        t_ab = d1 / (d1 - d3)
        m = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
        out[m] = (a + ab * t_ab[:, None])[m]
    m = (d6 >= 0) & (d5 <= d6)
    out[m] = c[m]
    m = (d3 >= 0) & (d4 <= d3)
    out[m] = b[m]
    m = (d1 <= 0) & (d2 <= 0)
    out[m] = a[m]
    return out


class SurfaceDistance:
    """Exact point-to-mesh distance for fine meshes (triangles small against the error scale).

    Candidate triangles are the ``k`` whose centroids are nearest; the exact
    point-triangle distance is taken over those.

    vertices : (v, 3) float64 mm; faces : (f, 3) int.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, k: int = 8):
        self.tri = np.asarray(vertices, dtype=np.float64)[np.asarray(faces)]
        self.normals = np.cross(self.tri[:, 1] - self.tri[:, 0], self.tri[:, 2] - self.tri[:, 0])
        self.normals /= np.linalg.norm(self.normals, axis=1, keepdims=True) + 1e-300
        self.tree = cKDTree(self.tri.mean(axis=1))
        self.k = k

    def __call__(self, points: np.ndarray, chunk: int = 200_000) -> tuple[np.ndarray, np.ndarray]:
        """points : (n, 3) float64 mm. Returns (unsigned distance (n,), signed distance (n,)) in mm;
        the sign is positive outside (along the nearest triangle's normal)."""
        points = np.asarray(points, dtype=np.float64)
        dist = np.empty(len(points))
        signed = np.empty(len(points))
        for s in range(0, len(points), chunk):
            p = points[s : s + chunk]
            _, idx = self.tree.query(p, k=self.k, workers=-1)
            idx = idx.reshape(len(p), -1)
            best = np.full(len(p), np.inf)
            best_sign = np.zeros(len(p))
            for j in range(idx.shape[1]):
                t = self.tri[idx[:, j]]
                q = closest_points_on_triangles(p, t[:, 0], t[:, 1], t[:, 2])
                d = np.linalg.norm(p - q, axis=1)
                better = d < best
                best[better] = d[better]
                side = np.sign(np.einsum("ij,ij->i", p - q, self.normals[idx[:, j]]))
                best_sign[better] = side[better]
            dist[s : s + chunk] = best
            signed[s : s + chunk] = best * np.where(best_sign == 0, 1.0, best_sign)
        return dist, signed


def distance_summary(d: np.ndarray, beyond_mm: float = 0.5) -> dict[str, float]:
    """Median, RMS, 95th percentile (µm) and the share beyond ``beyond_mm`` of distances in mm."""
    d = np.abs(np.asarray(d, dtype=np.float64))
    if d.size == 0:
        return {
            "n": 0,
            "median_um": float("nan"),
            "rms_um": float("nan"),
            "p95_um": float("nan"),
            "beyond_share": float("nan"),
        }
    return {
        "n": int(d.size),
        "median_um": float(np.median(d) * 1e3),
        "rms_um": float(np.sqrt(np.mean(d * d)) * 1e3),
        "p95_um": float(np.percentile(d, 95) * 1e3),
        "beyond_share": float(np.mean(d > beyond_mm)),
    }


def completeness(truth_points: np.ndarray, measured: np.ndarray, radius_mm: float = 0.5) -> float:
    """Share of ``truth_points`` (m, 3) that have a ``measured`` (n, 3) point within ``radius_mm``."""
    if len(truth_points) == 0:
        return float("nan")
    if len(measured) == 0:
        return 0.0
    d, _ = cKDTree(measured).query(truth_points, k=1, distance_upper_bound=radius_mm, workers=-1)
    return float(np.mean(np.isfinite(d)))
