"""Point mode: every point splatted as a shaded disc into a z-buffer, with eye-dome lighting.

1. Each point is projected to its nearest pixel; a one-pixel z-buffer keeps the nearest
   point per pixel (``np.minimum.at``).
2. Splats: the z-buffer (depth and point index) is grown to discs of ``radius`` px by
   taking, for every offset inside the disc, the nearer of the pixel and its shifted
   neighbour — a depth-tested disc per point at the cost of a few image-sized passes,
   whatever the number of points.
3. Each pixel is lit with its point's normal (key + fill + ambient, two-sided), its grey
   value mixed in by ``grey_weight``, then darkened by eye-dome lighting of the depth
   image, which outlines silhouettes and steps that normals alone leave flat.

The disc radius follows the cloud's density (:func:`point_spacing`) so the surface
looks closed at any point count.
"""

from __future__ import annotations

import numpy as np

from pipeline.fuse.fusion import median_spacing
from pipeline.render.camera import Camera
from pipeline.render.shading import background, diffuse, eye_dome, facing_viewer

#: Albedo of the points, RGB: a cool white, told apart from the clay of the surface at a glance.
POINT_COLOUR = np.array([0.78, 0.82, 0.88])
MAX_RADIUS_PX = 12


def point_spacing(points: np.ndarray, sample: int = 20_000, seed: int = 0) -> float:
    """Typical distance between neighbouring points, mm: the median nearest-neighbour distance.

    points : (n, 3) float, mm. The neighbours are searched among all points; above ``sample``
    points only a fixed random subset of them asks (a subset's own spacing would depend on
    how regular the cloud is).
    """
    points = np.asarray(points, dtype=np.float64)
    n = len(points)
    if n < 2:
        return 0.0
    return median_spacing(points, samples=sample, seed=seed)


def splat_radius(spacing_mm: float, footprint_mm: float, scale: float) -> int:
    """Disc radius in whole pixels covering ``scale`` × the point spacing (at least 1, at most 12)."""
    if footprint_mm <= 0:
        return 1
    return int(np.clip(np.ceil(scale * spacing_mm / footprint_mm - 0.25), 1, MAX_RADIUS_PX))


def zbuffer(points: np.ndarray, camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """Nearest point per pixel: depth (H, W) float64 mm (inf where empty) and index (H, W) int64 (-1)."""
    uv, z = camera.project(points)
    i = np.rint(uv[:, 0])
    j = np.rint(uv[:, 1])
    ok = (z > 0) & (i >= 0) & (i < camera.width) & (j >= 0) & (j < camera.height)
    idx = np.flatnonzero(ok)
    pix = j[ok].astype(np.int64) * camera.width + i[ok].astype(np.int64)
    z = z[ok]
    depth = np.full(camera.width * camera.height, np.inf)
    np.minimum.at(depth, pix, z)
    winner = z <= depth[pix]
    index = np.full(camera.width * camera.height, -1, dtype=np.int64)
    index[pix[winner]] = idx[winner]  # a tie of equal depths: either point is right
    shape = (camera.height, camera.width)
    return depth.reshape(shape), index.reshape(shape)


def grow_splats(depth: np.ndarray, index: np.ndarray, radius: int) -> tuple[np.ndarray, np.ndarray]:
    """Each point's pixel grown to a disc of ``radius`` px, the nearest disc winning where they overlap.

    depth : (H, W) float, inf where empty; index : (H, W) int, -1 where empty. Returns new arrays.
    """
    if radius <= 0:
        return depth.copy(), index.copy()
    h, w = depth.shape
    zp = np.pad(depth, radius, constant_values=np.inf)
    ip = np.pad(index, radius, constant_values=-1)
    out_z, out_i = depth.copy(), index.copy()
    r2 = (radius + 0.5) ** 2
    for dy in range(-radius, radius + 1):
        for dx in range(-radius, radius + 1):
            if (dx == 0 and dy == 0) or dx * dx + dy * dy > r2:
                continue
            z = zp[radius + dy : radius + dy + h, radius + dx : radius + dx + w]
            nearer = z < out_z
            out_z[nearer] = z[nearer]
            out_i[nearer] = ip[radius + dy : radius + dy + h, radius + dx : radius + dx + w][nearer]
    return out_z, out_i


def grey_albedo(grey: np.ndarray | None, n: int, weight: float) -> np.ndarray:
    """(n,) albedo factors in [1 - weight, 1]: the grey value stretched between its 2nd and 98th percentile."""
    if grey is None or weight <= 0 or n == 0:
        return np.ones(n)
    g = np.asarray(grey, dtype=np.float64)
    finite = np.isfinite(g)
    if not finite.any():
        return np.ones(n)
    lo, hi = np.percentile(g[finite], [2, 98])
    t = np.clip((np.where(finite, g, hi) - lo) / max(hi - lo, 1e-12), 0.0, 1.0)
    return 1.0 - weight + weight * t


def render_points(
    points: np.ndarray, normals: np.ndarray | None, albedo: np.ndarray, camera: Camera, radius: int, edl_strength: float
) -> tuple[np.ndarray, np.ndarray]:
    """The point picture: (height, width, 3) float32 RGB in [0, 1] and its depth (H, W) mm (inf: empty).

    points : (n, 3) float, mm, object frame; normals : (n, 3) unit, or None (then every
    point gets the same light and eye-dome lighting alone shows the relief);
    albedo : (n,) factors (:func:`grey_albedo`); radius : disc radius, px;
    edl_strength : eye-dome lighting, 0 off (:func:`~pipeline.render.shading.eye_dome`).
    """
    depth, index = grow_splats(*zbuffer(points, camera), radius)
    drawn = index >= 0
    image = background(camera.width, camera.height).copy()
    k = index[drawn]
    if normals is not None:
        n_cam, _ = facing_viewer(camera.rotate(np.asarray(normals, dtype=np.float64)[k]))
        light = diffuse(n_cam)
    else:
        light = np.full(len(k), 0.8)
    image[drawn] = (POINT_COLOUR * (light * albedo[k])[:, None]).astype(np.float32)
    finite = depth[drawn]
    footprint = float(np.median(finite)) / camera.f if finite.size else 1.0
    image *= eye_dome(depth, footprint, edl_strength)[..., None]
    return np.clip(image, 0.0, 1.0), depth
