"""One Embree ray per pixel: which triangle each pixel sees, where, and how far.

The scene is built once per mesh (≈ 1.4 s per million faces on one core) and cast from
every viewpoint (≈ 0.1 s for 800 × 600 rays).
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
from embreex import rtcore_scene
from embreex.mesh_construction import TriangleMesh

from pipeline.render.camera import Camera

_THREADS = 2  # Embree releases the GIL: the rays are split over this many threads


@dataclass
class Hits:
    """What every pixel of a camera sees, (height, width) arrays.

    face : int64, the triangle hit, -1 where the ray misses.
    b1, b2 : float32 barycentric weights of the triangle's 2nd and 3rd corner at the hit.
    depth : float64, mm along the camera's axis, inf where missed.
    back : bool, the ray hit the triangle's back (its winding faces away from the camera).
    """

    face: np.ndarray
    b1: np.ndarray
    b2: np.ndarray
    depth: np.ndarray
    back: np.ndarray

    @property
    def mask(self) -> np.ndarray:
        """(height, width) bool: the pixel sees the mesh."""
        return self.face >= 0


class RayScene:
    """A triangle mesh in Embree.

    vertices : (n, 3) float, mm; faces : (m, 3) int, vertex indices.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray):
        self.vertices = np.asarray(vertices, dtype=np.float64)
        self.faces = np.asarray(faces, dtype=np.int64)
        self._scene = rtcore_scene.EmbreeScene()
        TriangleMesh(self._scene, self.vertices.astype(np.float32), self.faces.astype(np.int32))
        # The first query builds the BVH; do it once here, not in two threads at the same time.
        self._scene.run(np.zeros((1, 3), np.float32), np.array([[0.0, 0.0, 1.0]], np.float32))

    def cast(self, camera: Camera) -> Hits:
        """Cast one ray through every pixel centre of ``camera``."""
        dirs = camera.ray_directions()
        origins = np.broadcast_to(camera.centre.astype(np.float32), dirs.shape)
        out = self._run(np.ascontiguousarray(origins), dirs)
        hit = out["geomID"] >= 0
        shape = (camera.height, camera.width)
        face = np.where(hit, out["primID"], -1).astype(np.int64)
        # tfar is the range along a unit ray; depth is its component along the optical axis.
        along_axis = np.einsum("ij,j->i", dirs, camera.forward.astype(np.float32))
        depth = np.where(hit, out["tfar"].astype(np.float64) * along_axis, np.inf)
        back = hit & (np.einsum("ij,ij->i", out["Ng"], dirs) > 0)
        return Hits(
            face=face.reshape(shape),
            b1=out["u"].reshape(shape),
            b2=out["v"].reshape(shape),
            depth=depth.reshape(shape),
            back=back.reshape(shape),
        )

    def _run(self, origins: np.ndarray, dirs: np.ndarray) -> dict[str, np.ndarray]:
        n = len(dirs)
        if n < 65536:
            return self._scene.run(origins, dirs, output=1)
        cuts = np.linspace(0, n, _THREADS + 1).astype(int)

        def one(bounds: tuple[int, int]) -> dict[str, np.ndarray]:
            a, b = bounds
            return self._scene.run(np.ascontiguousarray(origins[a:b]), np.ascontiguousarray(dirs[a:b]), output=1)

        with ThreadPoolExecutor(_THREADS) as pool:
            parts = list(pool.map(one, zip(cuts[:-1], cuts[1:])))
        return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
