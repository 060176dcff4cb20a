"""glTF 2.0 binary (``.glb``): a triangle mesh with per-vertex normals, for viewers and the web.

One scene, one node, one mesh primitive (TRIANGLES): ``POSITION`` and ``NORMAL`` as float32
vec3, indices as uint32. glTF's unit is the **metre**, so coordinates are written in metres.
float32 holds about 7 significant digits, so the vertices are stored relative to the centre
of their bounding box and the node's ``translation`` (a JSON number, double precision, the
centre rounded to 1 nm) puts them back: the rounding is then at most half a float32 step of
the mesh's half-extent (3.7 nm for a 200 mm mesh), instead of one of its distance from the
origin.
"""

from __future__ import annotations

import json
import struct
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.cache import atomic_path
from pipeline.formats._common import check_normals, check_points, check_triangles, vertex_normals

_GLB_MAGIC, _JSON, _BIN = 0x46546C67, 0x4E4F534A, 0x004E4942
_FLOAT, _UINT = 5126, 5125
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963


def _pad(data: bytes, fill: bytes) -> bytes:
    return data + fill * (-len(data) % 4)


def write_glb(path: Path | str, vertices, faces, normals=None, name: str = "p3d", colours=None) -> Path:
    """Write a triangle mesh as binary glTF 2.0 atomically.

    vertices : (n, 3) float, mm (written in metres). faces : (m, 3) int. normals : (n, 3) or
    None (area-weighted vertex normals are computed). colours : (n, 3) float linear RGB in
    [0, 1] or None: ``COLOR_0`` (glTF's vertex colours are linear), float32 vec3.
    Returns the path written.
    """
    path = Path(path)
    vertices = check_points(path, vertices, "vertices")
    faces = check_triangles(path, faces, len(vertices))
    normals = check_normals(path, normals, len(vertices))
    if len(faces) == 0:
        raise ValueError(f"{path}: a glTF mesh needs at least one triangle")
    if len(vertices) >= 2**32 - 1:
        raise ValueError(f"{path}: glTF's uint32 indices hold at most {2**32 - 2} vertices")
    if normals is None:
        normals = vertex_normals(vertices, faces)
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    # glTF asks for unit normals; a vertex no face uses gets +z.
    normals = np.where(length > 0, normals / np.where(length > 0, length, 1), [0.0, 0.0, 1.0])
    metres = vertices * 1e-3
    centre = np.round((metres.min(axis=0) + metres.max(axis=0)) / 2, 9)
    local = (metres - centre).astype("<f4")
    pos, nor = local.tobytes(), normals.astype("<f4").tobytes()
    idx = faces.astype("<u4").tobytes()
    binary = _pad(pos, b"\0") + _pad(nor, b"\0") + idx
    offsets = [0, len(_pad(pos, b"\0")), len(_pad(pos, b"\0")) + len(_pad(nor, b"\0"))]
    col = b""
    if colours is not None:
        colours = np.asarray(colours, dtype=np.float64)
        if colours.shape != (len(vertices), 3) or not np.all(np.isfinite(colours)):
            raise ValueError(f"{path}: colours must be finite with shape ({len(vertices)}, 3)")
        col = np.clip(colours, 0.0, 1.0).astype("<f4").tobytes()
        binary = _pad(binary, b"\0")
        offsets.append(len(binary))
        binary += col
    doc: dict[str, Any] = {
        "asset": {"version": "2.0", "generator": "p3d"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0, "name": name, "translation": [float(c) for c in centre]}],
        "meshes": [
            {"name": name, "primitives": [{"attributes": {"POSITION": 0, "NORMAL": 1}, "indices": 2, "mode": 4}]}
        ],
        "buffers": [{"byteLength": len(binary)}],
        "bufferViews": [
            {"buffer": 0, "byteOffset": offsets[0], "byteLength": len(pos), "target": _ARRAY_BUFFER},
            {"buffer": 0, "byteOffset": offsets[1], "byteLength": len(nor), "target": _ARRAY_BUFFER},
            {"buffer": 0, "byteOffset": offsets[2], "byteLength": len(idx), "target": _ELEMENT_ARRAY_BUFFER},
        ],
        "accessors": [
            {
                "bufferView": 0,
                "componentType": _FLOAT,
                "count": len(vertices),
                "type": "VEC3",
                "min": [float(v) for v in local.min(axis=0)],
                "max": [float(v) for v in local.max(axis=0)],
            },
            {"bufferView": 1, "componentType": _FLOAT, "count": len(vertices), "type": "VEC3"},
            {"bufferView": 2, "componentType": _UINT, "count": int(faces.size), "type": "SCALAR"},
        ],
    }
    if colours is not None:
        doc["meshes"][0]["primitives"][0]["attributes"]["COLOR_0"] = 3
        doc["bufferViews"].append(
            {
                "buffer": 0,
                "byteOffset": offsets[3],
                "byteLength": len(col),
                "target": _ARRAY_BUFFER,
            }
        )
        doc["accessors"].append(
            {
                "bufferView": 3,
                "componentType": _FLOAT,
                "count": len(vertices),
                "type": "VEC3",
            }
        )
        doc["buffers"][0]["byteLength"] = len(binary)
    js = _pad(json.dumps(doc, separators=(",", ":")).encode("utf-8"), b" ")
    binary = _pad(binary, b"\0")
    total = 12 + 8 + len(js) + 8 + len(binary)
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        f.write(struct.pack("<III", _GLB_MAGIC, 2, total))
        f.write(struct.pack("<II", len(js), _JSON))
        f.write(js)
        f.write(struct.pack("<II", len(binary), _BIN))
        f.write(binary)
    return path
