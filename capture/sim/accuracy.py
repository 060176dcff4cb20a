"""Per-view accuracy of the clouds of a simulated session against its ground truth
(``bench/run.py`` reports it; the tests check it; ``python -m bench.accuracy SESSION``
prints it)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from capture.sim.truth import load_truth
from pipeline.formats.ply import read_ply
from pipeline.geometry import incidence_cosine, object_from_camera, transform
from pipeline.metrics import SurfaceDistance, completeness, distance_summary
from pipeline.session import Session


def line_centre_points(samples, width: int, max_gap_mm: float = 1.5, max_step_columns: float = 3.0) -> np.ndarray:
    """Where every projector column's centre lies on every camera row, from a view's truth.

    samples : the view's TruthSamples (points (n, 3) mm object frame, pixels (n, 2) (i, j),
        projector_uv (n, 2) px); width : camera width in pixels.
    Between two truth pixels next to each other on a row (on one surface: at most
    ``max_gap_mm`` apart and ``max_step_columns`` apart in u), the true projector u crosses
    each whole column c at a point found by linear interpolation. A decoder of line
    centres cannot measure more than these points. Returns (m, 3) float64 mm.
    """
    pixels = samples.pixels.astype(np.int64)
    key = pixels[:, 1] * width + pixels[:, 0]
    order = np.argsort(key)
    key, u = key[order], samples.projector_uv[order, 0].astype(np.float64)
    points = samples.points[order].astype(np.float64)
    nxt = np.minimum(np.searchsorted(key, key + 1), len(key) - 1)
    a = np.flatnonzero(key[nxt] == key + 1)  # pixel a and its right neighbour b
    b = nxt[a]
    ua, ub = u[a], u[b]
    ok = (np.abs(ub - ua) < max_step_columns) & (np.linalg.norm(points[b] - points[a], axis=1) <= max_gap_mm)
    a, b, ua, ub = a[ok], b[ok], ua[ok], ub[ok]
    lo, hi = np.minimum(ua, ub), np.maximum(ua, ub)
    out = []
    for step in range(int(np.ceil(max_step_columns))):
        c = np.ceil(lo) + step
        sel = (c <= hi) & (hi > lo)
        t = (c - ua)[sel] / (ub - ua)[sel]  # only where u moves: hi > lo
        out.append(points[a[sel]] + t[:, None] * (points[b[sel]] - points[a[sel]]))
    return np.concatenate(out) if out else np.zeros((0, 3))


def cloud_accuracy(session_path: Path, coverage_radius_mm: float = 0.5, max_incidence_deg: float = 75.0) -> list[dict]:
    """One row per view: distance of each cloud point to the true surface, and completeness.

    Clouds are taken to the object frame with the TRUE angle and calibration, so the
    figures measure decode + triangulation alone, not registration. Completeness is
    given twice: over every lit and visible true sample, and over those that both the
    camera and the projector see within ``max_incidence_deg`` of the surface normal
    (at grazing light the white image falls below the decode contrast threshold).
    ``completeness_line_bound`` is the completeness of the points where the columns'
    centres truly lie on every row (:func:`line_centre_points`): what finding every
    line exactly would give, since lit at grazing incidence the lines lie farther
    apart on the surface than twice the coverage radius.
    """
    session = Session(session_path)
    truth = load_truth(session_path)
    mesh = truth.mesh()
    surface = SurfaceDistance(mesh.vertices, mesh.faces)
    tt = truth.calibration.turntable
    assert tt is not None  # the virtual rig always has a turntable
    rows = []
    for view in session.view_indices():
        cloud = read_ply(session.stage_dir("cloud") / f"view-{view:03d}.ply")
        T = object_from_camera(tt.origin_array, tt.axis_array, truth.true_angles_deg[view])
        pts = transform(T, cloud["points"])
        dist, signed = surface(pts)
        row = {"view": view, **distance_summary(dist), "bias_um": float(np.median(signed) * 1e3)}
        samples = truth.views[view]
        assert samples is not None  # truth is written for every rendered view
        true_pts = samples.points.astype(np.float64)
        row["completeness"] = completeness(true_pts, pts, coverage_radius_mm)
        cal = truth.calibration
        pose = cal.projector_from_camera
        camera_centre = transform(T, np.zeros((1, 3)))[0]
        projector_centre = transform(T, (-pose.R_array.T @ pose.t_array)[None])[0]
        normals = samples.normals.astype(np.float64)
        cos_min = np.cos(np.deg2rad(max_incidence_deg))
        facing = (incidence_cosine(true_pts, normals, camera_centre) >= cos_min) & (
            incidence_cosine(true_pts, normals, projector_centre) >= cos_min
        )
        row["completeness_facing"] = completeness(true_pts[facing], pts, coverage_radius_mm)
        row["facing_share"] = float(facing.mean())
        row["completeness_line_bound"] = completeness(
            true_pts, line_centre_points(samples, truth.calibration.camera.width), coverage_radius_mm
        )
        rows.append(row)
    return rows
