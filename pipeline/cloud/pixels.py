"""Triangulating pixel observations: an integer camera pixel with a sub-pixel projector column.

Phase decoding (``phase-gray``) gives every camera pixel a column coordinate that is not a
whole column, which the per-column tables of ``pipeline.cloud.tables`` cannot take. This
is the exact solver of :func:`pipeline.cloud.triangulate.triangulate_exact` as one compiled
pass over the observations (the same equations, checks and tolerances, scalar per point):
the camera ray of each pixel comes from a per-calibration map of the undistorted pixel
grid (built once with the exact solver's own undistortion and reprojection check), then
Newton's method on the projector's Brown model along the ray's epipolar line solves
``u = c``. A point that does not converge within the steps goes back to the numpy solver,
which decides.
"""

from __future__ import annotations

import json
import math
from functools import lru_cache

import numpy as np

from pipeline.jit import kernel
from pipeline.session import Calibration

#: Newton steps on the projector column before a point is handed back.
MAX_STEPS = 8


class _CameraMap:
    """Undistorted normalised coordinates of every camera pixel centre.

    xn, yn : (H, W) float64; ok : (H, W) bool, the pixel reprojects within the tolerance.
    """

    def __init__(self, xn, yn, ok):
        self.xn, self.yn, self.ok = xn, yn, ok


@lru_cache(maxsize=2)
def _camera_map(key: str, max_camera_error_px: float) -> _CameraMap:
    from pipeline.cloud.triangulate import _Rig, _undistort_camera

    calib = Calibration.model_validate(json.loads(key))
    w, h = calib.camera.width, calib.camera.height
    j, i = np.mgrid[0:h, 0:w].astype(np.float64)
    xn, yn, ok = _undistort_camera(i.ravel(), j.ravel(), _Rig(calib), max_camera_error_px)
    return _CameraMap(xn.reshape(h, w), yn.reshape(h, w), ok.reshape(h, w))


def camera_map(calib: Calibration, max_camera_error_px: float) -> _CameraMap:
    """The (cached) pixel-grid rays of ``calib``'s camera."""
    return _camera_map(json.dumps(calib.model_dump(mode="json"), sort_keys=True), float(max_camera_error_px))


def triangulate_pixels(x: np.ndarray, y: np.ndarray, column: np.ndarray, calib: Calibration, *,
                       tol_px: float = 1e-7, max_camera_error_px: float = 1e-6, min_angle_deg: float = 2.0,
                       max_iterations: int = 12, projector_row_margin_px: float = 50.0
                       ) -> tuple[np.ndarray, np.ndarray]:
    """Points of pixel observations (parameters and returns as ``triangulate``'s).

    x, y : (n,) float64 integer-valued camera pixel inside the image; column : (n,) float64.
    Observations off the pixel grid, and the few the compiled pass cannot settle, go to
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
        cam = camera_map(calib, max_camera_error_px)
        pose = calib.projector_from_camera
        _pixel_points(cam.xn, cam.yn, cam.ok, x, y, c, pose.R_array, pose.t_array, calib.projector.K_array,
                      calib.projector.dist_array, float(tol_px), math.sin(math.radians(min_angle_deg)),
                      min(MAX_STEPS, int(max_iterations)), float(projector_row_margin_px),
                      float(calib.projector.height), points, valid, settled)
    redo = np.flatnonzero(~settled)
    if redo.size:
        p, v = triangulate_exact(x[redo], y[redo], c[redo], calib, tol_px=tol_px,
                                 max_camera_error_px=max_camera_error_px, min_angle_deg=min_angle_deg,
                                 max_iterations=max_iterations, projector_row_margin_px=projector_row_margin_px)
        points[redo] = p
        valid[redo] = v
    return points, valid


@kernel
def _pixel_points(xn_map, yn_map, ok_map, x, y, c, R, t, K, dist, tol_px, sin_min, steps, row_margin, height,
                  points, valid, settled) -> None:
    """Per observation: points (n, 3) (NaN where not valid), valid (n,), settled (n,) (False:
    off the grid or not converged in ``steps``, for the numpy solver)."""
    h, w = xn_map.shape
    k1, k2, p1, p2, k3 = dist[0], dist[1], dist[2], dist[3], dist[4]
    fx, skew, cx = K[0, 0], K[0, 1], K[0, 2]
    fy, cy = K[1, 1], K[1, 2]
    nan = np.nan
    for i in range(x.size):
        points[i, 0] = nan
        points[i, 1] = nan
        points[i, 2] = nan
        valid[i] = False
        settled[i] = False
        xi, yi = x[i], y[i]
        if not (math.floor(xi) == xi and math.floor(yi) == yi and xi >= 0 and yi >= 0 and xi < w and yi < h):
            continue
        row, col = int(yi), int(xi)
        settled[i] = True
        if not ok_map[row, col]:
            continue
        xn, yn = xn_map[row, col], yn_map[row, col]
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
        z = (t[0] - px * t[2]) / (px * az - ax)
        z_proj = z * az + t[2]
        py = alpha + beta * px
        gz = -(gx * px + gy * py)
        g2 = gx * gx + gy * gy + gz * gz
        a2 = ax * ax + ay * ay + az * az
        dot = gx * ax + gy * ay + gz * az
        ok = (abs(res) <= tol_px and slope > 0 and z > 0 and z_proj > 0
              and dot * dot >= sin_min * sin_min * g2 * a2
              and vrow >= -row_margin and vrow <= height - 1 + row_margin)
        if ok:
            points[i, 0] = z * xn
            points[i, 1] = z * yn
            points[i, 2] = z
            valid[i] = True
