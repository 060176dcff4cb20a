"""Where a surface is supported by data, and a copy without the parts that are not.

A vertex's support is its distance to the nearest sample, mm. Poisson puts vertices near the
samples wherever there are samples (a few tenths of the sample spacing); where the surface
bridges a region without data, the support grows with the distance to the nearest edge of
that region. A face is trimmed when a corner's support exceeds ``k`` sample spacings.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def support(vertices: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(distance to the nearest sample (v,) mm, that sample's index (v,)) for every vertex.

    vertices : (v, 3) float64 mm; points : (n, 3) float64 mm, the samples.
    """
    d, i = cKDTree(points).query(vertices, k=1, workers=-1)
    return d, i


def trim_faces(faces: np.ndarray, vertex_support: np.ndarray, limit_mm: float) -> np.ndarray:
    """(f,) bool: faces whose three corners lie within ``limit_mm`` of a sample (those kept)."""
    return np.all(vertex_support[faces] <= limit_mm, axis=1)


def compact(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(index of each vertex that a face uses (k,), faces renumbered into them (f, 3))."""
    used = np.unique(faces)
    remap = np.full(len(vertices), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    return used, remap[faces]
