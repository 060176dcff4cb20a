"""Surface mode: the mesh shaded with smooth vertex normals, neutral clay colour.

Where the viewer looks at the inside of the mesh (through a hole of a trimmed surface),
it is drawn in a darker, warmer tone, so holes read as holes. Where the mesh bridges a
region without data (its vertices far from every sample), it is tinted blue.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.formats._common import vertex_normals
from pipeline.render.camera import Camera
from pipeline.render.raycast import Hits, RayScene
from pipeline.render.shading import background, diffuse, facing_viewer, specular

#: RGB albedo of the outside and of the inside of the surface.
CLAY = np.array([0.80, 0.78, 0.74])
INSIDE = np.array([0.62, 0.42, 0.36])
BRIDGED = np.array([0.52, 0.64, 0.86])


@dataclass
class DisplayMesh:
    """A mesh ready to draw: its Embree scene and unit vertex normals pointing outward.

    vertices : (n, 3) float64, mm; faces : (m, 3) int64; normals : (n, 3) float64, from the faces.
    winding_outward : whether the faces' winding (right-hand rule) agrees with ``normals``;
    a mesh wound the other way round still has its outside found correctly.
    bridged : (n,) float64, 1 at vertices that bridge a gap in the data, 0 at measured ones
        (interpolated across faces, so the tint fades over one face); None: no tint.
    """

    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    scene: RayScene
    winding_outward: bool
    bridged: np.ndarray | None = None

    @classmethod
    def build(
        cls,
        vertices: np.ndarray,
        faces: np.ndarray,
        normals: np.ndarray | None = None,
        bridged: np.ndarray | None = None,
    ) -> "DisplayMesh":
        """Shade with area-weighted normals of the faces themselves, so the picture shows the
        mesh's own shape; ``normals`` (n, 3) from the file, when given, only say which side is
        out (a mesh made through the cloud's points may carry the cloud's noisier normals).
        ``bridged`` (n,) bool where a vertex bridges a gap in the data."""
        vertices = np.asarray(vertices, dtype=np.float64)
        faces = np.asarray(faces, dtype=np.int64)
        shading = vertex_normals(vertices, faces)
        outward = True
        if normals is not None:
            outward = float(np.einsum("ij,ij->", np.asarray(normals, dtype=np.float64), shading)) >= 0
        weight = None if bridged is None else np.asarray(bridged, dtype=np.float64)
        return cls(vertices, faces, shading if outward else -shading, RayScene(vertices, faces), outward, weight)

    def interpolate(self, values: np.ndarray, hits: Hits) -> np.ndarray:
        """Per-vertex ``values`` (n, ...) interpolated at the k pixels of ``hits.mask``: (k, ...)."""
        m = hits.mask
        corners = self.faces[hits.face[m]]
        shape = (-1,) + (1,) * (values.ndim - 1)
        b1 = hits.b1[m].astype(np.float64).reshape(shape)
        b2 = hits.b2[m].astype(np.float64).reshape(shape)
        return (1 - b1 - b2) * values[corners[:, 0]] + b1 * values[corners[:, 1]] + b2 * values[corners[:, 2]]

    def normals_at(self, hits: Hits) -> np.ndarray:
        """(k, 3) interpolated unit normals at the k pixels of ``hits.mask``, object frame."""
        n = self.interpolate(self.normals, hits)
        return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)

    def inside(self, hits: Hits) -> np.ndarray:
        """(k,) bool at the pixels of ``hits.mask``: the ray met the inside of the surface."""
        back = hits.back[hits.mask]
        return back if self.winding_outward else ~back


def shade_surface(mesh: DisplayMesh, hits: Hits, camera: Camera) -> np.ndarray:
    """(k,) RGB rows (k, 3) of the pixels of ``hits.mask``: key + fill + ambient + highlight."""
    n_cam, _ = facing_viewer(camera.rotate(mesh.normals_at(hits)))
    light = diffuse(n_cam)[:, None]
    outside = CLAY
    if mesh.bridged is not None:
        outside = CLAY + mesh.interpolate(mesh.bridged, hits)[:, None] * (BRIDGED - CLAY)
    albedo = np.where(mesh.inside(hits)[:, None], INSIDE, outside)
    return albedo * light + specular(n_cam)[:, None]


def render_surface(mesh: DisplayMesh, camera: Camera) -> tuple[np.ndarray, Hits]:
    """The surface picture: (height, width, 3) float32 RGB in [0, 1], and the ray hits behind it."""
    hits = mesh.scene.cast(camera)
    image = background(camera.width, camera.height).copy()
    image[hits.mask] = shade_surface(mesh, hits, camera)
    return np.clip(image, 0.0, 1.0), hits
