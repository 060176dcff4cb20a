"""Robust point-to-plane ICP of one cloud, as a rigid body, onto another.

The moving cloud's points are matched to their nearest fixed points within a distance that
shrinks level by level (the schedule, from the coarse step's resolution down to a few times
the noise); residuals are distances to the fixed point's tangent plane, weighted by Tukey's
biweight at ``k`` times their robust spread, so the parts one pass sees and the other does not
pull nothing. Pairs whose normals disagree by more than 60° (opposite sides of a thin wall) are
dropped.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from pipeline.register.rigid import apply_twist

#: A pair counts only when its normals are within this angle (degrees).
MAX_NORMAL_ANGLE_DEG = 60.0
#: Tukey's biweight threshold as a multiple of the residuals' robust spread (95 % efficiency).
TUKEY_K = 4.685


@dataclass
class RefineResult:
    """matrix (4, 4) moving → fixed; rms_mm of the inlier residuals at the last level; overlap:
    share of the moving points matched at the last level; steps taken."""

    matrix: np.ndarray
    rms_mm: float
    overlap: float
    steps: int


def point_to_plane(
    moving: np.ndarray,
    moving_normals: np.ndarray,
    fixed: np.ndarray,
    fixed_normals: np.ndarray,
    start: np.ndarray,
    distances_mm: list[float],
    iterations: int = 30,
    tolerance_mm: float = 1e-4,
    lever_mm: float = 100.0,
    fixed_tree: cKDTree | None = None,
) -> RefineResult:
    """Refine the motion ``start`` (4, 4) of ``moving`` (n, 3) onto ``fixed`` (m, 3), mm.

    Normals (n, 3), (m, 3) unit, either orientation. A level ends when a step moves a point at
    ``lever_mm`` from the origin less than ``tolerance_mm``.
    """
    tree = fixed_tree if fixed_tree is not None else cKDTree(fixed)
    min_cos = float(np.cos(np.deg2rad(MAX_NORMAL_ANGLE_DEG)))
    T = start.copy()
    steps = 0
    rms, overlap = float("nan"), 0.0
    for distance in distances_mm:
        for _ in range(iterations):
            P = moving @ T[:3, :3].T + T[:3, 3]
            Pn = moving_normals @ T[:3, :3].T
            d, idx = tree.query(P, k=1, distance_upper_bound=distance, workers=-1)
            ok = np.flatnonzero(np.isfinite(d))
            idx = idx[ok]
            N = fixed_normals[idx]
            ok_n = np.abs(np.einsum("ij,ij->i", N, Pn[ok])) >= min_cos
            ok, idx, N = ok[ok_n], idx[ok_n], N[ok_n]
            overlap = len(ok) / max(len(P), 1)
            if len(ok) < 6:
                return RefineResult(T, float("nan"), overlap, steps)
            p = P[ok]
            r = np.einsum("ij,ij->i", p - fixed[idx], N)
            spread = max(1.4826 * float(np.median(np.abs(r))), 1e-6)
            u = np.minimum(np.abs(r) / (TUKEY_K * spread), 1.0)
            w = (1.0 - u * u) ** 2
            J = np.concatenate([np.cross(p, N), N], axis=1)
            H = J.T @ (J * w[:, None])
            g = J.T @ (w * r)
            H[np.diag_indices(6)] += 1e-9 * np.maximum(np.diag(H), 1e-12) + 1e-12
            xi = np.linalg.solve(H, -g)
            T = apply_twist(xi, T)
            steps += 1
            inl = w > 0
            rms = float(np.sqrt(np.mean(r[inl] ** 2))) if inl.any() else float("nan")
            if np.linalg.norm(xi[:3]) * lever_mm + np.linalg.norm(xi[3:]) < tolerance_mm:
                break
    return RefineResult(T, rms, overlap, steps)
