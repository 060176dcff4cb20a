"""One entry point for every surface reconstruction: a cloud in, meshes and their checks out."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from pipeline.formats._common import vertex_normals
from pipeline.mesh.ball_pivoting import ball_pivoting
from pipeline.mesh.cocone import cocone_surface
from pipeline.mesh.crust import crust_surface
from pipeline.mesh.inputs import sample_spacing
from pipeline.mesh.params import MeshParams
from pipeline.mesh.poisson import screened_poisson
from pipeline.mesh.quality import self_intersections, topology
from pipeline.mesh.trim import compact, support, trim_faces


@dataclass
class Surface:
    """vertices : (v, 3) float64 mm; faces : (f, 3) int64; normals : (v, 3) unit;
    grey : (v,) or None; support : (v,) distance to the nearest sample, mm."""

    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    grey: np.ndarray | None
    support: np.ndarray

    def subset(self, keep_faces: np.ndarray) -> "Surface":
        """The surface made of the faces ``keep_faces`` (bool (f,)), unused vertices dropped."""
        used, faces = compact(self.vertices, self.faces[keep_faces])
        return Surface(
            self.vertices[used],
            faces,
            self.normals[used],
            None if self.grey is None else self.grey[used],
            self.support[used],
        )


@dataclass
class MeshResult:
    """``mesh`` is the method's surface; ``trimmed`` the Poisson surface without its unsupported
    faces (None for the methods that interpolate the samples); ``stats`` for the stamp."""

    mesh: Surface
    trimmed: Surface | None
    stats: dict = field(default_factory=dict)


def reconstruct(points: np.ndarray, normals: np.ndarray, grey: np.ndarray | None, params: MeshParams) -> MeshResult:
    """Mesh a cloud with ``params.method``.

    points : (n, 3) float64 mm, checked by ``check_cloud``; normals : (n, 3) unit, outward;
    grey : (n,) or None. Poisson vertices take the grey of their nearest sample.
    """
    seconds: dict[str, float] = {}
    t = time.perf_counter()
    spacing = sample_spacing(points)
    stats: dict = {"method": params.method, "points": int(len(points)), "spacing_mm": round(spacing, 5)}
    trimmed = None
    if params.method == "poisson":
        v, f, cap = screened_poisson(
            points, normals, params.depth, params.samples_per_node, params.point_weight, params.threads
        )
        stats["cap_faces"] = cap
        seconds["reconstruct"] = time.perf_counter() - t
        t = time.perf_counter()
        dist, nearest = support(v, points)
        mesh = Surface(v, f, vertex_normals(v, f), None if grey is None else grey[nearest], dist)
        limit = params.trim_spacings * spacing
        trimmed = mesh.subset(trim_faces(f, dist, limit))
        stats.update(
            trim_limit_mm=round(limit, 5),
            support_p50_mm=round(float(np.median(dist)), 5),
            support_p99_mm=round(float(np.percentile(dist, 99)), 5),
            unsupported_share=round(1.0 - len(trimmed.faces) / max(len(f), 1), 5),
        )
        seconds["support_trim"] = time.perf_counter() - t
    else:
        widest = params.max_circumradius_spacings * spacing
        if params.method == "cocone":
            f, extra = cocone_surface(points, normals, params.cocone_angle_deg, params.normal_filter_deg, widest)
        elif params.method == "crust":
            f, extra = crust_surface(points, normals, params.normal_filter_deg, widest)
        else:
            radii = [r * spacing for r in params.ball_radii]
            f, extra = ball_pivoting(points, normals, radii), {"radii_mm": [round(r, 5) for r in radii]}
        stats.update(extra)
        everything = Surface(points, f, normals, grey, np.zeros(len(points)))
        mesh = everything.subset(np.ones(len(f), dtype=bool))
        stats["samples_unused"] = int(len(points) - len(mesh.vertices))
        seconds["reconstruct"] = time.perf_counter() - t

    t = time.perf_counter()
    stats.update(topology(mesh.faces, len(mesh.vertices)))
    if trimmed is not None:
        top = topology(trimmed.faces, len(trimmed.vertices))
        stats["trimmed"] = {
            k: top[k] for k in ("faces", "vertices", "boundary_edges", "holes", "components", "manifold")
        }
    if params.self_intersections:
        stats["self_intersecting_faces"] = self_intersections(mesh.vertices, mesh.faces)
    seconds["checks"] = time.perf_counter() - t
    stats["seconds"] = {k: round(s, 3) for k, s in seconds.items()}
    return MeshResult(mesh, trimmed, stats)
