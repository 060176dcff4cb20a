"""How far a virtual-rig session's results lie from its ground truth (``<session>.truth/``).

Only sessions captured with ``--rig sim`` have a truth. The report does not know where it
comes from: it is given a :class:`GroundTruth` (the virtual rig's reader,
``capture.sim.truth.find_truth``, is passed in by ``p3d report``), or None. Distances are to the true bust mesh (``pipeline.metrics.SurfaceDistance``),
on a fixed random sample of each cloud (``sample`` points) so a full-resolution report
stays quick; the sample size is stated on the page.

Frames: the per-view figures place each view with the TRUE angle and turntable (they
measure decode + cloud alone, as ``bench/accuracy.py``). The merged clouds (fused,
simplified, mesh) are in the registered object frame, which is view 000's turntable
pose under the session's calibration; it is mapped onto the true object frame through
view 000 (``A = T_true(000) · T_registered(000)⁻¹``), so their figures include the
registration's error relative to view 000.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Protocol, Sequence

import numpy as np

from pipeline.geometry import object_from_camera, transform
from pipeline.metrics import SurfaceDistance, completeness, distance_summary
from pipeline.report_html.viewer.scene import subsample
from pipeline.session import Calibration

#: Points per cloud whose distance to the truth is measured.
SAMPLE = 50_000
#: Meshes with at most this many vertices get every vertex's error (the viewer colours them).
MESH_ERROR_MAX = 300_000


class TruthSamples(Protocol):
    """One view's true surface points: points (n, 3), object frame, mm."""

    points: np.ndarray


class TrueMesh(Protocol):
    """The true object's surface: vertices (n, 3) mm, faces (m, 3) vertex indices."""

    vertices: Any
    faces: Any


class GroundTruth(Protocol):
    """What the report compares with: the true angles and calibration, each view's true
    samples (None where missing) and the true surface. ``capture.sim.truth.SimTruth`` is one."""

    true_angles_deg: np.ndarray
    reported_angles_deg: np.ndarray
    calibration: Calibration

    @property
    def views(self) -> Sequence[TruthSamples | None]: ...

    def mesh(self) -> TrueMesh: ...


@dataclass
class TruthReport:
    """Accuracy against the truth.

    views : per view distance summary (µm), bias_um, completeness.
    registration : per view the true, reported and refined angle (deg), the refined
        angle's error and the RMS displacement (µm) of the view's points between the
        registered and the true pose, relative to view 000.
    merged : "fused" / "simplified" / "mesh" → distance summary (µm).
    simplified_error_mm : (n,) signed distance of every simplified point, mm (the error map).
    error_limit_um : the colour scale's end, µm (95th percentile of |error|, rounded up).
    """

    sample: int
    views: list[dict[str, Any]] = field(default_factory=list)
    registration: list[dict[str, Any]] = field(default_factory=list)
    merged: dict[str, dict[str, Any]] = field(default_factory=dict)
    simplified_error_mm: np.ndarray | None = None
    mesh_error_mm: np.ndarray | None = None
    error_limit_um: float = 50.0


def nice_ceiling(value: float) -> float:
    """The smallest of 1, 2, 2.5, 5 × 10^k at or above ``value``."""
    if not math.isfinite(value) or value <= 0:
        return 1.0
    k = 10 ** math.floor(math.log10(value))
    return next(m * k for m in (1, 2, 2.5, 5, 10) if m * k >= value - 1e-12)


def truth_report(
    truth: GroundTruth,
    clouds: dict[int, dict[str, np.ndarray]],
    matrices: dict[int, np.ndarray],
    merged: dict[str, np.ndarray],
    sample: int = SAMPLE,
) -> TruthReport:
    """Compare a session's results with its ground truth.

    clouds : view → read_ply dict (camera frame). matrices : registered view → (4, 4).
    merged : "fused" / "simplified" / "mesh" → (n, 3) object-frame points (mesh: vertices).
    """
    mesh = truth.mesh()
    surface = SurfaceDistance(np.asarray(mesh.vertices), np.asarray(mesh.faces))
    tt = truth.calibration.turntable
    if tt is None:
        raise ValueError("the ground truth's calibration has no turntable: the true poses are unknown")
    true_T = {
        v: object_from_camera(tt.origin_array, tt.axis_array, truth.true_angles_deg[v])
        for v in clouds
        if v < len(truth.true_angles_deg)
    }
    out = TruthReport(sample=sample)

    for v in sorted(true_T):
        p = clouds[v]["points"]
        if len(p) == 0:
            continue
        pts = transform(true_T[v], p[subsample(len(p), sample, seed=v)])
        dist, signed = surface(pts)
        row = {"view": v, **distance_summary(dist), "bias_um": float(np.median(signed) * 1e3)}
        samples = truth.views[v] if v < len(truth.views) else None
        if samples is not None and len(samples.points):
            tp = samples.points.astype(np.float64)
            row["completeness"] = completeness(tp[subsample(len(tp), sample, seed=v + 100)], transform(true_T[v], p))
        out.views.append(row)

    align = None
    if 0 in matrices and 0 in true_T:
        align = true_T[0] @ np.linalg.inv(matrices[0])
        for v in sorted(matrices):
            if v not in true_T or v not in clouds or len(clouds[v]["points"]) == 0:
                continue
            p = clouds[v]["points"][subsample(len(clouds[v]["points"]), 5000, seed=v)]
            moved = transform(align @ matrices[v], p) - transform(true_T[v], p)
            out.registration.append(
                {
                    "view": v,
                    "true_deg": float(truth.true_angles_deg[v]),
                    "reported_deg": float(truth.reported_angles_deg[v]),
                    "displacement_um": float(np.sqrt(np.mean(np.sum(moved**2, axis=1))) * 1e3),
                }
            )

    if align is not None:
        for name, points in merged.items():
            if points is None or len(points) == 0:
                continue
            if name == "simplified" or (name == "mesh" and len(points) <= MESH_ERROR_MAX):
                # Every point: the error map and the viewer colour them all.
                _, signed = surface(transform(align, points))
                key = "simplified_error_mm" if name == "simplified" else "mesh_error_mm"
                setattr(out, key, signed)
                out.merged[name] = {**distance_summary(signed), "bias_um": float(np.median(signed) * 1e3)}
            else:
                idx = subsample(len(points), sample, seed=11)
                _, signed = surface(transform(align, points[idx]))
                out.merged[name] = {**distance_summary(signed), "bias_um": float(np.median(signed) * 1e3)}
        errors = out.simplified_error_mm if out.simplified_error_mm is not None else out.mesh_error_mm
        if errors is not None and len(errors):
            out.error_limit_um = nice_ceiling(float(np.percentile(np.abs(errors), 95) * 1e3))
    return out
