"""A calibration's report in plain text: per device and per view residuals, what was left out and why."""

from __future__ import annotations

import cv2
import numpy as np


def _k(K: np.ndarray) -> str:
    return f"fx {K[0, 0]:.3f}  fy {K[1, 1]:.3f}  cx {K[0, 2]:.3f}  cy {K[1, 2]:.3f} px"


def _d(d: np.ndarray) -> str:
    return "k1 {:+.5f}  k2 {:+.5f}  p1 {:+.6f}  p2 {:+.6f}  k3 {:+.5f}".format(*np.asarray(d)[:5])


def format_report(result) -> str:
    """The report of a :class:`pipeline.calibrate.solve.CalibrationResult`, as lines of text."""
    cal, st = result.calibration, result.stereo
    used = [r for r in result.views if r.camera_rms is not None]
    lines = [
        f"p3d calibration of {result.session}",
        f"lens model: {result.params.distortion}; {len(result.views)} views, {len(used)} used in the joint fit",
        "",
    ]
    lines += [
        "reprojection RMS (joint camera + projector fit over the views used):",
        f"  camera    {np.sqrt(np.mean(st.view_rms[:, 0] ** 2)):.4f} px   (camera alone, "
        f"{len(result.camera_only.view_rms)} views: {result.camera_only.rms:.4f} px)",
        f"  projector {np.sqrt(np.mean(st.view_rms[:, 1] ** 2)):.4f} px   (projector alone, "
        f"{len(result.projector_only.view_rms)} views: {result.projector_only.rms:.4f} px)",
        "",
    ]
    lines += [
        "camera:    " + _k(cal.camera.K_array),
        "           " + _d(cal.camera.dist_array),
        "projector: " + _k(cal.projector.K_array),
        "           " + _d(cal.projector.dist_array),
    ]
    R, t = cal.projector_from_camera.R_array, cal.projector_from_camera.t_array
    ang = np.degrees(np.linalg.norm(cv2.Rodrigues(R)[0]))
    lines += [
        f"projector from camera: rotation {ang:.3f}°, t = ({t[0]:.3f}, {t[1]:.3f}, {t[2]:.3f}) mm, "
        f"baseline {np.linalg.norm(t):.3f} mm",
        "",
    ]
    for dev, (model, brown) in result.radial.items():
        lines.append(
            f"{dev} one-parameter radial model: centre ({model.x0:.2f}, {model.y0:.2f}) px, f = {model.f:.4e} /px², "
            f"homography RMS {model.rms:.4f} px; stored as Brown with conversion residual "
            f"{brown.rms_px:.4f} px RMS, {brown.max_px:.4f} px max"
        )
    if result.radial:
        lines.append("")
    tt = result.turntable
    if tt is not None:
        a, o = tt.axis_dir, tt.origin
        lines += [
            "turntable (camera frame):",
            f"  axis   ({a[0]:+.6f}, {a[1]:+.6f}, {a[2]:+.6f})",
            f"  origin ({o[0]:.3f}, {o[1]:.3f}, {o[2]:.3f}) mm, where the axis meets the table top",
            f"  model RMS camera {tt.axis.camera_rms:.4f} px, projector {tt.axis.projector_rms:.4f} px; table plane "
            f"RMS {tt.plane.rms_mm:.3f} mm over {tt.plane.points} points, tilt to the axis {tt.plane_tilt_deg:.3f}°",
            "  view   reported turn   recovered turn   difference",
        ]
        for i, rep, rec in zip(tt.views, tt.reported_deg, tt.recovered_deg):
            lines.append(f"  {i:03d}    {rep:+10.3f}°    {rec:+10.3f}°    {rec - rep:+8.3f}°")
        lines.append("")
    lines.append("view  kind            camera px  projector px  status")
    for r in result.views:
        kind = "free" if r.angle_deg is None else f"table {r.angle_deg:+.1f}°"
        c = "-" if r.camera_rms is None else f"{r.camera_rms:.4f}"
        p = "-" if r.projector_rms is None else f"{r.projector_rms:.4f}"
        status = "used" if not r.left_out else "left out: " + "; ".join(r.left_out)
        lines.append(f"{r.name}   {kind:<14}  {c:>9}  {p:>12}  {status}")
    if result.warnings:
        lines += ["", "warnings:"] + [f"  - {w}" for w in result.warnings]
    return "\n".join(lines) + "\n"
