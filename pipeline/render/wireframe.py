"""Wireframe mode: the mesh's edges with hidden lines removed, lit like the surface.

A mesh too fine to show as lines at the picture's size is first thinned for display by
vertex clustering (:func:`decimate_for_display`; the picture says so). The edges are then
sampled every half pixel, each sample depth-tested against the ray-cast depth of the
same (display) mesh, and the visible samples splatted with bilinear weights into a
coverage image (antialiased lines). A line's brightness is the surface's diffuse light at
that pixel, so the wireframe shows the relief too; the surface itself is a faint fill.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from pipeline.mesh.display import decimate_for_display
from pipeline.mesh.manifold import edges_of
from pipeline.render.camera import Camera
from pipeline.render.shading import background
from pipeline.render.surface import DisplayMesh, shade_surface

#: RGB of a fully lit line, and the share of the shaded surface shown under the lines.
LINE_COLOUR = np.array([0.80, 0.95, 1.0])
FILL = 0.15
SAMPLE_STEP_PX = 0.5
#: Depth slack of the hidden-line test, in pixel footprints at the object (beyond the 3 × 3 neighbourhood).
DEPTH_SLACK = 2.0


@dataclass
class DisplayWires:
    """A mesh prepared for the wireframe: the (possibly thinned) mesh and its unique edges.

    mesh : the display mesh; edges : (e, 2) int64 vertex index pairs;
    source_faces : face count of the mesh it was made from (equal to the display mesh's
    when nothing was thinned).
    """

    mesh: DisplayMesh
    edges: np.ndarray
    source_faces: int

    @property
    def thinned(self) -> bool:
        return len(self.mesh.faces) < self.source_faces

    @classmethod
    def build(cls, vertices: np.ndarray, faces: np.ndarray, max_faces: int) -> "DisplayWires":
        v, f = decimate_for_display(vertices, faces, max_faces)
        return cls(DisplayMesh.build(v, f), unique_edges(f), len(faces))


def unique_edges(faces: np.ndarray) -> np.ndarray:
    """(e, 2) int64 undirected edges of triangles (m, 3), smaller index first, each once."""
    return edges_of(np.asarray(faces, dtype=np.int64))[0]


def _depth_reference(depth: np.ndarray) -> np.ndarray:
    """(H, W) the farthest surface depth within each pixel's 3 × 3 neighbourhood (inf: no surface near).

    An edge sample sits between pixel centres; on a slanted face its depth can exceed the
    depth at its own pixel's centre, never that of the farther neighbour.
    """
    finite = np.isfinite(depth)
    z = np.where(finite, depth, 0.0).astype(np.float32)
    far = cv2.dilate(z, np.ones((3, 3), np.uint8))
    return np.where(far > 0, far, np.inf)


def line_coverage(wires: DisplayWires, camera: Camera, depth: np.ndarray) -> np.ndarray:
    """(H, W) float32 coverage in [0, 1] of the visible edges (antialiased, about 1.5 px wide).

    depth : (H, W) ray-cast depth of ``wires.mesh`` from ``camera``, mm, inf where empty.
    """
    h, w = depth.shape
    v = wires.mesh.vertices
    a, b = v[wires.edges[:, 0]], v[wires.edges[:, 1]]
    uv_a, za = camera.project(a)
    uv_b, zb = camera.project(b)
    front = (za > 0) & (zb > 0)
    a, b, uv_a, uv_b = a[front], b[front], uv_a[front], uv_b[front]
    length = np.linalg.norm(uv_b - uv_a, axis=1)
    n = np.ceil(np.nan_to_num(length, nan=0.0, posinf=0.0) / SAMPLE_STEP_PX).astype(np.int64) + 1
    owner = np.repeat(np.arange(len(n)), n)
    start = np.cumsum(n) - n
    t = (np.arange(owner.size) - start[owner]) / np.maximum(n[owner] - 1, 1)
    # Samples along the 3-D edge, so the depth of each is exact under perspective.
    samples = a[owner] + t[:, None] * (b[owner] - a[owner])
    uv, z = camera.project(samples)
    x, y = uv[:, 0], uv[:, 1]
    i, j = np.rint(x).astype(np.int64), np.rint(y).astype(np.int64)
    inside = (i >= 0) & (i < w) & (j >= 0) & (j < h)
    ref = _depth_reference(depth)
    finite = depth[np.isfinite(depth)]
    footprint = float(np.median(finite)) / camera.f if finite.size else 0.0
    visible = np.zeros(len(z), bool)
    visible[inside] = z[inside] <= ref[j[inside], i[inside]] + DEPTH_SLACK * footprint
    x, y = x[visible], y[visible]
    step = (length[owner] / np.maximum(n[owner] - 1, 1))[visible]  # px of line each sample stands for
    x0, y0 = np.floor(x).astype(np.int64), np.floor(y).astype(np.int64)
    fx, fy = x - x0, y - y0
    cover = np.zeros((h + 1) * (w + 1))
    for dx, dy, weight in ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)), (0, 1, (1 - fx) * fy), (1, 1, fx * fy)):
        xi, yi = np.clip(x0 + dx, 0, w), np.clip(y0 + dy, 0, h)
        cover += np.bincount(yi * (w + 1) + xi, weights=weight * step, minlength=cover.size)
    cover = cover.reshape(h + 1, w + 1)[:h, :w].astype(np.float32)
    # Bilinear splats of a 1-px line leave ~0.5 in each of two pixels: widen a little, then clip.
    cover = cv2.GaussianBlur(cover, (3, 3), 0.5) * 1.4
    return np.clip(cover, 0.0, 1.0)


def render_wireframe(wires: DisplayWires, camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """The wireframe picture (height, width, 3) float32 RGB in [0, 1] and its line coverage (H, W)."""
    hits = wires.mesh.scene.cast(camera)
    light = np.zeros((camera.height, camera.width, 3), np.float32)
    light[hits.mask] = shade_surface(wires.mesh, hits, camera)
    # The light behind a line, spread over the line's width (lines lie on silhouettes too).
    lum = cv2.dilate(light.mean(axis=2), np.ones((3, 3), np.uint8))
    cover = line_coverage(wires, camera, hits.depth)
    image = background(camera.width, camera.height).copy()
    image[hits.mask] += FILL * light[hits.mask]
    line = LINE_COLOUR * (0.05 + 1.0 * lum)[..., None]
    image = (1 - cover[..., None]) * image + cover[..., None] * line
    return np.clip(image, 0.0, 1.0), cover
