"""Light copies of a big mesh for display (previews, the report's viewer), by vertex clustering.

Not for measurement: clustering moves vertices by up to a cell; it is used because it takes a
fraction of a second on millions of faces where quadric edge collapse took 20–35 s.
"""

from __future__ import annotations

import numpy as np


def cluster_vertices(vertices: np.ndarray, faces: np.ndarray, cell: float) -> tuple[np.ndarray, np.ndarray]:
    """Vertex clustering: one vertex per occupied cube of side ``cell`` mm (the mean of its vertices).

    Faces whose corners fall into fewer than three cells vanish, duplicates are dropped; the
    remaining faces keep their winding. Returns vertices (k, 3) float64 and faces (m', 3) int64.
    """
    v = np.asarray(vertices, dtype=np.float64)
    q = np.floor((v - v.min(axis=0)) / cell).astype(np.int64)
    span = q.max(axis=0) + 1
    key = (q[:, 0] * span[1] + q[:, 1]) * span[2] + q[:, 2]
    _, inverse = np.unique(key, return_inverse=True)
    inverse = inverse.ravel()
    k = int(inverse.max()) + 1
    count = np.bincount(inverse, minlength=k).astype(np.float64)
    merged: np.ndarray = np.stack([np.bincount(inverse, weights=v[:, a], minlength=k) for a in range(3)], axis=1)
    merged /= np.maximum(count, 1.0)[:, None]
    f = inverse[np.asarray(faces, dtype=np.int64)]
    f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 2] != f[:, 0])]
    _, first = np.unique(np.sort(f, axis=1), axis=0, return_index=True)
    f = f[np.sort(first)]
    used = np.zeros(k, bool)
    used[f.ravel()] = True
    renumber = np.cumsum(used) - 1
    return merged[used], renumber[f]


def decimate_for_display(
    vertices: np.ndarray, faces: np.ndarray, max_faces: int, tries: int = 6
) -> tuple[np.ndarray, np.ndarray]:
    """At most ``max_faces`` faces: the mesh itself if it is small enough, else vertex-clustered.

    The first cell size assumes a regular triangulation (2 faces per cell² of area); each
    further try scales the cell by the square root of the excess. Vertex clustering is used,
    not quadric edge collapse, because it takes a fraction of a second on millions of faces
    (quadric decimation took 20–35 s on 1 M faces) and a preview needs no more.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    if len(f) <= max_faces:
        return v, f
    tri = v[f]
    area = 0.5 * float(np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum())
    cell = np.sqrt(2.0 * area / max_faces)
    for _ in range(tries):
        dv, df = cluster_vertices(v, f, cell)
        if len(df) <= max_faces:
            return dv, df
        cell *= 1.05 * np.sqrt(len(df) / max_faces)
    return dv, df
