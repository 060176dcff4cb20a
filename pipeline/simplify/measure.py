"""How much surface detail a simplified cloud keeps, against a true surface.

For benchmarks and tests on simulated sessions; the caller supplies the true mesh's
vertices and a distance function (``pipeline.metrics.SurfaceDistance``), nothing here
reads the truth itself.

**High-curvature regions** are defined on the true surface: every true vertex near the
scan gets the surface variation σ of its ``k`` nearest true vertices (a neighbourhood of
about 1 mm radius on the 0.25 mm bust mesh), and the top ``share`` of them is "curved".
A simplified point belongs to a curved region when its nearest sampled true vertex does.
Measured per method: the RMS distance of its points to the true surface overall and in
the curved regions, the share of its points there, and the mean distance from curved true
vertices to the nearest simplified point (how finely the detail is still sampled).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from pipeline.simplify.pca import smallest_eigenvalue_share


@dataclass
class CurvedRegions:
    """Sampled true vertices near the scan and which of them are highly curved."""

    vertices: np.ndarray  # (m, 3) mm
    sigma: np.ndarray  # (m,) surface variation at the measuring scale
    curved: np.ndarray  # (m,) bool
    tree: cKDTree

    def of(self, points: np.ndarray) -> np.ndarray:
        """(n,) bool: which points lie in a curved region (their nearest sampled vertex is curved)."""
        _, j = self.tree.query(points, k=1, workers=-1)
        return self.curved[j]


def curved_regions(
    true_vertices: np.ndarray,
    scanned: np.ndarray,
    k: int = 48,
    share: float = 0.10,
    near_mm: float = 0.5,
    samples: int = 200_000,
    seed: int = 0,
) -> CurvedRegions:
    """True vertices within ``near_mm`` of the scan, the top ``share`` by surface variation curved.

    true_vertices : (v, 3) mm, a fine mesh's vertices; scanned : (n, 3) the measured cloud.
    """
    d, _ = cKDTree(scanned).query(true_vertices, k=1, distance_upper_bound=near_mm, workers=-1)
    near = np.flatnonzero(np.isfinite(d))
    rng = np.random.default_rng(seed)
    if near.size > samples:
        near = np.sort(rng.choice(near, size=samples, replace=False))
    v = true_vertices[near]
    _, idx = cKDTree(true_vertices).query(v, k=k, workers=-1)
    rel = true_vertices[idx] - v[:, None, :]
    mean = rel.mean(axis=1)
    iu = np.triu_indices(3)
    second = np.einsum("nki,nkj->nij", rel, rel)[:, iu[0], iu[1]] / k
    sigma = smallest_eigenvalue_share(second - mean[:, iu[0]] * mean[:, iu[1]])
    curved = sigma >= np.quantile(sigma, 1.0 - share)
    return CurvedRegions(v, sigma, curved, cKDTree(v))


def detail_report(points: np.ndarray, distance, regions: CurvedRegions) -> dict:
    """Accuracy and sampling of a simplified cloud, overall and in the curved regions.

    points : (n, 3) mm; distance : callable (n, 3) → (unsigned, signed) mm distances to the
    true surface. Returns µm figures: ``rms_um`` and ``rms_curved_um`` (point-to-surface),
    ``curved_share`` (of the points), ``gap_curved_um`` (mean distance from curved true
    vertices to the nearest point) and ``gap_um`` (the same over all sampled vertices).
    """
    d, _ = distance(points)
    in_curved = regions.of(points)
    gaps, _ = cKDTree(points).query(regions.vertices, k=1, workers=-1)
    return {
        "points": int(len(points)),
        "rms_um": float(np.sqrt(np.mean(d**2)) * 1e3),
        "rms_curved_um": float(np.sqrt(np.mean(d[in_curved] ** 2)) * 1e3) if in_curved.any() else float("nan"),
        "curved_share": float(in_curved.mean()),
        "gap_um": float(gaps.mean() * 1e3),
        "gap_curved_um": float(gaps[regions.curved].mean() * 1e3),
    }
