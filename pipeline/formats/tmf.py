"""3MF (3D Manufacturing Format, core specification 1.3): a triangle mesh for printing and CAD.

A ZIP package (OPC): ``[Content_Types].xml``, ``_rels/.rels`` pointing at
``3D/3dmodel.model``, and that model: ``<model unit="millimeter">`` with one object's
``<vertices>`` and ``<triangles>`` and a build item. Coordinates in mm with
:data:`~pipeline.formats._common.DECIMALS` decimals. 3MF asks for a closed, outward-wound mesh
for printing; a trimmed (open) mesh is still a valid file, which readers accept as a surface.
"""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np

from pipeline.cache import atomic_path
from pipeline.formats import text
from pipeline.formats._common import DECIMALS, check_points, check_triangles

CHUNK = 200_000
_CONTENT_TYPES = (
    '<?xml version="1.0" encoding="UTF-8"?>\n'
    '<Types xmlns="http://schemas.openxmlformats.org/package/2006/content-types">'
    '<Default Extension="rels" ContentType="application/vnd.openxmlformats-package.relationships+xml"/>'
    '<Default Extension="model" ContentType="application/vnd.ms-package.3dmanufacturing-3dmodel+xml"/>'
    "</Types>\n"
)
_RELS = (
    '<?xml version="1.0" encoding="UTF-8"?>\n'
    '<Relationships xmlns="http://schemas.openxmlformats.org/package/2006/relationships">'
    '<Relationship Target="/3D/3dmodel.model" Id="rel0" '
    'Type="http://schemas.microsoft.com/3dmanufacturing/2013/01/3dmodel"/></Relationships>\n'
)


def write_3mf(path: Path | str, vertices, faces, name: str = "p3d") -> Path:
    """Write a triangle mesh as 3MF atomically. vertices : (n, 3) float, mm; faces : (m, 3) int."""
    path = Path(path)
    vertices = check_points(path, vertices, "vertices")
    faces = check_triangles(path, faces, len(vertices))
    if len(faces) == 0:
        raise ValueError(f"{path}: a 3MF object needs at least one triangle")
    safe = "".join(c for c in name if c.isalnum() or c in "-_ .") or "p3d"
    with atomic_path(path) as tmp, zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=1) as z:
        z.writestr("[Content_Types].xml", _CONTENT_TYPES)
        z.writestr("_rels/.rels", _RELS)
        with z.open("3D/3dmodel.model", "w", force_zip64=True) as f:
            f.write(
                (
                    '<?xml version="1.0" encoding="UTF-8"?>\n<model unit="millimeter" xml:lang="en-US" '
                    'xmlns="http://schemas.microsoft.com/3dmanufacturing/core/2015/02">\n'
                    f'<metadata name="Application">p3d</metadata>\n<resources>\n'
                    f'<object id="1" type="model" name="{safe}">\n<mesh>\n<vertices>\n'
                ).encode()
            )
            for a, b in text.chunks(len(vertices), CHUNK):
                block = text.fixed(vertices[a:b], DECIMALS)
                parts: list[bytes | np.ndarray] = [
                    b'<vertex x="',
                    block[:, 0],
                    b'" y="',
                    block[:, 1],
                    b'" z="',
                    block[:, 2],
                    b'"/>\n',
                ]
                f.write(text.squeeze(text.join(b - a, parts)))
            f.write(b"</vertices>\n<triangles>\n")
            for a, b in text.chunks(len(faces), CHUNK):
                index = text.integers(faces[a:b])
                parts = [b'<triangle v1="', index[:, 0], b'" v2="', index[:, 1], b'" v3="', index[:, 2], b'"/>\n']
                f.write(text.squeeze(text.join(b - a, parts)))
            f.write(
                b'</triangles>\n</mesh>\n</object>\n</resources>\n<build>\n<item objectid="1"/>\n</build>\n</model>\n'
            )
    return path
