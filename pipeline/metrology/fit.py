"""Least-squares fits of the artefacts' shapes (Gaussian, i.e. geometric least squares).

Sphere: the algebraic fit (linear in centre and ``|c|² - r²``) starts a Gauss-Newton
iteration on the true radial distances ``|p - c| - r``. Plane: the total least-squares plane
through the centroid (the smallest principal axis). Both are also given as batched minimal
solvers for RANSAC (:mod:`pipeline.metrology.segment`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Sphere:
    """centre : (3,) mm; radius : mm."""

    centre: np.ndarray
    radius: float

    def residuals(self, points: np.ndarray) -> np.ndarray:
        """(n,) signed radial distances of ``points`` (n, 3) mm: + outside, mm."""
        return np.linalg.norm(points - self.centre, axis=1) - self.radius


@dataclass
class Plane:
    """point : (3,) mm on the plane; normal : (3,) unit."""

    point: np.ndarray
    normal: np.ndarray

    def residuals(self, points: np.ndarray) -> np.ndarray:
        """(n,) signed distances of ``points`` (n, 3) along the normal, mm."""
        return (points - self.point) @ self.normal


def sphere_algebraic(points: np.ndarray) -> Sphere:
    """Linear sphere fit: |p|² = 2 p·c + (r² - |c|²). points : (n ≥ 4, 3) mm."""
    centroid = points.mean(axis=0)
    q = points - centroid  # centred for conditioning
    A = np.column_stack([2.0 * q, np.ones(len(q))])
    b = np.einsum("ij,ij->i", q, q)
    sol, *_ = np.linalg.lstsq(A, b, rcond=None)
    c = sol[:3]
    r2 = sol[3] + c @ c
    return Sphere(centre=c + centroid, radius=float(np.sqrt(max(r2, 0.0))))


def fit_sphere(points: np.ndarray, start: Sphere | None = None, iterations: int = 20) -> Sphere:
    """Geometric least-squares sphere (free radius) through ``points`` (n ≥ 4, 3) mm.

    Minimises the sum of squared radial distances by Gauss-Newton from ``start`` (or the
    algebraic fit); converges in a few steps on a sphere cap of any extent.
    """
    points = np.asarray(points, dtype=np.float64)
    s = start or sphere_algebraic(points)
    c, r = np.array(s.centre, dtype=np.float64), float(s.radius)
    for _ in range(iterations):
        d = points - c
        dist = np.linalg.norm(d, axis=1)
        u = d / np.maximum(dist, 1e-300)[:, None]
        res = dist - r
        J = np.column_stack([-u, -np.ones(len(points))])  # d(res)/d(c, r)
        step, *_ = np.linalg.lstsq(J, -res, rcond=None)
        c += step[:3]
        r += step[3]
        if np.abs(step).max() < 1e-10:
            break
    return Sphere(centre=c, radius=r)


def fit_plane(points: np.ndarray) -> Plane:
    """Total least-squares plane through ``points`` (n ≥ 3, 3) mm."""
    points = np.asarray(points, dtype=np.float64)
    centroid = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - centroid, full_matrices=False)
    return Plane(point=centroid, normal=vt[2])


def spheres_through(samples: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Spheres through 4 points each, batched: samples (m, 4, 3) → centres (m, 3), radii (m,).

    Degenerate (coplanar) samples give NaN.
    """
    p0 = samples[:, 0]
    d = samples[:, 1:] - p0[:, None]  # (m, 3, 3)
    rhs = 0.5 * np.einsum("mkj,mkj->mk", d, d)
    det = np.linalg.det(d)
    ok = np.abs(det) > 1e-12 * np.maximum(np.abs(d).max(axis=(1, 2)) ** 3, 1e-300)
    x = np.full((len(samples), 3), np.nan)
    if ok.any():
        x[ok] = np.linalg.solve(d[ok], rhs[ok][..., None])[..., 0]
    return p0 + x, np.linalg.norm(x, axis=1)


def planes_through(samples: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Planes through 3 points each: samples (m, 3, 3) → points (m, 3), unit normals (m, 3)
    (NaN normals for collinear samples)."""
    n = np.cross(samples[:, 1] - samples[:, 0], samples[:, 2] - samples[:, 0])
    length = np.linalg.norm(n, axis=1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        n = np.where(length > 1e-12, n / length, np.nan)
    return samples[:, 0], n
