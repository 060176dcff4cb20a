"""Layer thickness where views overlap, before and after fusion, without any truth.

At sample places on the overlap (fused points that merged two or more views), the points
within a few point spacings are fitted by a local quadric along the fused normal there; a
layer's thickness at that place is the RMS residual of the fit (curvature and tilt drop
out). Before fusion the points are every registered view's (a seam between misplaced views
adds its separation to the noise), after it the fused cloud's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree


@dataclass
class LayerThickness:
    """Median and 95th percentile over the places, µm; ``places`` measured, ``radius_mm`` used."""

    before_median_um: float
    before_p95_um: float
    after_median_um: float
    after_p95_um: float
    places: int
    radius_mm: float


def tangent_frames(normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors (m, 3) each, orthogonal to each other and to the unit ``normals`` (m, 3)."""
    helper = np.where(np.abs(normals[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    u = np.cross(normals, helper)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    return u, np.cross(normals, u)


def spread_about_quadrics(
    points: np.ndarray, centres: np.ndarray, normals: np.ndarray, radius_mm: float, min_points: int = 12
) -> np.ndarray:
    """Per centre, the RMS residual of ``points`` within ``radius_mm`` from a fitted local quadric.

    In the frame (u, v, n) of each centre, the offsets h along the normal are fitted by
    h = a u² + b uv + c v² + d u + e v + f (least squares), so the surface's curvature and
    tilt drop out and what is left is the layer's own spread. points : (n, 3) mm; centres,
    normals : (m, 3) (normals unit). Returns (m,) mm, NaN where fewer than ``min_points``.
    """
    neighbours = cKDTree(points).query_ball_point(centres, radius_mm, workers=-1)
    counts = np.fromiter((len(n) for n in neighbours), np.int64, len(neighbours))
    flat = np.fromiter((i for n in neighbours for i in n), np.int64, int(counts.sum()))
    owner = np.repeat(np.arange(len(centres)), counts)
    u_axis, v_axis = tangent_frames(normals)
    d = points[flat] - centres[owner]
    u = np.einsum("ij,ij->i", d, u_axis[owner]) / radius_mm  # scaled: a well-conditioned system
    v = np.einsum("ij,ij->i", d, v_axis[owner]) / radius_mm
    h = np.einsum("ij,ij->i", d, normals[owner])
    phi = np.stack([u * u, u * v, v * v, u, v, np.ones_like(u)], axis=1)  # (k, 6)
    m = len(centres)
    A = np.zeros((m, 6, 6))
    b = np.zeros((m, 6))
    for i in range(6):
        b[:, i] = np.bincount(owner, phi[:, i] * h, m)
        for j in range(i, 6):
            A[:, i, j] = A[:, j, i] = np.bincount(owner, phi[:, i] * phi[:, j], m)
    ok = counts >= min_points
    A[~ok] = np.eye(6)  # placeholders; their result is NaN below
    coef = np.linalg.solve(A + 1e-12 * np.eye(6), b[:, :, None])[:, :, 0]
    residual = h - np.einsum("ij,ij->i", phi, coef[owner])
    rms = np.sqrt(np.bincount(owner, residual**2, m) / np.maximum(counts - 6, 1))
    return np.where(ok, rms, np.nan)


def layer_thickness(
    view_points: list[np.ndarray],
    fused_points: np.ndarray,
    fused_normals: np.ndarray,
    fused_flag: np.ndarray,
    spacing_mm: float,
    places: int = 3000,
    seed: int = 0,
) -> LayerThickness | None:
    """Thickness before (all views' points, object frame) and after fusion at ``places`` random
    fused points of the overlap, over a radius of 4 point spacings (at least 0.3 mm).
    Returns None when nothing was fused."""
    radius_mm = max(0.3, 4.0 * spacing_mm)
    candidates = np.flatnonzero(np.asarray(fused_flag).astype(bool))
    if len(candidates) == 0 or not view_points:
        return None
    pick = np.random.default_rng(seed).choice(candidates, size=min(places, len(candidates)), replace=False)
    centres = fused_points[pick]
    normals = fused_normals[pick] / np.linalg.norm(fused_normals[pick], axis=1, keepdims=True)
    before = spread_about_quadrics(np.concatenate(view_points), centres, normals, radius_mm)
    after = spread_about_quadrics(fused_points, centres, normals, radius_mm)
    ok = np.isfinite(before) & np.isfinite(after)
    if not ok.any():
        return None
    b, a = before[ok] * 1e3, after[ok] * 1e3
    return LayerThickness(
        before_median_um=float(np.median(b)),
        before_p95_um=float(np.percentile(b, 95)),
        after_median_um=float(np.median(a)),
        after_p95_um=float(np.percentile(a, 95)),
        places=int(ok.sum()),
        radius_mm=radius_mm,
    )
