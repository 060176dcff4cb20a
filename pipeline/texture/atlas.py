"""The mesh's UV atlas, by xatlas.

xatlas charts a mesh by growing and merging regions, which costs far more than linearly in
the faces of one mesh (a 79 k-face Poisson mesh on the loaded 2-core development machine:
32 s whole, 10 s in 64 pieces, 3-4 s in 256 pieces of at most 600 faces).
So the mesh is cut into spatially compact pieces of at most :data:`PIECE_FACES` faces
(bisection of the face centres along the longest side of their box) and each piece is added
to xatlas as a mesh of its own: xatlas charts them independently and packs every chart into
one atlas. The cuts become chart borders, which the texture bakes like any other
(every texel takes its own surface point's colour, ``pipeline.texture.bake``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.errors import StageError

#: Faces per piece handed to xatlas: small enough that charting stays near-linear, large
#: enough that charts are not mostly border (from 300 to 3000 the utilisation stays 0.71-0.80).
PIECE_FACES = 600
#: Texels between charts (and to the border): room for the bilinear lookup and the fill.
PADDING = 4
#: Share of the atlas the charts fill, as xatlas packs this project's meshes (0.64-0.85
#: measured): only used to predict the atlas size before packing.
EXPECTED_UTILISATION = 0.65


@dataclass
class Atlas:
    """A mesh laid out in one texture.

    source : (k,) int64, the mesh vertex each atlas vertex copies (a vertex on a chart border
        appears once per chart).
    faces : (m, 3) int64, the mesh's faces in their order, indexing the atlas vertices.
    uv : (k, 2) float64 in [0, 1]: texel position / (width, height), v growing downwards (the
        image's rows; glTF's convention, OBJ's ``vt`` is ``(u, 1 - v)``).
    width, height : texture size, texels. texel_mm : texel size on the surface, mm.
    charts : how many charts; utilisation : the share of the texture the charts cover.
    """

    source: np.ndarray
    faces: np.ndarray
    uv: np.ndarray
    width: int
    height: int
    texel_mm: float
    charts: int
    utilisation: float


def pieces(vertices: np.ndarray, faces: np.ndarray, most: int = PIECE_FACES) -> list[np.ndarray]:
    """Face indices of spatially compact pieces of at most ``most`` faces (a k-d bisection of
    the face centres, each cut at the median along its box's longest side)."""
    centres = vertices[faces].mean(axis=1)
    out: list[np.ndarray] = []
    stack = [np.arange(len(faces))]
    while stack:
        idx = stack.pop()
        if len(idx) <= most:
            out.append(idx)
            continue
        p = centres[idx]
        axis = int(np.argmax(p.max(axis=0) - p.min(axis=0)))
        order = np.argsort(p[:, axis], kind="stable")
        half = len(idx) // 2
        stack += [idx[order[half:]], idx[order[:half]]]
    return out


def surface_area(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Total area of the triangles, mm²."""
    tri = vertices[faces]
    return float(0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum())


def _generate(vertices: np.ndarray, faces: np.ndarray, parts: list[np.ndarray], texels_per_mm: float):
    import xatlas

    atlas = xatlas.Atlas()
    locals_ = []
    for idx in parts:
        used, local = np.unique(faces[idx], return_inverse=True)
        locals_.append(used)
        atlas.add_mesh(vertices[used].astype(np.float32), local.reshape(-1, 3).astype(np.uint32))
    chart = xatlas.ChartOptions()
    pack = xatlas.PackOptions()
    pack.texels_per_unit = float(texels_per_mm)
    pack.padding = PADDING
    pack.bilinear = True
    atlas.generate(chart, pack)
    return atlas, locals_


def build_atlas(vertices: np.ndarray, faces: np.ndarray, texel_mm: float, max_side: int) -> Atlas:
    """The UV atlas of a triangle mesh with texels of ``texel_mm`` (coarser only where the
    texture would otherwise exceed ``max_side`` texels on a side).

    vertices : (n, 3) float64, mm; faces : (m, 3) int. Returns :class:`Atlas` (its
    ``texel_mm`` is the size reached).
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    area = surface_area(vertices, faces)
    texels_per_mm = 1.0 / texel_mm
    predicted = np.sqrt(area / EXPECTED_UTILISATION) * texels_per_mm
    if predicted > max_side:
        texels_per_mm *= max_side / predicted
    parts = pieces(vertices, faces)
    for _ in range(4):
        atlas, locals_ = _generate(vertices, faces, parts, texels_per_mm)
        side = max(atlas.width, atlas.height)
        if atlas.atlas_count == 1 and side <= max_side:
            break
        texels_per_mm *= 0.97 * max_side / side  # packed less tightly than predicted: shrink and pack again
    else:
        raise StageError(f"xatlas could not pack the mesh into one {max_side}-texel texture")
    source, new_faces, uv = [], np.empty_like(faces), []
    offset = 0
    for k, (idx, used) in enumerate(zip(parts, locals_)):
        vmapping, indices, uvs = atlas[k]
        if indices.shape != (len(idx), 3):
            raise StageError(f"xatlas returned {len(indices)} faces for a piece of {len(idx)}")
        source.append(used[vmapping])
        new_faces[idx] = indices.astype(np.int64) + offset
        uv.append(uvs.astype(np.float64))
        offset += len(vmapping)
    return Atlas(
        source=np.concatenate(source).astype(np.int64),
        faces=new_faces,
        uv=np.concatenate(uv),
        width=int(atlas.width),
        height=int(atlas.height),
        texel_mm=1.0 / texels_per_mm,
        charts=int(atlas.chart_count),
        utilisation=float(atlas.utilization),
    )
