"""Triangulating observations whose projector column is not a whole column.

Phase decoding (``phase-gray``: an integer camera pixel, a sub-pixel column) and stripe
edges (``gray-colrow-inv``: columns ``c - 0.5``) give column coordinates that the
per-column tables of ``pipeline.cloud.tables`` cannot take. This is the exact solver of
:func:`pipeline.cloud.triangulate.triangulate_exact` as one compiled pass over the
observations (the same equations, checks and tolerances, scalar per point): the camera
ray by Newton's method on the camera's Brown model (checked by reprojection, as there),
then Newton's method on the projector's model along the ray's epipolar line solves
``u = c``. A point that does not converge within the steps goes back to the numpy solver,
which decides.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from pipeline.jit import kernel
from pipeline.session import Calibration

#: Newton steps on the projector column before a point is handed back.
MAX_STEPS = 8

#: Newton steps on the camera model: tried first, and at most (``triangulate``'s).
CAMERA_STEPS, CAMERA_STEPS_MAX = 2, 20


@lru_cache(maxsize=2)
def _ray_map(K: tuple, dist: tuple, tol: float, width: int, height: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The camera rays of every pixel centre: xn, yn (H, W) float64 and ok (H, W) bool (the
    ray reprojects within ``tol``), cached per camera model like the line tables (about 17
    bytes a pixel)."""
    xn = np.empty((height, width))
    yn = np.empty((height, width))
    ok = np.empty((height, width), dtype=bool)
    _undistort_grid(np.array(K), np.array(dist), tol, xn, yn, ok)
    return xn, yn, ok


def ray_map(calib: Calibration, tol: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    cam = calib.camera
    return _ray_map(
        tuple(map(tuple, cam.K_array.tolist())), tuple(cam.dist_array.tolist()), float(tol), cam.width, cam.height
    )


@kernel
def _undistort_grid(K, dist, tol, xn, yn, ok) -> None:
    h, w = xn.shape
    for j in range(h):
        for i in range(w):
            xn[j, i], yn[j, i], ok[j, i] = _undistort(float(i), float(j), K, dist, tol)


def triangulate_pixels(
    x: np.ndarray,
    y: np.ndarray,
    column: np.ndarray,
    calib: Calibration,
    *,
    tol_px: float = 1e-7,
    max_camera_error_px: float = 1e-6,
    min_angle_deg: float = 2.0,
    max_iterations: int = 12,
    projector_row_margin_px: float = 50.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Points of pixel observations (parameters and returns as ``triangulate``'s).

    x, y : (n,) float64 camera position; column : (n,) float64 column coordinate. The few
    observations the compiled pass cannot settle go to
    :func:`pipeline.cloud.triangulate.triangulate_exact`.
    """
    from pipeline.cloud.triangulate import triangulate_exact

    x = np.ascontiguousarray(x, dtype=np.float64).ravel()
    y = np.ascontiguousarray(y, dtype=np.float64).ravel()
    c = np.ascontiguousarray(column, dtype=np.float64).ravel()
    n = x.size
    points = np.empty((n, 3))
    valid = np.zeros(n, dtype=bool)
    settled = np.zeros(n, dtype=bool)
    if n:
        pose = calib.projector_from_camera
        xn_map, yn_map, ok_map = ray_map(calib, max_camera_error_px)
        _pixel_points(
            xn_map,
            yn_map,
            ok_map,
            calib.camera.K_array,
            calib.camera.dist_array,
            float(max_camera_error_px),
            x,
            y,
            c,
            pose.R_array,
            pose.t_array,
            calib.projector.K_array,
            calib.projector.dist_array,
            float(tol_px),
            math.sin(math.radians(min_angle_deg)),
            min(MAX_STEPS, int(max_iterations)),
            float(projector_row_margin_px),
            float(calib.projector.height),
            points,
            valid,
            settled,
        )
    redo = np.flatnonzero(~settled)
    if redo.size:
        p, v = triangulate_exact(
            x[redo],
            y[redo],
            c[redo],
            calib,
            tol_px=tol_px,
            max_camera_error_px=max_camera_error_px,
            min_angle_deg=min_angle_deg,
            max_iterations=max_iterations,
            projector_row_margin_px=projector_row_margin_px,
        )
        points[redo] = p
        valid[redo] = v
    return points, valid


@kernel
def _pixel_points(
    xn_map,
    yn_map,
    ok_map,
    Kc,
    dc,
    cam_tol,
    x,
    y,
    c,
    R,
    t,
    K,
    dist,
    tol_px,
    sin_min,
    steps,
    row_margin,
    height,
    points,
    valid,
    settled,
) -> None:
    """Per observation: points (n, 3) (NaN where not valid), valid (n,), settled (n,) (False:
    not converged in ``steps``, for the numpy solver). A camera pixel centre takes its ray
    from the map, any other position is undistorted here."""
    k1, k2, p1, p2, k3 = dist[0], dist[1], dist[2], dist[3], dist[4]
    mh, mw = xn_map.shape
    fx, skew, cx = K[0, 0], K[0, 1], K[0, 2]
    fy, cy = K[1, 1], K[1, 2]
    nan = np.nan
    # Warm start: observations come in (row, x) order, so the previous one's solution along its
    # own epipolar line, moved by the column difference, starts the next within ~1e-3 px.
    have_prev = False
    prev_px = prev_c = prev_slope = 0.0
    for i in range(x.size):
        points[i, 0] = nan
        points[i, 1] = nan
        points[i, 2] = nan
        valid[i] = False
        settled[i] = False
        settled[i] = True
        xi, yi = x[i], y[i]
        if math.floor(xi) == xi and math.floor(yi) == yi and xi >= 0 and yi >= 0 and xi < mw and yi < mh:
            xn, yn, cam_ok = xn_map[int(yi), int(xi)], yn_map[int(yi), int(xi)], ok_map[int(yi), int(xi)]
        else:
            xn, yn, cam_ok = _undistort(xi, yi, Kc, dc, cam_tol)
        if not cam_ok:
            continue
        ax = R[0, 0] * xn + R[0, 1] * yn + R[0, 2]
        ay = R[1, 0] * xn + R[1, 1] * yn + R[1, 2]
        az = R[2, 0] * xn + R[2, 1] * yn + R[2, 2]
        l0 = t[1] * az - t[2] * ay
        l1 = t[2] * ax - t[0] * az
        l2 = t[0] * ay - t[1] * ax
        if l1 == 0.0:
            continue
        alpha = -l2 / l1
        beta = -l0 / l1
        ci = c[i]
        px = (ci - cx - skew * alpha) / (fx + skew * beta)
        if have_prev:
            guess = prev_px + (ci - prev_c) / prev_slope
            if abs(guess - px) < 0.05:  # (a neighbour, not a jump to another surface)
                px = guess
        have_prev = False
        # Newton on u(px, alpha + beta px) = c (the numpy solver's model and Jacobian).
        done = False
        res = 0.0
        slope = 0.0
        gx = gy = vrow = 0.0
        for _ in range(steps + 1):
            py = alpha + beta * px
            r2 = px * px + py * py
            radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
            xd = px * radial + 2.0 * p1 * px * py + p2 * (r2 + 2.0 * px * px)
            yd = py * radial + p1 * (r2 + 2.0 * py * py) + 2.0 * p2 * px * py
            dradial = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)
            # Jacobian of (xd, yd) with respect to (px, py).
            jxx = radial + 2.0 * px * px * dradial + 2.0 * p1 * py + 6.0 * p2 * px
            jxy = 2.0 * px * py * dradial + 2.0 * p1 * px + 2.0 * p2 * py
            jyy = radial + 2.0 * py * py * dradial + 6.0 * p1 * py + 2.0 * p2 * px
            gx = fx * jxx + skew * jxy
            gy = fx * jxy + skew * jyy
            res = fx * xd + skew * yd + cx - ci
            vrow = fy * yd + cy
            slope = gx + beta * gy
            if abs(res) <= 1e-2 * tol_px:
                done = True
                break
            if not (slope != 0.0) or not math.isfinite(px):
                break
            px -= res / slope
        if not done:
            settled[i] = False
            continue
        have_prev = slope > 0
        prev_px, prev_c, prev_slope = px, ci, slope
        z = (t[0] - px * t[2]) / (px * az - ax)
        z_proj = z * az + t[2]
        py = alpha + beta * px
        gz = -(gx * px + gy * py)
        g2 = gx * gx + gy * gy + gz * gz
        a2 = ax * ax + ay * ay + az * az
        dot = gx * ax + gy * ay + gz * az
        ok = (
            abs(res) <= tol_px
            and slope > 0
            and z > 0
            and z_proj > 0
            and dot * dot >= sin_min * sin_min * g2 * a2
            and vrow >= -row_margin
            and vrow <= height - 1 + row_margin
        )
        if ok:
            points[i, 0] = z * xn
            points[i, 1] = z * yn
            points[i, 2] = z
            valid[i] = True


@kernel(inline="always")
def _undistort(u, v, K, dist, tol):
    """Ideal normalised coordinates of camera pixel (u, v) and whether they reproject onto it
    within ``tol`` px: ``undistort_normalized``'s Newton steps, CAMERA_STEPS first, up to
    CAMERA_STEPS_MAX where the reprojection is not yet there (``triangulate``'s rule)."""
    k1, k2, p1, p2, k3 = dist[0], dist[1], dist[2], dist[3], dist[4]
    fx, s, cx = K[0, 0], K[0, 1], K[0, 2]
    fy, cy = K[1, 1], K[1, 2]
    yd = (v - cy) / fy
    xd = (u - cx - s * yd) / fx
    x, y = xd, yd
    for step in range(CAMERA_STEPS_MAX):
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        dradial = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)
        fxd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        fyd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        if step >= CAMERA_STEPS:
            # Reprojection check (distorted pixel back onto (u, v)).
            if abs(fx * fxd + s * fyd + cx - u) <= tol and abs(fy * fyd + cy - v) <= tol:
                return x, y, True
        j11 = radial + 2.0 * x * x * dradial + 2.0 * p1 * y + 6.0 * p2 * x
        j12 = 2.0 * x * y * dradial + 2.0 * p1 * x + 2.0 * p2 * y
        j22 = radial + 2.0 * y * y * dradial + 6.0 * p1 * y + 2.0 * p2 * x
        ex, ey = fxd - xd, fyd - yd
        inv_det = 1.0 / (j11 * j22 - j12 * j12)
        x = x - (j22 * ex - j12 * ey) * inv_det
        y = y - (j11 * ey - j12 * ex) * inv_det
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    fxd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    fyd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    ok = abs(fx * fxd + s * fyd + cx - u) <= tol and abs(fy * fyd + cy - v) <= tol
    return x, y, ok
