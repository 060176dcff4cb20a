"""The albedo at every texel's surface point, from every view that sees it.

For each registered view, a texel's point (object frame) counts when it faces the camera and
nothing of the mesh lies between them (an Embree occlusion ray towards the camera centre).
Its albedo and weight are those a cloud point there would get
(:func:`pipeline.colour.albedo.point_albedo`: the same light correction, the same rejection
of clipped, shadowed and grazing samples), the grey white value sampled bilinearly where the
point projects (its four pixels' largest when one is clipped, so clipping is caught). The
views are blended like fusion blends the points' colour: each view's albedo weighted by its
colour weight times its incidence to the camera (``cos e``), so a seam between the views'
coverage is a gradual hand-over, not a cut.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pipeline.colour.albedo import _bilinear, point_albedo
from pipeline.colour.images import read_colour
from pipeline.colour.photometry import session_photometry
from pipeline.geometry import project

#: Occlusion rays are cut into blocks of this many (bounds the temporaries).
BLOCK = 1 << 20


@dataclass
class Baked:
    """albedo : (t, 3) float32 linear (0 where unseen); weight : (t,) float32 (0: no view saw
    it); views_seen : (t,) uint8, how many views gave a colour; per_view : {view: texels coloured}."""

    albedo: np.ndarray
    weight: np.ndarray
    views_seen: np.ndarray
    per_view: dict[int, int] = field(default_factory=dict)


class Occluder:
    """The mesh in Embree, for "does anything lie between this point and that camera"."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray):
        from embreex import rtcore_scene
        from embreex.mesh_construction import TriangleMesh

        self._scene = rtcore_scene.EmbreeScene()
        TriangleMesh(self._scene, np.asarray(vertices, np.float32), np.asarray(faces, np.int32))

    def visible(self, points: np.ndarray, centre: np.ndarray, start_mm: float) -> np.ndarray:
        """(n,) bool: the segment from each of ``points`` (n, 3), starting ``start_mm`` along it
        (off its own surface), to ``centre`` (3,) hits no triangle."""
        out = np.empty(len(points), bool)
        for a in range(0, len(points), BLOCK):
            p = points[a : a + BLOCK]
            d = centre - p
            length = np.linalg.norm(d, axis=1)
            d /= length[:, None]
            origin = (p + d * start_mm).astype(np.float32)
            far = np.maximum(length - start_mm, 0.0).astype(np.float32)
            hit = self._scene.run(origin, d.astype(np.float32), dists=far, query="OCCLUDED")
            out[a : a + BLOCK] = np.asarray(hit) == -1
        return out


def bake(
    session,
    poses: dict[int, np.ndarray],
    points: np.ndarray,
    normals: np.ndarray,
    occluder: Occluder,
    start_mm: float,
) -> Baked:
    """Albedo of surface points ``points`` (t, 3) with unit ``normals`` (t, 3), object frame,
    from the session's colour views; poses : view → (4, 4) camera → object (registered views
    only); start_mm : how far from its own surface an occlusion ray starts."""
    from pipeline.decode.images import read_image

    cam = session.manifest.camera
    calib = session.calibration
    K, dist = calib.camera.K_array, calib.camera.dist_array
    total = np.zeros((len(points), 3), np.float64)
    weight = np.zeros(len(points), np.float64)
    seen = np.zeros(len(points), np.uint8)
    per_view = {}
    for view, M in sorted(poses.items()):
        R, t = M[:3, :3], M[:3, 3]
        to_camera = t - points
        cos_e = np.einsum("nd,nd->n", normals, to_camera) / np.linalg.norm(to_camera, axis=1)
        idx = np.flatnonzero(cos_e > 0)
        idx = idx[occluder.visible(points[idx], t, start_mm)]
        p = (points[idx] - t) @ R  # camera frame: Rᵀ (X − t)
        n = normals[idx] @ R
        rgb, full = read_colour(session.colour_image_path(view), cam.width, cam.height)
        white_img = read_image(session.image_path(view, 0), cam.width, cam.height)
        black = read_image(session.image_path(view, 1), cam.width, cam.height)
        grey_full = float(np.iinfo(black.dtype).max)
        white = _white_at(white_img, project(p, K, dist), grey_full)
        photometry = session_photometry(calib, session.calibration_path, full)
        pc = point_albedo(p, n, calib, photometry, rgb, full, white, black, grey_full)
        w = pc.weight.astype(np.float64) * np.clip(cos_e[idx], 0.0, 1.0)
        total[idx] += pc.albedo * w[:, None]
        weight[idx] += w
        seen[idx] += w > 0
        per_view[int(view)] = int(np.count_nonzero(w > 0))
    with np.errstate(invalid="ignore", divide="ignore"):
        albedo = np.where(weight[:, None] > 0, total / weight[:, None], 0.0)
    return Baked(albedo.astype(np.float32), weight.astype(np.float32), seen, per_view)


def _white_at(image: np.ndarray, uv: np.ndarray, full: float) -> np.ndarray:
    """(n,) grey white value at pixels ``uv`` (n, 2): bilinear, or full scale where any of the
    four pixels is clipped (the albedo then rejects it); 0 outside the image (rejected too)."""
    h, w = image.shape
    with np.errstate(invalid="ignore"):
        inside = (uv[:, 0] >= 0) & (uv[:, 0] < w - 1) & (uv[:, 1] >= 0) & (uv[:, 1] < h - 1)
    u = np.where(inside, uv[:, 0], 0.0)
    v = np.where(inside, uv[:, 1], 0.0)
    i0 = np.minimum(np.floor(u).astype(np.int64), w - 2)
    j0 = np.minimum(np.floor(v).astype(np.int64), h - 2)
    value, top = _bilinear(image, i0, j0, u - i0, v - j0)
    value = np.where(top >= full - 1, full, value)
    return np.where(inside, value, 0.0).astype(np.float32)
