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
from typing import NamedTuple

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


#: Depths sampled along each pixel's ray across the working volume's height (the two ends
#: included) to check that the projector column changes monotonically there.
VOLUME_SAMPLES = 9
#: Camera pixels between the nodes of the volume-column grid (bilinear in between).
VOLUME_STEP = 8
#: Columns beyond a pixel's volume range an observation must lie to be dropped unsolved, on
#: top of four times the grid's interpolation error measured at its cells' centres.
VOLUME_MARGIN_COLUMNS = 0.25


class VolumeColumns(NamedTuple):
    """Per camera pixel, the projector columns at which its ray meets the working volume's
    bottom and top planes, on a grid of nodes ``step`` pixels apart (bilinear in between):
    bottom, top (ny, nx) float64 and direction (ny, nx) float64 (+1 or -1: the way the column
    goes from the bottom up), NaN where not certified (:func:`_volume_grid`);
    margin_bottom, margin_top : columns an observation must lie beyond each to be dropped."""

    bottom: np.ndarray
    top: np.ndarray
    direction: np.ndarray
    step: float
    margin_bottom: float
    margin_top: float


@lru_cache(maxsize=2)
def _volume_columns(
    K: tuple, dist: tuple, tol: float, width: int, height: int, pose: tuple, projector: tuple, volume: tuple
) -> VolumeColumns:
    """:class:`VolumeColumns` of one calibration and volume (cached like the ray map)."""
    step = VOLUME_STEP
    nx, ny = (width - 1) // step + 2, (height - 1) // step + 2
    args = (
        np.array(K),
        np.array(dist),
        tol,
        np.array(pose[0]),
        np.array(pose[1]),
        np.array(projector[0]),
        np.array(projector[1]),
        float(projector[2]),
        np.array(volume[0]),
        np.array(volume[1]),
        volume[2],
        volume[3],
    )
    bottom, top, direction = np.empty((ny, nx)), np.empty((ny, nx)), np.empty((ny, nx))
    _volume_grid(*args, 0.0, float(step), bottom, top, direction)
    # The interpolation's error where it is largest for a smooth function, the cells' centres.
    mid_bottom, mid_top = np.empty((ny - 1, nx - 1)), np.empty((ny - 1, nx - 1))
    _volume_grid(*args, 0.5 * step, float(step), mid_bottom, mid_top, np.empty((ny - 1, nx - 1)))
    margins = []
    for grid, mid in ((bottom, mid_bottom), (top, mid_top)):
        bilinear = 0.25 * (grid[:-1, :-1] + grid[1:, :-1] + grid[:-1, 1:] + grid[1:, 1:])
        diff = np.abs(bilinear - mid)
        error = float(np.nanmax(diff)) if np.isfinite(diff).any() else 0.0
        margins.append(VOLUME_MARGIN_COLUMNS + 4.0 * error)
    return VolumeColumns(bottom, top, direction, float(step), *margins)


def volume_columns(calib: Calibration, tol: float, cylinder) -> VolumeColumns | None:
    """The columns of ``cylinder``'s bottom and top per camera pixel (:class:`VolumeColumns`),
    or None when the cylinder has no finite top or bottom.

    Along one pixel's ray the projector column of the point at depth z changes monotonically
    wherever the samples say so, and the height above the table is linear in z: a column
    beyond the bottom's (away from the top's) gives a point below the volume, beyond the top's
    one above it, whatever the solver would find. The phase-shift sets light the table as much
    as the object (about 40 % of a view's pixels): those are dropped before the solver.
    """
    if not (np.isfinite(cylinder.z_min) and np.isfinite(cylinder.z_max)):
        return None
    cam, proj, pose = calib.camera, calib.projector, calib.projector_from_camera

    def tup(a: np.ndarray) -> tuple:
        return tuple(map(tuple, a.tolist())) if a.ndim == 2 else tuple(a.tolist())

    return _volume_columns(
        tup(cam.K_array),
        tup(cam.dist_array),
        float(tol),
        cam.width,
        cam.height,
        (tup(pose.R_array), tup(pose.t_array)),
        (tup(proj.K_array), tup(proj.dist_array), proj.width),
        (tup(cylinder.origin), tup(cylinder.axis), float(cylinder.z_min), float(cylinder.z_max)),
    )


@kernel
def _volume_grid(
    Kc, dc, tol, R, t, K, dist, columns, origin, axis, z_min, z_max, offset, step, bottom, top, direction
) -> None:  # pragma: no cover - compiled
    """Columns of the volume's bottom and top planes for the pixels (offset + step i, offset +
    step j) into bottom, top (ny, nx), and the direction the column goes from the bottom up.

    Certified from VOLUME_SAMPLES depths between the planes: the bottom (and the direction)
    where the column moves strictly one way from the bottom until it leaves the projector's
    columns (widened by a twentieth) and then stays out on that side; the top only where it
    moves one way all along. NaN where not certified (or the ray is not usable).
    """
    ny, nx = bottom.shape
    k1, k2, p1, p2, k3 = dist[0], dist[1], dist[2], dist[3], dist[4]
    oa = origin[0] * axis[0] + origin[1] * axis[1] + origin[2] * axis[2]
    samples = VOLUME_SAMPLES
    lo, hi = -0.05 * columns, 1.05 * columns
    for j in range(ny):
        for i in range(nx):
            bottom[j, i] = np.nan
            top[j, i] = np.nan
            direction[j, i] = np.nan
            dx, dy, ok = _undistort(offset + step * i, offset + step * j, Kc, dc, tol)
            if not ok:
                continue
            da = dx * axis[0] + dy * axis[1] + axis[2]  # height per unit of depth
            if da == 0.0:
                continue
            z_b = (z_min + oa) / da
            z_t = (z_max + oa) / da
            if not (z_b > 0 and z_t > 0):
                continue
            first = last = 0.0
            sign = 0.0
            monotonic = True  # so far
            left = False  # the column has left the projector's on the side it moves to
            certified = True  # the bottom
            for k in range(samples):
                z = z_b + (z_t - z_b) * k / (samples - 1)
                X0, X1 = z * dx, z * dy
                q0 = R[0, 0] * X0 + R[0, 1] * X1 + R[0, 2] * z + t[0]
                q1 = R[1, 0] * X0 + R[1, 1] * X1 + R[1, 2] * z + t[1]
                q2 = R[2, 0] * X0 + R[2, 1] * X1 + R[2, 2] * z + t[2]
                if not q2 > 0:
                    monotonic = False
                    certified = left
                    break
                px, py = q0 / q2, q1 / q2
                r2 = px * px + py * py
                radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
                xd = px * radial + 2.0 * p1 * px * py + p2 * (r2 + 2.0 * px * px)
                yd = py * radial + p1 * (r2 + 2.0 * py * py) + 2.0 * p2 * px * py
                u = K[0, 0] * xd + K[0, 1] * yd + K[0, 2]
                if k == 0:
                    first = u
                else:
                    if k == 1:
                        sign = 1.0 if u > last else -1.0
                    if monotonic and not (u - last) * sign > 0:
                        monotonic = False
                        if not left:
                            certified = False
                            break
                    if left and not ((u > hi) if sign > 0 else (u < lo)):
                        certified = False  # back toward the projector's columns
                        break
                    if (u > hi) if sign > 0 else (u < lo):
                        left = left or monotonic
                last = u
            if certified:
                bottom[j, i] = first
                direction[j, i] = sign
                if monotonic:
                    top[j, i] = last


@kernel(inline="always")
def _bilinear(grid, i, j, fx, fy):  # pragma: no cover - compiled
    return (grid[j, i] * (1 - fx) + grid[j, i + 1] * fx) * (1 - fy) + (
        grid[j + 1, i] * (1 - fx) + grid[j + 1, i + 1] * fx
    ) * fy


@kernel(inline="always")
def _outside_volume(bottom, top, direction, step, margin_bottom, margin_top, xi, yi, ci):  # pragma: no cover
    """0, or 1 / 2 when column ci at pixel (xi, yi) certainly gives a point below / above the
    volume (:class:`VolumeColumns` bilinear at the pixel; all four nodes certified)."""
    gx, gy = xi / step, yi / step
    i, j = int(gx), int(gy)
    fx, fy = gx - i, gy - j
    up = _bilinear(direction, i, j, fx, fy)
    if not abs(up) == 1.0:  # NaN, or the nodes disagree
        return 0
    ub = _bilinear(bottom, i, j, fx, fy)
    if (ci - ub) * up < -margin_bottom:  # NaN compares False
        return 1
    ut = _bilinear(top, i, j, fx, fy)
    if (ci - ut) * up > margin_top:
        return 2
    return 0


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
    volume=None,
    outside: np.ndarray | None = None,
    points: np.ndarray | None = None,
    valid: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Points of pixel observations (parameters and returns as ``triangulate``'s).

    x, y : (n,) float64 camera position; column : (n,) float64 column coordinate. The few
    observations the compiled pass cannot settle go to
    :func:`pipeline.cloud.triangulate.triangulate_exact`.
    volume, outside : a :class:`pipeline.cloud.volume.Cylinder` and (n,) uint8 out: the
    observations on the pixel grid whose column certainly puts them below (1) or above (2)
    the cylinder (:func:`volume_columns`) are not solved (NaN, not valid) and marked there;
    0 elsewhere. The points of the others are the same either way (to the solver's
    convergence: a dropped neighbour does not warm-start the next).
    points, valid : (n, 3) float64 and (n,) bool, C-contiguous, to write the results into
    (and return) instead of new arrays.
    """
    from pipeline.cloud.triangulate import triangulate_exact

    x = np.ascontiguousarray(x, dtype=np.float64).ravel()
    y = np.ascontiguousarray(y, dtype=np.float64).ravel()
    c = np.ascontiguousarray(column, dtype=np.float64).ravel()
    n = x.size
    points = np.empty((n, 3)) if points is None else points
    valid = np.zeros(n, dtype=bool) if valid is None else valid
    settled = np.zeros(n, dtype=bool)
    columns = volume_columns(calib, max_camera_error_px, volume) if volume is not None and n else None
    if outside is None:
        outside = np.zeros(n, np.uint8)
    if n:
        pose = calib.projector_from_camera
        xn_map, yn_map, ok_map = ray_map(calib, max_camera_error_px)
        empty = np.full((1, 1), np.nan)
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
            *(columns if columns is not None else (empty, empty, empty, 1.0, 0.0, 0.0)),
            columns is not None,
            points,
            valid,
            settled,
            outside,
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
    vol_bottom,
    vol_top,
    vol_direction,
    vol_step,
    vol_margin_bottom,
    vol_margin_top,
    use_volume,
    points,
    valid,
    settled,
    outside,
) -> None:
    """Per observation: points (n, 3) (NaN where not valid), valid (n,), settled (n,) (False:
    not converged in ``steps``, for the numpy solver), outside (n,) (1 / 2: a pixel centre whose
    column puts it below / above the volume, :class:`VolumeColumns`, when ``use_volume``). A
    camera pixel centre takes its ray from the map, any other position is undistorted here."""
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
        outside[i] = 0
        if math.floor(xi) == xi and math.floor(yi) == yi and xi >= 0 and yi >= 0 and xi < mw and yi < mh:
            if use_volume:
                side = _outside_volume(
                    vol_bottom, vol_top, vol_direction, vol_step, vol_margin_bottom, vol_margin_top, xi, yi, c[i]
                )
                if side:
                    outside[i] = side
                    have_prev = False
                    continue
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
