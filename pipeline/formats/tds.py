"""3D Studio (.3ds): a triangle mesh split into objects within the format's 16-bit limits.

A .3ds file is a tree of chunks (uint16 id, uint32 length including the 6-byte chunk
header, little-endian). Written here::

    MAIN 0x4D4D
      VERSION 0x0002 (3)
      EDITOR 0x3D3D
        MESH_VERSION 0x3D3E (3)
        MASTER_SCALE 0x0100 (1.0: one unit is one mm)
        OBJECT 0x4000 "mesh000000" (a NUL-terminated name of at most 10 characters)
          TRIMESH 0x4100
            VERTICES 0x4110: uint16 count, count × 3 float32
            FACES 0x4120: uint16 count, count × (3 uint16 indices, uint16 flags)
              SMOOTHING 0x4150: one uint32 group per face (all 1: smooth shading)
            MATRIX 0x4160: the identity (the vertices are already in the object frame)
        OBJECT … (as many as needed)

Vertex and face counts are uint16, so an object holds at most 65,535 of each. The faces
are ordered along a Morton curve of their centroids, so that neighbouring faces share an
object, and cut into runs of at most 65,535 faces using at most 65,535 distinct vertices;
each object carries its own copy of the vertices it uses. Every face is written.
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from pipeline.cache import atomic_path
from pipeline.formats._common import check_points, check_triangles

#: The format's counts are uint16.
LIMIT = 65_535
MAIN, VERSION, EDITOR, MESH_VERSION, MASTER_SCALE = 0x4D4D, 0x0002, 0x3D3D, 0x3D3E, 0x0100
OBJECT, TRIMESH, VERTICES, FACES, SMOOTHING, MATRIX = 0x4000, 0x4100, 0x4110, 0x4120, 0x4150, 0x4160
#: Edge visibility flags AB, BC, CA all set.
FACE_FLAGS = 0x0007
_HEADER = struct.Struct("<HI")


def _chunk(chunk_id: int, *payload: bytes) -> bytes:
    body = b"".join(payload)
    return _HEADER.pack(chunk_id, _HEADER.size + len(body)) + body


def _spread_bits(x: np.ndarray) -> np.ndarray:
    """10-bit integers with two zero bits inserted between their bits (for a 3-D Morton code)."""
    x = x.astype(np.uint64)
    x = (x | (x << np.uint64(16))) & np.uint64(0x030000FF)
    x = (x | (x << np.uint64(8))) & np.uint64(0x0300F00F)
    x = (x | (x << np.uint64(4))) & np.uint64(0x030C30C3)
    x = (x | (x << np.uint64(2))) & np.uint64(0x09249249)
    return x


def morton_order(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(m,) face order along a Morton curve of the face centroids (a 1024³ grid)."""
    centroid = vertices[faces].mean(axis=1)
    low = centroid.min(axis=0)
    span = float((centroid.max(axis=0) - low).max()) or 1.0
    cell = np.minimum(((centroid - low) / span * 1024.0).astype(np.int64), 1023)
    code = (
        _spread_bits(cell[:, 0])
        | (_spread_bits(cell[:, 1]) << np.uint64(1))
        | (_spread_bits(cell[:, 2]) << np.uint64(2))
    )
    return np.argsort(code, kind="stable")


def split_faces(faces: np.ndarray, limit: int = LIMIT) -> list[tuple[int, int]]:
    """Consecutive runs (start, stop) of ``faces`` with at most ``limit`` faces and at most
    ``limit`` distinct vertices each; runs are as long as those limits allow."""
    runs = []
    start, m = 0, len(faces)
    while start < m:
        stop = min(m, start + limit)
        if np.unique(faces[start:stop]).size > limit:
            # The distinct count grows with the run: find the longest run that fits.
            lo, hi = start + limit // 3, stop  # limit // 3 faces never use more than limit vertices
            while hi - lo > 1:
                mid = (lo + hi) // 2
                if np.unique(faces[start:mid]).size <= limit:
                    lo = mid
                else:
                    hi = mid
            stop = lo
        runs.append((start, stop))
        start = stop
    return runs


def write_3ds(path: Path | str, vertices, faces, limit: int = LIMIT) -> Path:
    """Write a triangle mesh as a .3ds file atomically, in as many objects as its size needs.

    vertices : (n, 3) float, mm (stored as float32).
    faces : (m, 3) int, vertex indices; m ≥ 1.
    limit : the most vertices and faces per object (the format's 65,535; smaller for tests).
    Returns the path written.
    """
    path = Path(path)
    vertices = check_points(path, vertices, "vertices")
    faces = check_triangles(path, faces, len(vertices))
    if not 1 <= limit <= LIMIT:
        raise ValueError(f"{path}: the per-object limit must lie in 1 … {LIMIT}")
    if len(faces) == 0:
        raise ValueError(f"{path}: a .3ds mesh needs at least one face")
    faces = faces[morton_order(vertices, faces)]
    runs = split_faces(faces, limit)
    if len(runs) > 10**6:
        raise ValueError(f"{path}: {len(runs)} objects exceed the 10-character object names")
    identity = np.array([1, 0, 0, 0, 1, 0, 0, 0, 1, 0, 0, 0], dtype="<f4").tobytes()
    objects = []
    for k, (a, b) in enumerate(runs):
        used, local = np.unique(faces[a:b], return_inverse=True)
        records = np.empty(b - a, dtype=[("index", "<u2", (3,)), ("flags", "<u2")])
        records["index"] = local.reshape(-1, 3)
        records["flags"] = FACE_FLAGS
        smoothing = np.ones(b - a, dtype="<u4").tobytes()
        objects.append(
            _chunk(
                OBJECT,
                f"mesh{k:06d}".encode("ascii") + b"\0",
                _chunk(
                    TRIMESH,
                    _chunk(VERTICES, struct.pack("<H", len(used)), vertices[used].astype("<f4").tobytes()),
                    _chunk(FACES, struct.pack("<H", b - a), records.tobytes(), _chunk(SMOOTHING, smoothing)),
                    _chunk(MATRIX, identity),
                ),
            )
        )
    editor = _chunk(
        EDITOR, _chunk(MESH_VERSION, struct.pack("<I", 3)), _chunk(MASTER_SCALE, struct.pack("<f", 1.0)), *objects
    )
    data = _chunk(MAIN, _chunk(VERSION, struct.pack("<I", 3)), editor)
    if len(data) >= 2**32:
        raise ValueError(f"{path}: the mesh is too big for a .3ds file (4 GiB of chunks)")
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        f.write(data)
    return path
