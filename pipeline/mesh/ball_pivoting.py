"""Ball pivoting (Bernardini et al. 1999) through pymeshlab.

A ball of radius r rolls over the samples; each triangle it rests on without enclosing another
sample is kept. It interpolates the samples and leaves holes wherever they are farther apart
than the ball, so passes with growing radii fill what the smaller ones left.
"""

from __future__ import annotations

import numpy as np
import pymeshlab


def ball_pivoting(points: np.ndarray, normals: np.ndarray, radii_mm: list[float]) -> np.ndarray:
    """Ball-pivoting triangles over the samples.

    points : (n, 3) float64 mm; normals : (n, 3) unit, outward (they orient the triangles);
    radii_mm : ball radii, smallest first. Returns faces (f, 3) int64 indices into ``points``.
    """
    ms = pymeshlab.MeshSet()
    ms.add_mesh(
        pymeshlab.Mesh(
            vertex_matrix=np.ascontiguousarray(points, dtype=np.float64),
            v_normals_matrix=np.ascontiguousarray(normals, dtype=np.float64),
        )
    )
    for r in radii_mm:
        ms.generate_surface_reconstruction_ball_pivoting(ballradius=pymeshlab.PureValue(float(r)), deletefaces=False)
    mesh = ms.current_mesh()
    if mesh.vertex_number() != len(points):  # the filter works in place; it must keep every sample
        raise RuntimeError(f"ball pivoting changed the vertex count {len(points)} -> {mesh.vertex_number()}")
    return np.asarray(mesh.face_matrix(), dtype=np.int64)
