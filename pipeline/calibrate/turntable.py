"""The turntable's axis and origin from board poses captured on the table, and the table plane.

1. **Closed form.** Two views i, j of the board fixed to the table differ by a rotation about
   the axis: ``R_ij = R_j R_iᵀ``, ``t_ij = t_j − R_ij t_i``. The axis direction is the mean of
   the pairs' rotation vectors (sign-aligned), a point c on it the least-squares solution of
   ``(I − R_ij) c = t_ij`` over all pairs.
2. **Refinement.** One model for all views, ``X = Rot(a, θ_i) (R_b P + t_b − c) + c`` (the
   board's pose at θ = 0, the axis a through c, one angle per view, view 0 at 0), fitted by
   least squares to the detected corners in the camera and, where mapped, in the projector:
   the axis then comes from every corner directly rather than from noisy per-view poses.
3. **Table plane.** The lit table top around the board is triangulated from its decoded
   projector coordinates, the points near the dominant height along the axis kept and a plane
   fitted; the origin is where the axis meets it. The axis is oriented away from the table,
   toward the side the camera is on.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.optimize import least_squares

from pipeline.geometry import project, undistort_normalized


@dataclass
class AxisFit:
    """The axis: unit ``axis`` (3,) through ``point`` (3,), camera frame, mm; ``angles_deg``
    (n,) the turn of each view relative to the first; RMS reprojection of the model (px) in
    the camera and the projector."""

    axis: np.ndarray
    point: np.ndarray
    angles_deg: np.ndarray
    camera_rms: float
    projector_rms: float


def axis_closed_form(Rs: list[np.ndarray], ts: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Axis direction (3,) and a point on it (3,) from board poses ``X_c = R_i X_b + t_i``."""
    n = len(Rs)
    if n < 2:
        raise ValueError("the axis needs at least two views on the turntable")
    vecs, rows, rhs = [], [], []
    for i in range(n):
        for j in range(i + 1, n):
            Rij = Rs[j] @ Rs[i].T
            tij = ts[j] - Rij @ ts[i]
            vecs.append(cv2.Rodrigues(Rij)[0].ravel())
            rows.append(np.eye(3) - Rij)
            rhs.append(tij)
    ref = max(vecs, key=np.linalg.norm)
    s = sum(v if v @ ref >= 0 else -v for v in vecs)
    axis = s / np.linalg.norm(s)
    A, b = np.concatenate(rows), np.concatenate(rhs)
    point = np.linalg.lstsq(A, b, rcond=None)[0]
    point -= (point @ axis) * axis  # the component along the axis is free: take the foot from the camera centre
    return axis, point


def _perp_basis(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    e1 = np.cross(a, [1.0, 0, 0] if abs(a[0]) < 0.9 else [0, 1.0, 0])
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(a, e1)


def refine_axis(
    object_points: np.ndarray,
    camera_points: list[np.ndarray],
    projector_points: list[np.ndarray | None],
    Rs: list[np.ndarray],
    ts: list[np.ndarray],
    K_cam,
    dist_cam,
    K_prj,
    dist_prj,
    R_pc,
    t_pc,
) -> AxisFit:
    """Fit the rotating-board model to every corner (camera px and, where given, projector px).

    object_points : (n, 3) mm board frame; camera_points[i] : (n, 2) px; projector_points[i] :
    (n, 2) px or None; Rs, ts : per-view board poses (the start). Returns an :class:`AxisFit`.
    """
    a0, c0 = axis_closed_form(Rs, ts)
    e1, e2 = _perp_basis(a0)
    m = len(Rs)
    ang0 = []
    for i in range(m):
        rv = cv2.Rodrigues(Rs[i] @ Rs[0].T)[0].ravel()
        ang0.append(float(rv @ a0))
    rb0 = cv2.Rodrigues(Rs[0])[0].ravel()
    x0 = np.concatenate([[0.0, 0.0, 0.0, 0.0], ang0[1:], rb0, ts[0]])

    def unpack(x):
        a = a0 + x[0] * e1 + x[1] * e2
        a /= np.linalg.norm(a)
        c = c0 + x[2] * e1 + x[3] * e2
        angles = np.concatenate([[0.0], x[4 : 4 + m - 1]])
        Rb = cv2.Rodrigues(x[3 + m : 6 + m])[0]
        tb = x[6 + m : 9 + m]
        return a, c, angles, Rb, tb

    def corners(x):
        a, c, angles, Rb, tb = unpack(x)
        X0 = object_points @ Rb.T + tb - c
        for i, th in enumerate(angles):
            Ri = cv2.Rodrigues(a * th)[0]
            yield i, X0 @ Ri.T + c

    def residuals(x):
        out = []
        for i, X in corners(x):
            out.append((project(X, K_cam, dist_cam) - camera_points[i]).ravel())
            if projector_points[i] is not None:
                out.append((project(X @ R_pc.T + t_pc, K_prj, dist_prj) - projector_points[i]).ravel())
        return np.concatenate(out)

    sol = least_squares(residuals, x0, method="lm", x_scale="jac")
    a, c, angles, _, _ = unpack(sol.x)
    cam_r, prj_r = [], []
    for i, X in corners(sol.x):
        cam_r.append(project(X, K_cam, dist_cam) - camera_points[i])
        if projector_points[i] is not None:
            prj_r.append(project(X @ R_pc.T + t_pc, K_prj, dist_prj) - projector_points[i])
    rms = lambda r: float(np.sqrt(np.mean(np.sum(np.concatenate(r) ** 2, axis=1)))) if r else float("nan")  # noqa: E731
    return AxisFit(axis=a, point=c, angles_deg=np.rad2deg(angles), camera_rms=rms(cam_r), projector_rms=rms(prj_r))


def triangulate(cam_xy: np.ndarray, prj_uv: np.ndarray, K_cam, dist_cam, K_prj, dist_prj, R_pc, t_pc) -> np.ndarray:
    """Points (n, 3) mm, camera frame, midway between the camera ray of each pixel (n, 2) and the
    projector ray of its decoded (u, v) (n, 2)."""
    xc, yc = undistort_normalized(cam_xy[:, 0], cam_xy[:, 1], K_cam, dist_cam)
    xp, yp = undistort_normalized(prj_uv[:, 0], prj_uv[:, 1], K_prj, dist_prj)
    d1 = np.stack([xc, yc, np.ones_like(xc)], axis=1)
    d2 = np.stack([xp, yp, np.ones_like(xp)], axis=1) @ R_pc  # projector directions in the camera frame
    o2 = -R_pc.T @ t_pc
    # Closest points of o1 + s d1 and o2 + r d2 (o1 = 0).
    a = np.einsum("ij,ij->i", d1, d1)
    b = np.einsum("ij,ij->i", d1, d2)
    c = np.einsum("ij,ij->i", d2, d2)
    d = d1 @ (-o2)
    e = d2 @ (-o2)
    den = a * c - b * b
    s = (b * e - c * d) / den
    r = (a * e - b * d) / den
    return 0.5 * (s[:, None] * d1 + (o2 + r[:, None] * d2))


@dataclass
class PlaneFit:
    """Plane ``normal · X = offset`` (unit normal toward the camera), its RMS (mm) and point count."""

    normal: np.ndarray
    offset: float
    rms_mm: float
    points: int


def fit_table_plane(points: np.ndarray, axis: np.ndarray, band_mm: float = 3.0, iterations: int = 4) -> PlaneFit:
    """The table top among triangulated points (n, 3): the densest height along ``axis``, refined.

    Heights ``axis · X`` are histogrammed at 0.5 mm; the densest bin seeds a band of ``band_mm``,
    a plane is fitted to the band by SVD, and the band is narrowed to 4 × the fit's RMS.
    """
    h = points @ axis
    bins = np.arange(h.min(), h.max() + 0.5, 0.5)
    if len(bins) < 2:
        bins = np.array([h.min() - 0.5, h.max() + 0.5])
    counts, edges = np.histogram(h, bins)
    peak = 0.5 * (edges[np.argmax(counts)] + edges[np.argmax(counts) + 1])
    sel = np.abs(h - peak) <= band_mm
    normal, offset, rms = axis, peak, band_mm
    for _ in range(iterations):
        p = points[sel]
        if len(p) < 3:
            break
        centre = p.mean(axis=0)
        normal = np.linalg.svd(p - centre, full_matrices=False)[2][2]
        if normal @ axis < 0:
            normal = -normal
        offset = float(normal @ centre)
        dist = points @ normal - offset
        rms = float(np.sqrt(np.mean(dist[sel] ** 2)))
        sel = np.abs(dist) <= max(4.0 * rms, 0.05)
    if offset > 0:  # orient the normal toward the camera centre (origin of the frame): normal·0 − offset > 0
        normal, offset = -normal, -offset
    return PlaneFit(normal=normal, offset=offset, rms_mm=rms, points=int(sel.sum()))


def axis_origin(point: np.ndarray, axis: np.ndarray, plane: PlaneFit) -> np.ndarray:
    """Where the axis line meets the plane, (3,) mm."""
    s = (plane.offset - plane.normal @ point) / (plane.normal @ axis)
    return point + s * axis
