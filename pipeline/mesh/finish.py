"""Finishing the mesh stage's surfaces: small pieces away, holes filled, Taubin smoothing,
quadric decimation to a face count. Every step is off by default (the surface is unchanged).

Order: floating pieces first (so nothing is filled or smoothed on them), then holes (their new
faces join the smoothing), then smoothing, then decimation (which keeps the smoothed shape).
All through pymeshlab (MeshLab's filters); the per-vertex ``support`` and ``grey`` of the
finished surface are those of the nearest vertex before finishing, and the normals are
recomputed.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from pipeline.mesh.params import MeshParams


def is_active(params: MeshParams) -> bool:
    return bool(params.remove_pieces_mm or params.fill_holes_mm or params.taubin_steps or params.target_faces)


def _boundary_loops(faces: np.ndarray) -> int:
    """How many boundary edges (used by one face) a mesh has: 0 for a closed one."""
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    return int(np.count_nonzero(counts == 1))


def finish(surface, params: MeshParams):
    """The finished copy of a :class:`pipeline.mesh.reconstruct.Surface` and what each step did.

    Returns (surface, stats) with stats such as ``pieces_removed``, ``boundary_edges_before``
    / ``after``, ``faces_before`` / ``after``.
    """
    import pymeshlab as ml

    from pipeline.mesh.reconstruct import Surface

    stats: dict[str, Any] = {
        "faces_before": len(surface.faces),
        "boundary_edges_before": _boundary_loops(surface.faces),
    }
    ms = ml.MeshSet()
    ms.add_mesh(
        ml.Mesh(vertex_matrix=np.asarray(surface.vertices, np.float64), face_matrix=np.asarray(surface.faces, np.int32))
    )
    edge = float(
        np.median(np.linalg.norm(surface.vertices[surface.faces[:, 0]] - surface.vertices[surface.faces[:, 1]], axis=1))
    )
    if params.remove_pieces_mm:
        before = ms.current_mesh().face_number()
        ms.apply_filter(
            "meshing_remove_connected_component_by_diameter",
            mincomponentdiag=ml.PureValue(params.remove_pieces_mm),
            removeunref=True,
        )
        stats["piece_faces_removed"] = int(before - ms.current_mesh().face_number())
    if params.fill_holes_mm:
        # A hole of diameter d has a boundary of about pi * d: that many edges of median length.
        edges = max(3, math.ceil(math.pi * params.fill_holes_mm / max(edge, 1e-9)))
        before = ms.current_mesh().face_number()
        ms.apply_filter(
            "meshing_close_holes",
            maxholesize=edges,
            selfintersection=False,
            refinehole=True,
            refineholeedgelen=ml.PureValue(edge),
        )
        stats["hole_faces_added"] = int(ms.current_mesh().face_number() - before)
    if params.taubin_steps:
        ms.apply_filter(
            "apply_coord_taubin_smoothing",
            lambda_=params.taubin_lambda,
            mu=params.taubin_mu,
            stepsmoothnum=params.taubin_steps,
        )
    if params.target_faces and ms.current_mesh().face_number() > params.target_faces:
        ms.apply_filter(
            "meshing_decimation_quadric_edge_collapse",
            targetfacenum=params.target_faces,
            preserveboundary=True,
            preservenormal=True,
            preservetopology=True,
            planarquadric=True,
            qualitythr=0.3,
            optimalplacement=True,
        )
    ms.apply_filter("meshing_remove_unreferenced_vertices")
    m = ms.current_mesh()
    vertices = np.asarray(m.vertex_matrix(), np.float64)
    faces = np.asarray(m.face_matrix(), np.int64)
    ms.apply_filter("compute_normal_per_vertex", weightmode="By Area")
    normals = np.asarray(ms.current_mesh().vertex_normal_matrix(), np.float64)
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-300)
    _, near = cKDTree(surface.vertices).query(vertices, workers=-1)
    out = Surface(vertices, faces, normals, None if surface.grey is None else surface.grey[near], surface.support[near])
    stats.update(faces_after=len(faces), boundary_edges_after=_boundary_loops(faces))
    return out, stats
