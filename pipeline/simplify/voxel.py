"""Uniform voxel-grid clustering: every occupied cube of side ``size`` is one cluster."""

from __future__ import annotations

import numpy as np

from pipeline.simplify.search import solve_decreasing


def voxel_keys(points: np.ndarray, size: float) -> np.ndarray:
    """(n,) int64 key of each point's voxel: the integer cell coordinates, 21 bits each.

    points : (n, 3) mm; size : voxel side, mm (a million cells a side at most).
    """
    cell = np.floor((points - points.min(axis=0)) / size).astype(np.int64)
    if cell.size and cell.max() >= 1 << 21:
        raise ValueError(f"voxel size {size} mm is too small for a cloud this large")
    return (cell[:, 0] << 42) | (cell[:, 1] << 21) | cell[:, 2]


def voxel_labels(points: np.ndarray, size: float) -> np.ndarray:
    """(n,) int cluster label of each point: the index of its occupied voxel."""
    return np.unique(voxel_keys(points, size), return_inverse=True)[1].reshape(-1)


def voxel_count(points: np.ndarray, size: float) -> int:
    """Number of occupied voxels of side ``size`` mm."""
    # Sort and count changes: NumPy 2.4's plain np.unique is ~50x slower on 10⁶ int64 keys.
    key = np.sort(voxel_keys(points, size))
    return int(key.size and 1 + np.count_nonzero(key[1:] != key[:-1]))


def voxel_size_for(
    points: np.ndarray, target: int, tolerance: float = 0.01, max_iterations: int = 30
) -> tuple[float, int]:
    """The voxel side (mm) whose occupied voxels number ``target`` within ``tolerance``.

    The count falls roughly as a power of the size (−2 for voxels much larger than the
    point spacing, flatter near it), so the search (:func:`solve_decreasing`) steps by
    secant in log-log, bisecting a bracket when the secant leaves it. Returns (size,
    count) of the closest found.
    """
    n = len(points)
    target = int(min(max(target, 1), n))
    extent = float(np.max(points.max(axis=0) - points.min(axis=0))) or 1.0
    start = extent / np.sqrt(target)  # a surface of about extent² area
    size, count = solve_decreasing(
        lambda s: voxel_count(points, s),
        target,
        start,
        0.0,
        np.inf,
        tolerance,
        max_iterations,
        slope=-2.0,
        flattest=-0.2,
    )
    return float(size), int(count)
