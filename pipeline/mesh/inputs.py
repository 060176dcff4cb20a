"""Checks on the cloud a mesh is built from: enough points, finite, spanning three dimensions."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from pipeline.errors import StageError

#: A cloud is flat (or a line) when its thinnest principal extent is below this share of its widest.
FLAT_RATIO = 1e-6


def check_cloud(points: np.ndarray | None, normals: np.ndarray | None, path: Path | None, needs_normals: bool) -> None:
    """Raise StageError naming ``path`` unless the cloud can bound a volume.

    points : (n, 3) float64, mm; normals : (n, 3) or None.
    """
    if points is None or len(points) == 0:
        raise StageError("simplified cloud holds no points; nothing to mesh", path)
    if not np.all(np.isfinite(points)):
        raise StageError("simplified cloud holds non-finite coordinates", path)
    if needs_normals:
        if normals is None:
            raise StageError("simplified cloud has no normals (nx, ny, nz), which this mesh method needs", path)
        if not np.all(np.isfinite(normals)) or np.any(np.linalg.norm(normals, axis=1) < 0.5):
            raise StageError("simplified cloud holds non-finite or zero normals", path)
    distinct = len(np.unique(points, axis=0))
    if distinct < 4:
        raise StageError(f"simplified cloud has only {distinct} distinct point(s); a surface needs at least 4", path)
    # Principal extents: a line has two zero singular values, a plane one.
    s = np.linalg.svd(points - points.mean(axis=0), compute_uv=False)
    if s[1] <= FLAT_RATIO * s[0]:
        raise StageError("simplified cloud is degenerate: all points lie on one line", path)
    if s[2] <= FLAT_RATIO * s[0]:
        raise StageError("simplified cloud is degenerate: all points lie in one plane, which bounds no volume", path)


def sample_spacing(points: np.ndarray) -> float:
    """Median distance from a sample to its nearest other sample, mm (duplicates skipped).

    points : (n, 3) float64, mm, n >= 2.
    """
    d, _ = cKDTree(points).query(points, k=min(4, len(points)), workers=-1)
    d = d[:, 1:]
    nearest = np.where(d > 0, d, np.inf).min(axis=1)
    nearest = nearest[np.isfinite(nearest)]
    return float(np.median(nearest)) if nearest.size else 0.0
