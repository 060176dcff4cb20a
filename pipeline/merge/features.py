"""Thinning a pass's cloud for coarse alignment, and its Fast Point Feature Histograms (FPFH).

FPFH (Rusu, Blodow & Beetz 2009): for every point, the angles between its normal and each
neighbour's within ``radius`` (the Darboux frame ``u = n_i``, ``v = u × d``, ``w = u × v`` of
the unit offset ``d``), binned into three 11-bin histograms (``α = v·n_j``, ``φ = u·d``,
``θ = atan2(w·n_j, u·n_j)``) — its simplified histogram (SPFH) — and then each point's SPFH plus
its neighbours' weighted by inverse distance. The descriptor depends only on the local shape, so
two passes of one object in any orientation get matching descriptors where they see the same
surface. Everything is vectorised over the neighbour pairs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

#: Bins per angle of the histogram (Rusu et al. use 11; 3 × 11 = 33 values per point).
BINS = 11


@dataclass
class Thinned:
    """A cloud thinned to one point per voxel: points, normals (m, 3) mm / unit, voxel (mm)."""

    points: np.ndarray
    normals: np.ndarray
    voxel_mm: float


def voxel_thin(points: np.ndarray, normals: np.ndarray, voxel_mm: float) -> Thinned:
    """One point per occupied voxel: the mean of its points, and their mean normal (normalised).

    points, normals : (n, 3) float64, mm and unit vectors; voxel_mm : the voxel's edge, mm.
    """
    _, inverse, counts = np.unique(voxel_keys(points, voxel_mm), return_inverse=True, return_counts=True)
    inverse = inverse.ravel()
    m = len(counts)
    p = np.zeros((m, 3))
    n = np.zeros((m, 3))
    for k in range(3):
        p[:, k] = np.bincount(inverse, points[:, k], m) / counts
        n[:, k] = np.bincount(inverse, normals[:, k], m)
    length = np.linalg.norm(n, axis=1)
    keep = length > 1e-9
    return Thinned(p[keep], n[keep] / length[keep, None], voxel_mm)


def voxel_keys(points: np.ndarray, voxel_mm: float) -> np.ndarray:
    """(n,) int64: one number per voxel of edge ``voxel_mm`` that holds each point (n, 3) mm."""
    cells = np.floor(points / voxel_mm).astype(np.int64)
    cells -= cells.min(axis=0)
    dims = cells.max(axis=0) + 1
    return (cells[:, 0] * dims[1] + cells[:, 1]) * dims[2] + cells[:, 2]


def voxel_for_count(points: np.ndarray, target: int, spacing_mm: float) -> float:
    """The voxel edge (mm) that leaves about ``target`` occupied voxels of ``points`` (n, 3).

    The surface's area is measured by the voxels it occupies at a first guess (its points at
    ``spacing_mm`` each), then the edge is scaled to the target count (a surface's voxel count
    goes as 1 / edge²); never finer than two point spacings.
    """
    guess = spacing_mm * np.sqrt(max(len(points), 1) / target)
    for _ in range(2):
        occupied = len(np.unique(voxel_keys(points, guess)))
        guess *= np.sqrt(occupied / target)
    return float(max(guess, 2.0 * spacing_mm))


def fpfh(points: np.ndarray, normals: np.ndarray, radius_mm: float) -> np.ndarray:
    """FPFH descriptors (m, 33) float64 of points (m, 3) mm with unit normals (m, 3).

    Each row sums to 300 (three histograms normalised to 100 each); a point without neighbours
    within ``radius_mm`` gets zeros.
    """
    m = len(points)
    tree = cKDTree(points)
    pairs = tree.query_pairs(radius_mm, output_type="ndarray")
    i = np.concatenate([pairs[:, 0], pairs[:, 1]])
    j = np.concatenate([pairs[:, 1], pairs[:, 0]])
    d = points[j] - points[i]
    dist = np.linalg.norm(d, axis=1)
    ok = dist > 1e-12
    i, j, d, dist = i[ok], j[ok], d[ok] / dist[ok, None], dist[ok]
    u = normals[i]
    nj = normals[j]
    v = np.cross(u, d)
    v_len = np.linalg.norm(v, axis=1)
    good = v_len > 1e-12
    i, j, d, dist, u, nj, v = i[good], j[good], d[good], dist[good], u[good], nj[good], v[good] / v_len[good, None]
    w = np.cross(u, v)
    alpha = np.einsum("ij,ij->i", v, nj)
    phi = np.einsum("ij,ij->i", u, d)
    theta = np.arctan2(np.einsum("ij,ij->i", w, nj), np.einsum("ij,ij->i", u, nj))
    bins = np.stack([_bin(alpha, -1.0, 1.0), BINS + _bin(phi, -1.0, 1.0), 2 * BINS + _bin(theta, -np.pi, np.pi)], 1)
    width = 3 * BINS
    spfh = np.bincount((i[:, None] * width + bins).ravel(), minlength=m * width).reshape(m, width).astype(np.float64)
    count = np.bincount(i, minlength=m).astype(np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        spfh = np.where(count[:, None] > 0, spfh * (100.0 / np.maximum(count, 1.0))[:, None], 0.0)
    # Each point's own SPFH plus the inverse-distance weighted mean of its neighbours'.
    # Σ_j spfh_j / d_ij per point i: pairs sorted by i, summed per run (np.add.reduceat).
    order = np.argsort(i, kind="stable")
    i_s, contrib = i[order], spfh[j[order]] / dist[order, None]
    neighbour = np.zeros((m, width))
    if len(i_s):
        starts = np.flatnonzero(np.r_[True, i_s[1:] != i_s[:-1]])
        neighbour[i_s[starts]] = np.add.reduceat(contrib, starts, axis=0)
    weight = np.bincount(i, 1.0 / dist, minlength=m)
    out = spfh + np.where(weight[:, None] > 0, neighbour / np.maximum(weight, 1e-300)[:, None], 0.0)
    total = out.reshape(m, 3, BINS).sum(axis=2, keepdims=True)
    out = np.where(total > 0, out.reshape(m, 3, BINS) * 100.0 / np.maximum(total, 1e-300), 0.0).reshape(m, 3 * BINS)
    return out


def _bin(x: np.ndarray, low: float, high: float) -> np.ndarray:
    """(k,) int: the bin of each value of ``x`` among :data:`BINS` equal bins over [low, high]."""
    return np.clip(((x - low) / (high - low) * BINS).astype(np.int64), 0, BINS - 1)
