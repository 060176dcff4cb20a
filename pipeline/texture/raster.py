"""Which surface point each texel of the atlas shows."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.texture.atlas import Atlas
from pipeline.texture.kernels import rasterise


@dataclass
class Texels:
    """The texels the charts cover (and their one-texel rim), flattened.

    index : (t,) int64, row-major texel index (``y * width + x``); face : (t,) int64, the
    mesh face; bary : (t, 3) float64 barycentric weights of its corners (extrapolated on the
    rim, so they may leave [0, 1] a little); inside : (t,) bool, the centre lies in the face.
    """

    index: np.ndarray
    face: np.ndarray
    bary: np.ndarray
    inside: np.ndarray


def texels(atlas: Atlas) -> Texels:
    """Rasterise ``atlas`` (:func:`pipeline.texture.kernels.rasterise`)."""
    h, w = atlas.height, atlas.width
    face_of = np.full((h, w), -1, np.int32)
    b1 = np.zeros((h, w), np.float32)
    b2 = np.zeros((h, w), np.float32)
    dist = np.full((h, w), np.inf, np.float32)
    uv_px = np.ascontiguousarray(atlas.uv * np.array([w, h], dtype=np.float64))
    rasterise(uv_px, np.ascontiguousarray(atlas.faces), face_of, b1, b2, dist)
    index = np.flatnonzero(face_of.ravel() >= 0)
    u, v = b1.ravel()[index].astype(np.float64), b2.ravel()[index].astype(np.float64)
    return Texels(
        index=index,
        face=face_of.ravel()[index].astype(np.int64),
        bary=np.column_stack([1.0 - u - v, u, v]),
        inside=dist.ravel()[index] == 0,
    )


def interpolate(values: np.ndarray, faces: np.ndarray, t: Texels) -> np.ndarray:
    """Per-corner ``values`` (k, c) of the atlas vertices, ``faces`` (m, 3) into them,
    interpolated at every texel → (t, c) float64."""
    corners = faces[t.face]  # (t, 3)
    return np.einsum("tk,tkc->tc", t.bary, np.asarray(values, dtype=np.float64)[corners])
