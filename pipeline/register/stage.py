"""The register stage: every view's cloud → its camera→object pose (``work/register/poses.json``)."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.cache import write_json_atomic
from pipeline.errors import CalibrationError, SessionError, StageError
from pipeline.formats.ply import read_ply
from pipeline.geometry import turntable_basis
from pipeline.parallel import DEFAULT_THREADS
from pipeline.register.icp import Scan
from pipeline.register.loop import Axis, Registration, register_views
from pipeline.register.params import RegisterParams
from pipeline.register.rigid import invert
from pipeline.register.turntable import initial_poses, turntable_angle_deg
from pipeline.session import Session
from pipeline.stages import StageContext

POSES_FORMAT = "p3d-poses/1"


def reported_angles(session: Session, views: list[int]) -> np.ndarray:
    """(N,) the turntable angle of each view as its view.json reports it, degrees."""
    angles = []
    for v in views:
        angle = session.view_manifest(v).angle_deg
        if angle is None:
            raise SessionError(
                "view has no angle_deg; the register stage needs each view's turntable angle",
                session.view_manifest_path(v),
                "angle_deg",
            )
        angles.append(angle)
    return np.asarray(angles, dtype=np.float64)


def preflight(session: Session, views: list[int]) -> None:
    """The turntable calibration and every view's angle, before anything is computed."""
    if session.calibration.turntable is None:
        raise CalibrationError(
            "has no turntable axis; the register stage needs it for the starting poses and the object frame",
            session.calibration_path,
            "turntable",
        )
    reported_angles(session, views)


def load_scan(path: Path) -> Scan:
    """A view's cloud as a :class:`Scan`; normals are estimated (PCA) where the file has none.

    An empty cloud (nothing in view, nothing lit) gives an empty scan: the view is then
    excluded by :func:`register_views` with its reason, not refused, so the other views are
    still registered. Non-finite coordinates are a damaged file: StageError naming it.
    """
    cloud = read_ply(path)
    points = cloud.get("points")
    if points is None or len(points) == 0:
        return Scan.empty()
    if not np.all(np.isfinite(points)):
        raise StageError("cloud holds non-finite coordinates", path)
    return Scan.build(points, cloud.get("normals"))


def work(ctx: StageContext[RegisterParams]) -> dict[str, Any]:
    session, params = ctx.session, ctx.params
    preflight(session, ctx.views)
    tt = session.calibration.turntable
    assert tt is not None  # preflight refuses a calibration without one
    angles = reported_angles(session, ctx.views)
    # Two threads (one on a single core): reading a cloud and building its kd-tree release the
    # GIL for most of the time.
    with ThreadPoolExecutor(max_workers=DEFAULT_THREADS) as pool:
        scans = list(pool.map(load_scan, [ctx.input("cloud", "cloud", v) for v in ctx.views]))
    poses = initial_poses(tt.origin_array, tt.axis_array, angles)
    # In the object frame the calibrated axis is z through the origin (session format, Frames).
    reg = register_views(scans, poses, params, angles, Axis(np.zeros(3), np.array([0.0, 0.0, 1.0])))
    document = poses_document(reg, ctx.views, angles, tt.origin_array, tt.axis_array, params)
    write_json_atomic(ctx.output("poses"), document)
    excluded = [d for d in document["views"] if d["excluded"]]
    rms = [d["residual_rms_mm"] for d in document["views"] if d["residual_rms_mm"] is not None]
    return {
        "registered": len(ctx.views) - len(excluded),
        "excluded": [d["index"] for d in excluded],
        "excluded_reasons": {f"{d['index']:03d}": d["reason"] for d in excluded},
        "warnings": [f"view {d['index']:03d} excluded: {d['reason']}" for d in excluded],
        "max_residual_rms_mm": round(max(rms), 5) if rms else None,
        "loop_misclosure_deg": document["loop"].get("misclosure_deg"),
        "steps": reg.steps,
        "seconds": {k: round(v, 3) for k, v in reg.seconds.items()},
    }


def _num(x: float | None, digits: int = 9) -> float | None:
    """A JSON-safe float (None for NaN), rounded to keep the file readable."""
    if x is None or not np.isfinite(x):
        return None
    return round(float(x), digits)


def poses_document(
    reg: Registration,
    views: list[int],
    reported: np.ndarray,
    origin: np.ndarray,
    axis: np.ndarray,
    params: RegisterParams,
) -> dict[str, Any]:
    """The content of ``poses.json`` (see ``docs/register.md``)."""
    M = turntable_basis(origin, axis)
    rows = []
    for k, v in enumerate(views):
        ok = bool(reg.registered[k])
        if not ok:
            refined = None
        elif reg.thetas_deg is not None:
            refined = float(reg.thetas_deg[k])
        else:
            # Free mode: the turn about the calibrated axis that best explains the pose.
            refined = turntable_angle_deg(reg.poses[k], M)
            refined += 360.0 * round((reported[k] - refined) / 360.0)
        rows.append(
            {
                "index": v,
                # No pose is invented for an excluded view: nothing downstream may place it.
                "matrix": [[float(x) for x in row] for row in reg.poses[k]] if ok else None,
                "angle_reported_deg": float(reported[k]),
                "angle_refined_deg": _num(refined),
                "angle_correction_deg": _num(refined - reported[k]) if refined is not None else None,
                "residual_rms_mm": _num(reg.residual_rms_mm[k]) if ok else None,
                "overlap": _num(reg.overlap[k], 6) if ok else None,
                "status": "registered" if ok else "excluded",
                "excluded": not ok,
                "reason": reg.reasons[k],
            }
        )
    return {
        "format": POSES_FORMAT,
        "frame": "object",
        "units": "mm",
        "mode": params.mode,
        "method": params.method,
        "reference_view": next((v for k, v in enumerate(views) if reg.registered[k]), views[0]),
        "views": rows,
        "axis": axis_document(reg, views, origin, axis),
        "loop": {k: (_num(v) if isinstance(v, float) else v) for k, v in reg.loop.items()},
        "pairs": [
            {
                "views": [views[p.i], views[p.j]],
                "accepted": p.accepted,
                "overlap": _num(p.overlap, 6),
                "rms_mm": _num(p.rms_mm),
                "angle_correction_deg": _num(p.angle_correction_deg),
                "search_offset_deg": _num(p.search_offset_deg),
            }
            for p in reg.pairs
        ],
        "steps": reg.steps,
    }


def axis_document(reg: Registration, views: list[int], origin: np.ndarray, axis: np.ndarray) -> dict[str, Any]:
    """The refined turntable axis in camera coordinates, like calibration.json's ``turntable``.

    ``origin`` is where the refined axis meets the calibrated table plane (z = 0 of the
    object frame); tilt and shift compare it with the calibration.
    """
    calibrated = {"origin": [float(x) for x in origin], "axis": [float(x) for x in axis]}
    if reg.axis is None:
        return {"refined": False, "calibrated": calibrated}
    c, d = reg.axis.point, reg.axis.direction
    on_table = c - (c[2] / d[2]) * d if abs(d[2]) > 1e-9 else c
    # View 000's pose defines the object frame and is never moved, excluded or not.
    to_camera = invert(reg.poses[0])
    return {
        "refined": True,
        "origin": [float(x) for x in to_camera[:3, :3] @ on_table + to_camera[:3, 3]],
        "axis": [float(x) for x in to_camera[:3, :3] @ d],
        "tilt_deg": _num(float(np.degrees(np.arccos(np.clip(d[2], -1.0, 1.0))))),
        "shift_mm": _num(float(np.linalg.norm(on_table[:2]))),
        "calibrated": calibrated,
    }
