"""Ray / projector-column triangulation under the full lens models.

A decoded observation says: camera pixel ``(x, y)`` sees projector column ``c``. The
undistorted camera position ``(xn, yn)`` gives the ray ``X(z) = z · (xn, yn, 1)``
(camera frame, ``z`` the depth in mm). Projector column ``c`` is the set of points whose
*distorted* projection has ``u = c``; with lens distortion that set is a curved surface,
not a plane, so a ray/plane intersection is only the starting guess.

Seen from the projector, the ray lies on one epipolar line of the projector's ideal
(undistorted) normalised plane, ``py = alpha + beta · px``. Along that line the distorted
``u`` is a smooth polynomial of ``px`` alone, so ``u(px) = c`` is solved by Newton's
method on the exact Brown model (two steps take a 5 px distortion to ~1e-10 px; the few
points that need more get more), and ``px`` is mapped back to the depth ``z``.

Everything is vectorised; large inputs are processed in blocks that fit the CPU cache,
which is ~3x faster than whole-array numpy for these long chains of small operations.
"""

from __future__ import annotations

import numpy as np

from pipeline.geometry import distort_normalized, undistort_normalized
from pipeline.session import Calibration

#: Points per block: 32k float64 arrays (256 KiB) keep the temporaries in L2.
BLOCK = 32768

#: Newton steps of the camera undistortion tried first: from the distorted position they
#: reach ~1e-12 (normalised) for realistic lenses. Pixels whose reprojection shows they
#: need more are redone with :data:`CAMERA_ITERATIONS_MAX`.
CAMERA_ITERATIONS = 2
CAMERA_ITERATIONS_MAX = 20

#: Newton steps on the projector column done for every point before checking.
PROJECTOR_ITERATIONS = 2


def triangulate(x: np.ndarray, y: np.ndarray, column: np.ndarray, calib: Calibration, *,
                tol_px: float = 1e-7, max_camera_error_px: float = 1e-6,
                min_angle_deg: float = 2.0, max_iterations: int = 12,
                projector_row_margin_px: float = 50.0) -> tuple[np.ndarray, np.ndarray]:
    """Intersect camera rays with projector column surfaces.

    Parameters
    ----------
    x : (n,) float64, camera column, sub-pixel (pixel centres at integers).
    y : (n,) float64, camera row.
    column : (n,) int or float, projector column ``c`` (its centre at ``u = c``); floats
        are accepted (an exact continuous ``u``).
    calib : the rig calibration (camera, projector, projector_from_camera).
    tol_px : a point is converged when ``|u(X) - c|`` is at most this, projector pixels.
    max_camera_error_px : reprojecting the ray into the camera must give back ``(x, y)``
        within this, camera pixels (guards the inversion of the camera's lens model).
    min_angle_deg : the camera ray must cross the column surface at least at this angle;
        below it the depth is ill-conditioned.
    max_iterations : Newton steps at most on the projector column.
    projector_row_margin_px : the solution's projector row must lie inside the projector
        image widened by this margin: the projector cannot have lit a point outside it,
        and far outside the Brown polynomial folds over and gives spurious roots.

    Returns
    -------
    points : (n, 3) float64, mm, camera frame; NaN where not valid.
    valid : (n,) bool; False where the ray is nearly parallel to the column surface,
        the point is behind the camera or the projector, or a solve did not converge.
    """
    x = np.asarray(x, dtype=np.float64).ravel()
    y = np.asarray(y, dtype=np.float64).ravel()
    c = np.asarray(column, dtype=np.float64).ravel()
    if not (x.shape == y.shape == c.shape):
        raise ValueError(f"x, y and column must have one length, got {x.size}, {y.size}, {c.size}")
    rig = _Rig(calib)
    opts = dict(tol_px=tol_px, max_camera_error_px=max_camera_error_px,
                sin_min=np.sin(np.deg2rad(min_angle_deg)), max_iterations=max_iterations,
                row_margin=projector_row_margin_px)
    n = x.size
    points = np.empty((n, 3))
    valid = np.empty(n, dtype=bool)
    for start in range(0, n, BLOCK):
        sl = slice(start, min(start + BLOCK, n))
        _triangulate_block(x[sl], y[sl], c[sl], rig, points[sl], valid[sl], **opts)
    return points, valid


class _Rig:
    """The calibration as plain float arrays, read once per call."""

    def __init__(self, calib: Calibration):
        pose = calib.projector_from_camera
        self.Kc, self.dc = calib.camera.K_array, calib.camera.dist_array
        self.Kp, self.dp = calib.projector.K_array, calib.projector.dist_array
        self.R, self.t = pose.R_array, pose.t_array
        self.proj_height = calib.projector.height


def _triangulate_block(x, y, c, rig: _Rig, points, valid, *, tol_px, max_camera_error_px,
                       sin_min, max_iterations, row_margin) -> None:
    """:func:`triangulate` on one block; writes ``points`` (m, 3) and ``valid`` (m,)."""
    xn, yn, cam_ok = _undistort_camera(x, y, rig, max_camera_error_px)
    R, t = rig.R, rig.t
    # Ray direction D = (xn, yn, 1) in the projector frame: A = R D (not unit).
    ax = R[0, 0] * xn + R[0, 1] * yn + R[0, 2]
    ay = R[1, 0] * xn + R[1, 1] * yn + R[1, 2]
    az = R[2, 0] * xn + R[2, 1] * yn + R[2, 2]
    # The ray's epipolar line l = t x A: its points (px, py, 1) satisfy l0 px + l1 py + l2 = 0,
    # i.e. py = alpha + beta px. l1 ~ 0 means the line runs along the columns (the ray lies
    # in a column surface); the angle test below rejects those.
    l0 = t[1] * az - t[2] * ay
    l1 = t[2] * ax - t[0] * az
    l2 = t[0] * ay - t[1] * ax
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        alpha = -l2 / l1
        beta = -l0 / l1
        px, sol = _solve_column(alpha, beta, c, rig.Kp, rig.dp, tol_px, max_iterations)
        # Depth from px (z a_z + t_z) = z a_x + t_x, then the point z (xn, yn, 1).
        z = (t[0] - px * t[2]) / (px * az - ax)
        z_proj = z * az + t[2]
        # Angle between the ray and the column surface, whose normal is grad u: in the
        # projector frame (gx, gy, -(gx px + gy py)) / z_proj.
        gz = -(sol.gx * px + sol.gy * (alpha + beta * px))
        g2 = sol.gx * sol.gx + sol.gy * sol.gy + gz * gz
        a2 = ax * ax + ay * ay + az * az
        dot = sol.gx * ax + sol.gy * ay + gz * az
        ok = (cam_ok & (np.abs(sol.residual) <= tol_px) & (sol.slope > 0) & (z > 0) & (z_proj > 0)
              & (dot * dot >= sin_min * sin_min * g2 * a2)
              & (sol.v >= -row_margin) & (sol.v <= rig.proj_height - 1 + row_margin))
    z = np.where(ok, z, np.nan)
    points[:, 0] = z * xn
    points[:, 1] = z * yn
    points[:, 2] = z
    valid[:] = ok


def _undistort_camera(x, y, rig: _Rig, tol_px):
    """Ideal normalised camera coordinates of pixels, checked by reprojection.

    Returns xn, yn : (m,) float64 and ok : (m,) bool (reprojects within ``tol_px``).
    """
    xn, yn = undistort_normalized(x, y, rig.Kc, rig.dc, iterations=CAMERA_ITERATIONS)
    ok = _reprojects(xn, yn, x, y, rig, tol_px)
    redo = np.flatnonzero(~ok)
    if redo.size:  # a strong lens or a far corner: the full iteration for those few
        xr, yr = undistort_normalized(x[redo], y[redo], rig.Kc, rig.dc, iterations=CAMERA_ITERATIONS_MAX)
        xn[redo], yn[redo] = xr, yr
        ok[redo] = _reprojects(xr, yr, x[redo], y[redo], rig, tol_px)
    return xn, yn, ok


def _reprojects(xn, yn, x, y, rig: _Rig, tol_px):
    """(m,) bool: ideal (xn, yn) maps back onto pixel (x, y) within ``tol_px``."""
    xd, yd = distort_normalized(xn, yn, rig.dc)
    K = rig.Kc
    with np.errstate(invalid="ignore"):
        return ((np.abs(K[0, 0] * xd + K[0, 1] * yd + K[0, 2] - x) <= tol_px)
                & (np.abs(K[1, 1] * yd + K[1, 2] - y) <= tol_px))


class _ColumnSolution:
    """The projector model evaluated at a solution (all (m,) float64).

    residual : u - c, pixels; v : distorted projector row, pixels; gx, gy : du/dpx and
    du/dpy, pixels per normalised unit; slope : du/dpx along the epipolar line.
    """

    def __init__(self, residual, v, gx, gy, slope):
        self.residual, self.v, self.gx, self.gy, self.slope = residual, v, gx, gy, slope

    def update(self, idx, other: "_ColumnSolution") -> None:
        for name in ("residual", "v", "gx", "gy", "slope"):
            getattr(self, name)[idx] = getattr(other, name)


def _solve_column(alpha, beta, c, K, dist, tol_px, max_iterations):
    """Solve ``u(px, alpha + beta px) = c`` for px along each epipolar line.

    alpha, beta : (m,) float64, the line in the projector's ideal normalised plane.
    c : (m,) float64, the distorted column to reach, pixels.
    Returns px : (m,) float64 and the :class:`_ColumnSolution` there. The slope must be
    positive (the sense of fx): where it is not, the distortion polynomial has folded
    over and the root is spurious.
    """
    fx, skew, cx = K[0, 0], K[0, 1], K[0, 2]
    # Start on the undistorted column plane: fx px + skew py + cx = c.
    px = (c - cx - skew * alpha) / (fx + skew * beta)
    for _ in range(PROJECTOR_ITERATIONS):
        f, df = _newton_terms(px, alpha, beta, c, K, dist)
        px -= f / df
    sol = _evaluate(px, alpha, beta, c, K, dist)
    # Converge well below tol_px; the few points not there yet get more steps.
    todo = np.flatnonzero(~(np.abs(sol.residual) <= 1e-2 * tol_px) & np.isfinite(px))
    for _ in range(max_iterations - PROJECTOR_ITERATIONS):
        if todo.size == 0:
            break
        p, al, be, cc = px[todo], alpha[todo], beta[todo], c[todo]
        p -= sol.residual[todo] / sol.slope[todo]
        px[todo] = p
        part = _evaluate(p, al, be, cc, K, dist)
        sol.update(todo, part)
        todo = todo[~(np.abs(part.residual) <= 1e-2 * tol_px) & np.isfinite(p)]
    return px, sol


def _newton_terms(px, alpha, beta, c, K, dist):
    """u(px) - c and du/dpx along the line py = alpha + beta px: (m,) each, pixels.

    The Brown model exactly as :func:`pipeline.geometry.distort_normalized`.
    """
    k1, k2, p1, p2, k3 = dist
    fx, skew = K[0, 0], K[0, 1]
    py = alpha + beta * px
    r2 = px * px + py * py
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    dradial = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)  # d radial / d r2
    dr2 = 2.0 * (px + beta * py)  # d r2 / d px along the line
    xd = px * radial + 2.0 * p1 * px * py + p2 * (r2 + 2.0 * px * px)
    dxd = radial + px * dradial * dr2 + 2.0 * p1 * (py + beta * px) + p2 * (dr2 + 4.0 * px)
    u, du = fx * xd, fx * dxd
    if skew != 0.0:
        yd = py * radial + p1 * (r2 + 2.0 * py * py) + 2.0 * p2 * px * py
        dyd = beta * radial + py * dradial * dr2 + p1 * (dr2 + 4.0 * beta * py) + 2.0 * p2 * (py + beta * px)
        u += skew * yd
        du += skew * dyd
    return u + (K[0, 2] - c), du


def _evaluate(px, alpha, beta, c, K, dist) -> _ColumnSolution:
    """The projector model at px on the line: residual, row and the gradient of u."""
    k1, k2, p1, p2, k3 = dist
    fx, skew = K[0, 0], K[0, 1]
    py = alpha + beta * px
    r2 = px * px + py * py
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    dradial = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)
    xy = px * py
    xd = px * radial + 2.0 * p1 * xy + p2 * (r2 + 2.0 * px * px)
    yd = py * radial + p1 * (r2 + 2.0 * py * py) + 2.0 * p2 * xy
    # Jacobian of the distortion map; d xd/d py equals d yd/d px.
    cross = 2.0 * xy * dradial + 2.0 * p1 * px + 2.0 * p2 * py
    jxx = radial + 2.0 * px * px * dradial + 2.0 * p1 * py + 6.0 * p2 * px
    gx = fx * jxx + skew * cross
    gy = fx * cross
    if skew != 0.0:
        gy += skew * (radial + 2.0 * py * py * dradial + 6.0 * p1 * py + 2.0 * p2 * px)
    residual = fx * xd + skew * yd + K[0, 2] - c
    v = K[1, 1] * yd + K[1, 2]
    return _ColumnSolution(residual, v, gx, gy, gx + beta * gy)
