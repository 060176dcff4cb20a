"""Wavefront OBJ: a triangle mesh with per-vertex normals (``v``, ``vn``, ``f a//a b//b c//c``).

Indices are 1-based and each vertex's normal has the vertex's own index. Coordinates in
mm with :data:`~pipeline.formats._common.DECIMALS` decimals.
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterable

import numpy as np

from pipeline.cache import atomic_path
from pipeline.formats import text
from pipeline.formats._common import DECIMALS, check_normals, check_points, check_triangles, vertex_normals

CHUNK = 200_000


def write_obj(path: Path | str, vertices, faces, normals=None, comments: Iterable[str] = (), colours=None) -> Path:
    """Write a triangle mesh as OBJ atomically.

    vertices : (n, 3) float, mm.
    faces : (m, 3) int, vertex indices (0-based here; written 1-based).
    normals : (n, 3) float or None (then area-weighted vertex normals are computed).
    comments : lines written as ``# …`` at the top.
    colours : (n, 3) uint8 sRGB or None: vertex colours, written after each ``v`` as three
        numbers 0 … 1 (the common ``v x y z r g b`` extension that MeshLab, Blender and assimp read).
    Returns the path written.
    """
    path = Path(path)
    vertices = check_points(path, vertices, "vertices")
    faces = check_triangles(path, faces, len(vertices))
    normals = check_normals(path, normals, len(vertices))
    if normals is None:
        normals = vertex_normals(vertices, faces)
    head = "".join(f"# {line}\n" for line in comments)
    head += f"# {len(vertices)} vertices, {len(faces)} triangles, mm\n"
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        f.write(head.encode("ascii", errors="replace"))
        if colours is not None:
            colours = np.asarray(colours, dtype=np.float64)
            if colours.shape != (len(vertices), 3):
                raise ValueError(f"{path}: colours must have shape ({len(vertices)}, 3), got {colours.shape}")
            vertices = np.concatenate([vertices, colours / 255.0], axis=1)
        for key, values in ((b"v ", vertices), (b"vn ", normals)):
            for a, b in text.chunks(len(values), CHUNK):
                block = text.fixed(values[a:b], DECIMALS)
                f.write(text.squeeze(text.join(b - a, [key] + text.fields(block, b" ") + [b"\n"])))
        for a, b in text.chunks(len(faces), CHUNK):
            index = text.integers(faces[a:b] + 1)
            parts: list = [b"f "]
            for k in range(3):
                parts += [index[:, k], b"//", index[:, k], b" " if k < 2 else b"\n"]
            f.write(text.squeeze(text.join(b - a, parts)))
    return path
