"""Per-view accuracy of the clouds of a simulated session against its ground truth."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from capture.sim.truth import load_truth
from pipeline.formats.ply import read_ply
from pipeline.geometry import object_from_camera, transform
from pipeline.metrics import SurfaceDistance, completeness, distance_summary
from pipeline.session import Session


def cloud_accuracy(session_path: Path, coverage_radius_mm: float = 0.5) -> list[dict]:
    """One row per view: distance of each cloud point to the true surface, and completeness.

    Clouds are taken to the object frame with the TRUE angle and calibration, so the
    figures measure decode + triangulation alone, not registration.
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
        row["completeness"] = completeness(samples.points.astype(np.float64), pts, coverage_radius_mm)
        rows.append(row)
    return rows


if __name__ == "__main__":
    import sys

    for r in cloud_accuracy(Path(sys.argv[1])):
        print(r)
