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


def write_glb(
    path: Path | str,
    vertices,
    faces,
    normals=None,
    name: str = "p3d",
    colours=None,
    uv=None,
    texture_png: bytes | None = None,
) -> Path:
    """Write a triangle mesh as binary glTF 2.0 atomically.

    vertices : (n, 3) float, mm (written in metres). faces : (m, 3) int. normals : (n, 3) or
    None (area-weighted vertex normals are computed). colours : (n, 3) float linear RGB in
    [0, 1] or None: ``COLOR_0`` (glTF's vertex colours are linear), float32 vec3.
    uv : (n, 2) in [0, 1], v downwards (glTF's convention), with texture_png (PNG bytes,
    sRGB): ``TEXCOORD_0`` and a material whose base colour is that texture (metallic 0,
    roughness 1: a matte surface), the image embedded in the binary chunk.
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
    if (uv is None) != (texture_png is None):
        raise ValueError(f"{path}: texture coordinates and a texture image go together")
    if normals is None:
        normals = vertex_normals(vertices, faces)
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    # glTF asks for unit normals; a vertex no face uses gets +z.
    normals = np.where(length > 0, normals / np.where(length > 0, length, 1), [0.0, 0.0, 1.0])
    metres = vertices * 1e-3
    centre = np.round((metres.min(axis=0) + metres.max(axis=0)) / 2, 9)
    local = (metres - centre).astype("<f4")
    binary = b""
    views: list[dict[str, Any]] = []

    def add(data: bytes, target: int | None) -> int:
        """Append ``data`` to the binary chunk (4-byte aligned) as a buffer view; its index."""
        nonlocal binary
        binary = _pad(binary, b"\0")
        view: dict[str, Any] = {"buffer": 0, "byteOffset": len(binary), "byteLength": len(data)}
        if target is not None:
            view["target"] = target
        views.append(view)
        binary += data
        return len(views) - 1

    accessors: list[dict[str, Any]] = [
        {
            "bufferView": add(local.tobytes(), _ARRAY_BUFFER),
            "componentType": _FLOAT,
            "count": len(vertices),
            "type": "VEC3",
            "min": [float(v) for v in local.min(axis=0)],
            "max": [float(v) for v in local.max(axis=0)],
        },
        {
            "bufferView": add(normals.astype("<f4").tobytes(), _ARRAY_BUFFER),
            "componentType": _FLOAT,
            "count": len(vertices),
            "type": "VEC3",
        },
        {
            "bufferView": add(faces.astype("<u4").tobytes(), _ELEMENT_ARRAY_BUFFER),
            "componentType": _UINT,
            "count": int(faces.size),
            "type": "SCALAR",
        },
    ]
    primitive: dict[str, Any] = {"attributes": {"POSITION": 0, "NORMAL": 1}, "indices": 2, "mode": 4}
    doc: dict[str, Any] = {
        "asset": {"version": "2.0", "generator": "p3d"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0, "name": name, "translation": [float(c) for c in centre]}],
        "meshes": [{"name": name, "primitives": [primitive]}],
    }
    if colours is not None:
        colours = np.asarray(colours, dtype=np.float64)
        if colours.shape != (len(vertices), 3) or not np.all(np.isfinite(colours)):
            raise ValueError(f"{path}: colours must be finite with shape ({len(vertices)}, 3)")
        col = np.clip(colours, 0.0, 1.0).astype("<f4").tobytes()
        primitive["attributes"]["COLOR_0"] = len(accessors)
        accessors.append(
            {"bufferView": add(col, _ARRAY_BUFFER), "componentType": _FLOAT, "count": len(vertices), "type": "VEC3"}
        )
    if uv is not None:
        uv = np.asarray(uv, dtype=np.float64)
        if uv.shape != (len(vertices), 2) or not np.all(np.isfinite(uv)):
            raise ValueError(f"{path}: texture coordinates must be finite with shape ({len(vertices)}, 2)")
        primitive["attributes"]["TEXCOORD_0"] = len(accessors)
        accessors.append(
            {
                "bufferView": add(uv.astype("<f4").tobytes(), _ARRAY_BUFFER),
                "componentType": _FLOAT,
                "count": len(vertices),
                "type": "VEC2",
            }
        )
        primitive["material"] = 0
        doc["images"] = [{"bufferView": add(bytes(texture_png or b""), None), "mimeType": "image/png"}]
        # Bilinear with mipmaps, clamped: the charts are padded for exactly this lookup.
        doc["samplers"] = [{"magFilter": 9729, "minFilter": 9987, "wrapS": 33071, "wrapT": 33071}]
        doc["textures"] = [{"sampler": 0, "source": 0}]
        doc["materials"] = [
            {
                "name": "albedo",
                "pbrMetallicRoughness": {
                    "baseColorTexture": {"index": 0},
                    "metallicFactor": 0.0,
                    "roughnessFactor": 1.0,
                },
            }
        ]
    doc["buffers"] = [{"byteLength": len(binary)}]
    doc["bufferViews"] = views
    doc["accessors"] = accessors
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
