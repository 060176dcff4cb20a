"""Wavefront OBJ with a texture: the mesh (``v``, ``vt``, ``vn``, ``f a/a/a``), its material
library (MTL) and the texture image (PNG).

The OBJ names its MTL (``mtllib``) and the MTL its PNG (``map_Kd``) by file name, relative to
the folder they share, as every reader resolves them. ``vt`` is ``(u, 1 - v)`` of an atlas
whose v grows downwards (OBJ's texture origin is the image's lower left). The PNG is 8-bit
sRGB, the colour space of ``map_Kd``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterable

import numpy as np

from pipeline.cache import atomic_path
from pipeline.formats import text
from pipeline.formats._common import DECIMALS, check_normals, check_points, check_triangles

CHUNK = 200_000
MATERIAL = "albedo"


def check_uv(path: Path, uv, n: int) -> np.ndarray:
    """(n, 2) float64 texture coordinates in [0, 1]; ValueError naming the file otherwise."""
    uv = np.asarray(uv, dtype=np.float64)
    if uv.shape != (n, 2) or not np.all(np.isfinite(uv)):
        raise ValueError(f"{path}: texture coordinates must be finite with shape ({n}, 2), got {uv.shape}")
    if uv.size and (uv.min() < 0 or uv.max() > 1):
        raise ValueError(f"{path}: texture coordinates must lie in [0, 1]")
    return uv


def encode_png(image: np.ndarray, path: Path) -> bytes:
    """(H, W, 3) uint8 RGB → PNG bytes."""
    import cv2

    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8 or image.size == 0:
        raise ValueError(f"{path}: a texture must be an (H, W, 3) uint8 RGB image, got {image.shape} {image.dtype}")
    ok, data = cv2.imencode(".png", np.ascontiguousarray(image[:, :, ::-1]))  # OpenCV writes BGR
    if not ok:
        raise ValueError(f"{path}: the texture could not be encoded as PNG")
    return data.tobytes()


def write_png(path: Path | str, image: np.ndarray) -> Path:
    """Write an (H, W, 3) uint8 RGB image as PNG atomically."""
    path = Path(path)
    data = encode_png(image, path)
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return path


def write_mtl(path: Path | str, texture_name: str) -> Path:
    """Write the material library: one diffuse material whose colour is the texture ``texture_name``."""
    path = Path(path)
    body = (
        "# p3d material: the measured albedo as a diffuse texture\n"
        f"newmtl {MATERIAL}\nKa 0 0 0\nKd 1 1 1\nKs 0 0 0\nNs 1\nillum 1\nd 1\n"
        f"map_Kd {texture_name}\n"
    )
    with atomic_path(path) as tmp:
        tmp.write_text(body, encoding="ascii")
    return path


def write_textured_obj(
    path: Path | str, vertices, faces, uv, normals, mtl_name: str, comments: Iterable[str] = ()
) -> Path:
    """Write a textured triangle mesh as OBJ atomically (the MTL and PNG are written apart).

    vertices : (n, 3) float, mm; faces : (m, 3) int (0-based here); uv : (n, 2) in [0, 1],
    v downwards; normals : (n, 3); mtl_name : the MTL's file name beside the OBJ.
    Every vertex has its own ``vt`` and ``vn`` (one index for all three).
    """
    path = Path(path)
    vertices = check_points(path, vertices, "vertices")
    faces = check_triangles(path, faces, len(vertices))
    normals = check_normals(path, normals, len(vertices))
    uv = check_uv(path, uv, len(vertices))
    if normals is None or len(faces) == 0:
        raise ValueError(f"{path}: a textured mesh needs normals and at least one triangle")
    head = "".join(f"# {line}\n" for line in comments)
    head += f"# {len(vertices)} vertices, {len(faces)} triangles, mm\nmtllib {mtl_name}\n"
    vt = np.column_stack([uv[:, 0], 1.0 - uv[:, 1]])
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        f.write(head.encode("ascii", errors="replace"))
        for key, values in ((b"v ", vertices), (b"vt ", vt), (b"vn ", normals)):
            for a, b in text.chunks(len(values), CHUNK):
                block = text.fixed(values[a:b], DECIMALS)
                f.write(text.squeeze(text.join(b - a, [key] + text.fields(block, b" ") + [b"\n"])))
        f.write(f"usemtl {MATERIAL}\n".encode("ascii"))
        for a, b in text.chunks(len(faces), CHUNK):
            index = text.integers(faces[a:b] + 1)
            parts: list = [b"f "]
            for k in range(3):
                parts += [index[:, k], b"/", index[:, k], b"/", index[:, k], b" " if k < 2 else b"\n"]
            f.write(text.squeeze(text.join(b - a, parts)))
    return path
