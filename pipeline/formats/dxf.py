"""DXF (AutoCAD R12, ASCII): the cloud as POINT entities, the mesh as 3DFACE entities.

R12 (``$ACADVER AC1009``) is the DXF every CAD program still reads; it needs no entity
handles. A file holds a HEADER (version, extents), TABLES (the linetype and the layers:
``CLOUD`` for points, ``MESH`` for faces) and the ENTITIES. A triangle is a 3DFACE whose
fourth corner repeats the third, as the format defines a triangle. 3DFACE rather than a
polyface mesh because a polyface's vertex indices are 16-bit (32,767 vertices at most);
3DFACEs have no limit. Group codes are right-aligned in three columns, as AutoCAD writes
them; coordinates in mm with :data:`~pipeline.formats._common.DECIMALS` decimals.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pipeline.cache import atomic_path
from pipeline.formats import text
from pipeline.formats._common import DECIMALS, check_points, check_triangles

CHUNK = 100_000
CLOUD_LAYER = "CLOUD"
MESH_LAYER = "MESH"


def _tags(*pairs) -> str:
    return "".join(f"{code:>3}\n{value}\n" for code, value in pairs)


def _layer(name: str) -> str:
    return _tags((0, "LAYER"), (2, name), (70, 0), (62, 7), (6, "CONTINUOUS"))


def write_dxf(path: Path | str, points=None, vertices=None, faces=None) -> Path:
    """Write an R12 DXF file atomically.

    points : (n, 3) float, mm, or None: POINT entities on layer CLOUD.
    The header's extents are those of the points and the vertices.
    vertices : (v, 3) float, mm, and faces : (m, 3) int, or both None: 3DFACE entities on
        layer MESH.
    Returns the path written.
    """
    path = Path(path)
    if (vertices is None) != (faces is None):
        raise ValueError(f"{path}: a mesh needs both vertices and faces")
    if points is None and vertices is None:
        raise ValueError(f"{path}: nothing to write (no points, no mesh)")
    parts = []
    if points is not None:
        points = check_points(path, points)
        parts.append(points)
    if vertices is not None:
        vertices = check_points(path, vertices, "vertices")
        faces = check_triangles(path, faces, len(vertices))
        parts.append(vertices)
    everything = np.concatenate(parts)
    low, high = (everything.min(axis=0), everything.max(axis=0)) if len(everything) else (np.zeros(3),) * 2
    layers = (
        [_layer("0")]
        + ([_layer(CLOUD_LAYER)] if points is not None else [])
        + ([_layer(MESH_LAYER)] if vertices is not None else [])
    )
    head = (
        _tags(
            (0, "SECTION"),
            (2, "HEADER"),
            (9, "$ACADVER"),
            (1, "AC1009"),
            (9, "$EXTMIN"),
            (10, repr(float(low[0]))),
            (20, repr(float(low[1]))),
            (30, repr(float(low[2]))),
            (9, "$EXTMAX"),
            (10, repr(float(high[0]))),
            (20, repr(float(high[1]))),
            (30, repr(float(high[2]))),
            (0, "ENDSEC"),
            (0, "SECTION"),
            (2, "TABLES"),
            (0, "TABLE"),
            (2, "LTYPE"),
            (70, 1),
            (0, "LTYPE"),
            (2, "CONTINUOUS"),
            (70, 0),
            (3, "Solid line"),
            (72, 65),
            (73, 0),
            (40, "0.0"),
            (0, "ENDTAB"),
            (0, "TABLE"),
            (2, "LAYER"),
            (70, len(layers)),
        )
        + "".join(layers)
        + _tags((0, "ENDTAB"), (0, "ENDSEC"), (0, "SECTION"), (2, "ENTITIES"))
    )
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        f.write(head.encode("ascii"))
        if points is not None:
            start = f"  0\nPOINT\n  8\n{CLOUD_LAYER}\n".encode("ascii")
            for a, b in text.chunks(len(points), CHUNK):
                xyz = text.fixed(points[a:b], DECIMALS)
                f.write(
                    text.squeeze(
                        text.join(
                            b - a, [start, b" 10\n", xyz[:, 0], b"\n 20\n", xyz[:, 1], b"\n 30\n", xyz[:, 2], b"\n"]
                        )
                    )
                )
        if vertices is not None:
            start = f"  0\n3DFACE\n  8\n{MESH_LAYER}\n".encode("ascii")
            for a, b in text.chunks(len(faces), CHUNK):
                corner = text.fixed(vertices[faces[a:b]], DECIMALS)  # (m, 3, 3, w)
                parts = [start]
                for k in range(4):  # the fourth corner repeats the third: a triangle
                    c = corner[:, min(k, 2)]
                    parts += [
                        f" 1{k}\n".encode(),
                        c[:, 0],
                        f"\n 2{k}\n".encode(),
                        c[:, 1],
                        f"\n 3{k}\n".encode(),
                        c[:, 2],
                        b"\n",
                    ]
                f.write(text.squeeze(text.join(b - a, parts)))
        f.write(_tags((0, "ENDSEC"), (0, "EOF")).encode("ascii"))
    return path
