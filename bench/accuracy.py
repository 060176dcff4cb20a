"""Per-view accuracy of the clouds of a simulated session against its ground truth."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from capture.sim.truth import load_truth
from pipeline.formats.ply import read_ply
from pipeline.geometry import incidence_cosine, object_from_camera, transform
from pipeline.metrics import SurfaceDistance, completeness, distance_summary
from pipeline.session import Session


def cloud_accuracy(session_path: Path, coverage_radius_mm: float = 0.5, max_incidence_deg: float = 75.0) -> list[dict]:
    """One row per view: distance of each cloud point to the true surface, and completeness.

    Clouds are taken to the object frame with the TRUE angle and calibration, so the
    figures measure decode + triangulation alone, not registration. Completeness is
    given twice: over every lit and visible true sample, and over those that both the
    camera and the projector see within ``max_incidence_deg`` of the surface normal
    (at grazing light the white image falls below the decode contrast threshold).
    """
    session = Session(session_path)
    truth = load_truth(session_path)
    mesh = truth.mesh()
    surface = SurfaceDistance(mesh.vertices, mesh.faces)
    tt = truth.calibration.turntable
    rows = []
    for view in session.view_indices():
        cloud = read_ply(session.stage_dir("cloud") / f"view-{view:03d}.ply")
        T = object_from_camera(tt.origin_array, tt.axis_array, truth.true_angles_deg[view])
        pts = transform(T, cloud["points"])
        dist, signed = surface(pts)
        row = {"view": view, **distance_summary(dist), "bias_um": float(np.median(signed) * 1e3)}
        samples = truth.views[view]
        true_pts = samples.points.astype(np.float64)
        row["completeness"] = completeness(true_pts, pts, coverage_radius_mm)
        cal = truth.calibration
        pose = cal.projector_from_camera
        camera_centre = transform(T, np.zeros((1, 3)))[0]
        projector_centre = transform(T, (-pose.R_array.T @ pose.t_array)[None])[0]
        normals = samples.normals.astype(np.float64)
        cos_min = np.cos(np.deg2rad(max_incidence_deg))
        facing = ((incidence_cosine(true_pts, normals, camera_centre) >= cos_min)
                  & (incidence_cosine(true_pts, normals, projector_centre) >= cos_min))
        row["completeness_facing"] = completeness(true_pts[facing], pts, coverage_radius_mm)
        row["facing_share"] = float(facing.mean())
        rows.append(row)
    return rows


if __name__ == "__main__":
    import sys

    for r in cloud_accuracy(Path(sys.argv[1])):
        print(r)
