"""Closed-form eigen-decomposition of many symmetric 3×3 matrices (neighbourhood covariances).

The trigonometric solution of the characteristic cubic, then the eigenvector as the
largest cross product of two rows of A − λ I: about 10x faster than ``np.linalg.eigh``
on millions of tiny matrices, and as accurate where λ_min is separated from the middle
eigenvalue (the only case in which a normal is used). Normals (cloud, register) and the
surface variation of simplification all come from here.
"""

from __future__ import annotations

import numpy as np


def smallest_eigen(a, b, c, d, e, f):
    """Matrices [[a, d, e], [d, b, f], [e, f, c]], each entry an (m,) array.

    Returns l0 <= l1, the two smallest eigenvalues (m,), and a unit eigenvector of l0, (m, 3).
    """
    with np.errstate(invalid="ignore", divide="ignore"):
        q = (a + b + c) / 3.0
        p1 = d * d + e * e + f * f
        aq, bq, cq = a - q, b - q, c - q
        p = np.sqrt((aq * aq + bq * bq + cq * cq + 2.0 * p1) / 6.0)
        # B = (A - q I) / p; r = det(B) / 2 in [-1, 1].
        det = aq * (bq * cq - f * f) - d * (d * cq - f * e) + e * (d * f - bq * e)
        r = np.clip(det / (2.0 * p * p * p), -1.0, 1.0)
        r = np.where(p > 0, r, 0.0)
        phi = np.arccos(r) / 3.0
        big = q + 2.0 * p * np.cos(phi)
        l0 = q + 2.0 * p * np.cos(phi + 2.0 * np.pi / 3.0)
        l1 = 3.0 * q - big - l0
        # Rows of A - l0 I; the eigenvector is orthogonal to all of them.
        r0 = (a - l0, d, e)
        r1 = (d, b - l0, f)
        r2 = (e, f, c - l0)
        cands = [_cross3(r0, r1), _cross3(r0, r2), _cross3(r1, r2)]
        norms = [v[0] * v[0] + v[1] * v[1] + v[2] * v[2] for v in cands]
        best = np.argmax(np.stack(norms), axis=0)
        vec = np.stack([np.choose(best, [v[i] for v in cands]) for i in range(3)], axis=-1)
        vec /= np.sqrt(np.maximum(np.choose(best, norms), 1e-300))[..., None]
    return l0, l1, vec


def _cross3(u, v):
    return (u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0])


def upper_triangle(cov: np.ndarray):
    """(…, 3, 3) symmetric matrices → the six entries (a, b, c, d, e, f) of :func:`smallest_eigen`."""
    return cov[..., 0, 0], cov[..., 1, 1], cov[..., 2, 2], cov[..., 0, 1], cov[..., 0, 2], cov[..., 1, 2]
