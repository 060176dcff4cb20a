"""STL: a triangle soup, binary (the default) or ASCII.

Binary: an 80-byte header, a uint32 triangle count, then per triangle 12 float32 (the
facet normal, three corners) and a uint16 attribute (0), little-endian. float32 keeps
about 0.03 µm at 300 mm from the origin. ASCII: ``solid``/``facet normal``/``outer
loop``/``vertex`` lines with :data:`~pipeline.formats._common.DECIMALS` decimals. Facet
normals follow the corners by the right-hand rule, as the format asks.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pipeline.cache import atomic_path
from pipeline.formats import text
from pipeline.formats._common import DECIMALS, check_points, check_triangles, facet_normals

CHUNK = 200_000
#: Binary STL counts triangles in a uint32.
MAX_TRIANGLES = 2**32 - 1
_RECORD = np.dtype([("normal", "<f4", (3,)), ("corners", "<f4", (3, 3)), ("attribute", "<u2")])


def write_stl(path: Path | str, vertices, faces, ascii: bool = False, name: str = "p3d") -> Path:
    """Write a triangle mesh as STL atomically.

    vertices : (n, 3) float, mm.
    faces : (m, 3) int, vertex indices.
    ascii : ASCII STL instead of binary.
    name : the solid's name (ASCII) or the start of the header (binary); ASCII letters only.
    Returns the path written.
    """
    path = Path(path)
    vertices = check_points(path, vertices, "vertices")
    faces = check_triangles(path, faces, len(vertices))
    if len(faces) > MAX_TRIANGLES:
        raise ValueError(f"{path}: binary STL holds at most {MAX_TRIANGLES} triangles")
    name = "".join(c if c.isascii() and c.isprintable() and not c.isspace() else "_" for c in name) or "p3d"
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        if ascii:
            _write_ascii(f, vertices, faces, name)
        else:
            # A header starting "solid" makes some readers take the file for ASCII.
            header = f"p3d binary STL {name} mm".encode("ascii")[:80].ljust(80, b" ")
            f.write(header)
            f.write(np.uint32(len(faces)).astype("<u4").tobytes())
            for a, b in text.chunks(len(faces), CHUNK):
                rec = np.zeros(b - a, dtype=_RECORD)
                rec["normal"] = facet_normals(vertices, faces[a:b])
                rec["corners"] = vertices[faces[a:b]]
                rec.tofile(f)
    return path


def _write_ascii(f, vertices: np.ndarray, faces: np.ndarray, name: str) -> None:
    f.write(f"solid {name}\n".encode("ascii"))
    for a, b in text.chunks(len(faces), CHUNK):
        normal = text.fixed(facet_normals(vertices, faces[a:b]), DECIMALS)
        corner = text.fixed(vertices[faces[a:b]], DECIMALS)  # (m, 3, 3, w)
        parts: list = [b"  facet normal "] + text.fields(normal, b" ") + [b"\n    outer loop\n"]
        for k in range(3):
            parts += [b"      vertex "] + text.fields(corner[:, k], b" ") + [b"\n"]
        parts.append(b"    endloop\n  endfacet\n")
        f.write(text.squeeze(text.join(b - a, parts)))
    f.write(f"endsolid {name}\n".encode("ascii"))
