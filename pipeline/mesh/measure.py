"""A mesh against the virtual rig's truth: distances both ways and coverage of the seen surface.

The scanned true surface is the part of the true mesh that some view saw: its vertices
within ``seen_mm`` of any view's truth samples (points the camera saw and the projector lit).
Mesh-to-truth distances are taken from points spread uniformly by area over the mesh;
truth-to-mesh distances from the seen true vertices, and coverage is the share of those
within ``cover_mm`` of the mesh.
"""

from __future__ import annotations

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from pipeline.metrics import SurfaceDistance, distance_summary


def seen_truth(truth_vertices: np.ndarray, view_points: list[np.ndarray], seen_mm: float = 0.3) -> np.ndarray:
    """The true vertices (k, 3) within ``seen_mm`` of any view's truth samples.

    truth_vertices : (v, 3) float64 mm, object frame; view_points : per view (n_i, 3) mm.
    """
    seen = np.zeros(len(truth_vertices), dtype=bool)
    for pts in view_points:
        if pts is None or len(pts) == 0:
            continue
        d, _ = cKDTree(np.asarray(pts, dtype=np.float64)).query(
            truth_vertices, k=1, distance_upper_bound=seen_mm, workers=-1
        )
        seen |= np.isfinite(d)
    return truth_vertices[seen]


def area_samples(vertices: np.ndarray, faces: np.ndarray, n: int, seed: int = 0) -> np.ndarray:
    """(n, 3) points spread uniformly by area over a triangle mesh (mm)."""
    if len(faces) == 0:
        return np.zeros((0, 3))
    pts, _ = trimesh.sample.sample_surface(trimesh.Trimesh(vertices, faces, process=False), n, seed=seed)
    return np.asarray(pts, dtype=np.float64)


def compare(
    vertices: np.ndarray,
    faces: np.ndarray,
    truth: SurfaceDistance,
    seen: np.ndarray,
    samples: int = 300_000,
    cover_mm: float = 0.1,
) -> dict[str, float]:
    """Distances between a mesh and the truth, µm, and the covered share of the seen surface.

    vertices, faces : the mesh (mm); truth : distance to the true surface; seen : (k, 3) seen
    true vertices. Returns mesh_rms_um, mesh_p95_um (mesh to truth), truth_rms_um,
    truth_p95_um (seen truth to mesh), covered (share of seen within ``cover_mm``).
    """
    d_mesh, _ = truth(area_samples(vertices, faces, samples))
    d_truth, _ = SurfaceDistance(vertices, faces)(seen)
    a, b = distance_summary(d_mesh), distance_summary(d_truth)
    return {
        "mesh_rms_um": a["rms_um"],
        "mesh_p95_um": a["p95_um"],
        "truth_rms_um": b["rms_um"],
        "truth_p95_um": b["p95_um"],
        "covered": float(np.mean(d_truth <= cover_mm)) if len(seen) else float("nan"),
    }
