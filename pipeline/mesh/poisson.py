"""Screened Poisson reconstruction (Kazhdan & Hoppe 2013) through pymeshlab.

The oriented samples define a vector field whose divergence is matched by an indicator
function's Laplacian on an adaptive octree; the surface is that function's level set. It is
closed by construction, so it also spans the parts the scanner never saw (the base, deep
hollows): ``pipeline.mesh.trim`` measures and removes those. Where the invented surface runs
out of the octree's cube (below a bust's open base) it is cut off by the cube; that one
opening is closed with a cap (pymeshlab's hole filling), leaving the mesh watertight.
"""

from __future__ import annotations

import numpy as np
import pymeshlab


def screened_poisson(
    points: np.ndarray,
    normals: np.ndarray,
    depth: int = 8,
    samples_per_node: float = 1.5,
    point_weight: float = 4.0,
    threads: int = 1,
) -> tuple[np.ndarray, np.ndarray, int]:
    """The Poisson surface of an oriented cloud, closed.

    points : (n, 3) float64 mm; normals : (n, 3) unit, outward.
    Returns (vertices (v, 3) float64 mm, faces (f, 3) int64, faces added to close the cut).
    """
    ms = pymeshlab.MeshSet()
    ms.add_mesh(
        pymeshlab.Mesh(
            vertex_matrix=np.ascontiguousarray(points, dtype=np.float64),
            v_normals_matrix=np.ascontiguousarray(normals, dtype=np.float64),
        )
    )
    ms.generate_surface_reconstruction_screened_poisson(
        depth=int(depth),
        samplespernode=float(samples_per_node),
        pointweight=float(point_weight),
        preclean=False,
        threads=int(threads),
    )
    before = ms.current_mesh().face_number()
    # Any size: the only openings of a Poisson surface are where the cube cut it.
    ms.meshing_close_holes(maxholesize=max(1_000_000, before), selfintersection=False)
    mesh = ms.current_mesh()
    vertices = np.asarray(mesh.vertex_matrix(), dtype=np.float64)
    return vertices, np.asarray(mesh.face_matrix(), dtype=np.int64), int(mesh.face_number() - before)
