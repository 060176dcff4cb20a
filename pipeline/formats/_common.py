"""Input checks shared by the format writers: shapes, finiteness, face indices."""

from __future__ import annotations

from pathlib import Path

import numpy as np

#: Decimals of every coordinate written as text, in mm. The scans' noise is about 10 µm and
#: their finest detail about 1 µm; 6 decimals (1 nm) keep the rounding a thousand times
#: below that, so a text export loses nothing a float64 round trip would keep. Normals get
#: the same 6 decimals (an angle error below 1e-6 rad).
DECIMALS = 6


def check_points(path: Path, points, name: str = "points") -> np.ndarray:
    """(n, 3) float64 copy-free view of ``points``; ValueError naming the file if malformed."""
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"{path}: {name} must have shape (n, 3), got {points.shape}")
    if not np.all(np.isfinite(points)):
        raise ValueError(f"{path}: {name} hold NaN or infinite values")
    return points


def check_normals(path: Path, normals, n: int) -> np.ndarray | None:
    if normals is None:
        return None
    normals = check_points(path, normals, "normals")
    if len(normals) != n:
        raise ValueError(f"{path}: {len(normals)} normals for {n} points")
    return normals


def check_triangles(path: Path, faces, n_vertices: int) -> np.ndarray:
    """(m, 3) int64 triangles with every index in 0 … n_vertices - 1."""
    faces = np.asarray(faces)
    if faces.ndim != 2 or faces.shape[1] != 3 or (faces.size and faces.dtype.kind not in "iu"):
        raise ValueError(
            f"{path}: faces must be an (m, 3) integer array of triangles, got shape {faces.shape}, dtype {faces.dtype}"
        )
    faces = faces.astype(np.int64, copy=False)
    if faces.size and (faces.min() < 0 or faces.max() >= n_vertices):
        raise ValueError(f"{path}: face vertex indices must lie in 0 … {n_vertices - 1}")
    return faces


def facet_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(m, 3) unit normals of triangles by the right-hand rule; (0, 0, 0) for a degenerate one."""
    tri = vertices[faces]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(cross, axis=1, keepdims=True)
    return np.divide(cross, length, out=np.zeros_like(cross), where=length > 0)


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(n, 3) unit vertex normals, the area-weighted mean of the faces around each vertex
    ((0, 0, 0) for a vertex no face uses)."""
    tri = vertices[faces]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])  # length = 2 × area
    corners = faces.reshape(-1)
    acc = np.stack(
        [np.bincount(corners, weights=np.repeat(cross[:, c], 3), minlength=len(vertices)) for c in range(3)], axis=1
    )
    length = np.linalg.norm(acc, axis=1, keepdims=True)
    return np.divide(acc, length, out=np.zeros_like(acc), where=length > 0)
