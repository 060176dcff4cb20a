"""Ray / projector-column triangulation under the full lens models.

A decoded observation says: camera pixel ``(x, y)`` sees projector column ``c``. The
undistorted camera position ``(xn, yn)`` gives the ray ``X(z) = z · (xn, yn, 1)``
(camera frame, ``z`` the depth in mm). Projector column ``c`` is the set of points whose
*distorted* projection has ``u = c``; with lens distortion that set is a curved surface
(a cone of rays from the projector centre), not a plane.

Two solvers give the same points (to ~1e-8 mm; see ``docs/cloud.md``):

:func:`triangulate` (the default) reads both lens models from per-calibration tables
(``pipeline.cloud.tables``): the ray from a per-row polynomial in ``x``, then the column
surface's tangent plane along the ruling at a first-guess ordinate, then along the
ruling at the ordinate that intersection gives. A tangent plane of a cone touches it all
along a ruling, so the second intersection is exact up to the square of the guess's error
(~1e-7, squared) and the tables' interpolation error (~1e-12). Each point is certified
(the second pass must confirm the ordinate it started from, and a bound on its error must
be below :data:`FAST_MAX_ERROR_MM`) or handed to the exact solver.

:func:`triangulate_exact` solves along each ray's epipolar line by Newton's method on the
exact Brown model: seen from the projector, the ray lies on one epipolar line of the
projector's ideal normalised plane, ``py = alpha + beta · px``, along which the distorted
``u`` is a smooth polynomial of ``px`` alone; ``u(px) = c`` is solved (two steps take a
5 px distortion to ~1e-10 px; the few points that need more get more), and ``px`` is
mapped back to the depth ``z``.

The table solver is one compiled kernel that takes each point through all its steps at
once (``pipeline.cloud.kernels.fast_point``; ``build_cloud``'s kernel calls it and crops
as well). The exact solver is vectorised numpy, in blocks that fit the CPU
cache (~3x faster than whole-array numpy for its long chains of small operations).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from pipeline.cloud.kernels import FastConstants, FastRig, fast_points
from pipeline.cloud.tables import RigTables, rig_tables
from pipeline.geometry import distort_normalized, distort_with_jacobian, undistort_normalized
from pipeline.session import Calibration

#: Points per block of the exact solver: 32k float64 arrays (256 KiB) keep the
#: temporaries in L2.
BLOCK = 32768

#: The fast solver keeps a point only if a bound on its own error (from the tables'
#: measured interpolation errors, the certification and the ray's geometry) is at most
#: this, mm; others go to the exact solver. Real points are ~1e-8 mm from the exact ones.
FAST_MAX_ERROR_MM = 1e-7

#: Newton steps of the camera undistortion tried first: from the distorted position they
#: reach ~1e-12 (normalised) for realistic lenses. Pixels whose reprojection shows they
#: need more are redone with :data:`CAMERA_ITERATIONS_MAX`.
CAMERA_ITERATIONS = 2
CAMERA_ITERATIONS_MAX = 20

#: Newton steps on the projector column done for every point before checking.
PROJECTOR_ITERATIONS = 2


def triangulate(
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
    max_iterations : Newton steps at most on the projector column (exact solver).
    projector_row_margin_px : the solution's projector row must lie inside the projector
        image widened by this margin: the projector cannot have lit a point outside it,
        and far outside the Brown polynomial folds over and gives spurious roots.

    Returns
    -------
    points : (n, 3) float64, mm, camera frame; NaN where not valid.
    valid : (n,) bool; False where the ray is nearly parallel to the column surface,
        the point is behind the camera or the projector, or a solve did not converge.

    Observations on an integer camera row inside the image with an integer column go
    through the tables (:func:`triangulate_tables`); the others, and any point the tables
    cannot certify, through :func:`triangulate_exact` (same parameters, same results).
    """
    opts: dict[str, Any] = dict(
        tol_px=tol_px,
        max_camera_error_px=max_camera_error_px,
        min_angle_deg=min_angle_deg,
        max_iterations=max_iterations,
        projector_row_margin_px=projector_row_margin_px,
    )
    x, y, column = _as_observations(x, y, column)
    fast = triangulate_tables(x, y, column, calib, **opts)
    if fast is None:
        return triangulate_exact(x, y, column, calib, **opts)
    points, valid = fast
    redo = np.flatnonzero(~valid)
    if redo.size:
        p, v = triangulate_exact(x[redo], y[redo], column[redo], calib, **opts)
        points[redo] = p
        valid[redo] = v
    return points, valid


def triangulate_tables(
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
) -> tuple[np.ndarray, np.ndarray] | None:
    """The table solver of :func:`triangulate` alone (parameters as there;
    ``max_iterations`` is the exact solver's).

    Returns points : (n, 3) float64, mm, camera frame (NaN where not certified), and
    certified : (n,) bool, the points the tables vouch for; the others must go to
    :func:`triangulate_exact`. None when the tables are not usable (then all must).
    """
    x, y, column = _as_observations(x, y, column)
    if x.size == 0:  # (no tables to build for nothing)
        return np.empty((0, 3)), np.empty(0, dtype=bool)
    rig = fast_rig(
        calib,
        tol_px=tol_px,
        max_camera_error_px=max_camera_error_px,
        min_angle_deg=min_angle_deg,
        projector_row_margin_px=projector_row_margin_px,
    )
    if rig is None:
        return None
    points = np.empty((x.size, 3))
    certified = np.empty(x.size, dtype=bool)
    fast_points(rig, x, y, kernel_columns(column), points, certified)
    return points, certified


def _as_observations(x, y, column):
    """x, y as float64 and column as given, 1-D (contiguous) and of one length."""
    x = np.asarray(x, dtype=np.float64).ravel()
    y = np.asarray(y, dtype=np.float64).ravel()
    column = np.asarray(column).ravel()
    if not (x.shape == y.shape == column.shape):
        raise ValueError(f"x, y and column must have one length, got {x.size}, {y.size}, {column.size}")
    return x, y, column


def kernel_columns(column: np.ndarray) -> np.ndarray:
    """(n,) projector columns as the kernels take them: int32, int64 or float64 as
    given (one compiled version each), anything else as float64."""
    if column.dtype in (np.int32, np.int64, np.float64):
        return column
    return column.astype(np.float64)


def fast_rig(
    calib: Calibration,
    *,
    tol_px: float = 1e-7,
    max_camera_error_px: float = 1e-6,
    min_angle_deg: float = 2.0,
    projector_row_margin_px: float = 50.0,
) -> FastRig | None:
    """The calibration's tables and constants as ``kernels.fast_point`` takes them (a
    :class:`pipeline.cloud.kernels.FastRig`), or None when the tables are not well inside
    the tolerances (parameters as :func:`triangulate`'s).

    The fast solver's checks are conservative: what they accept the exact solver
    accepts too; what they do not accept goes to the exact solver, which decides.
    """
    tables: RigTables = rig_tables(calib, projector_row_margin_px)
    cam, proj = tables.camera, tables.projector
    pose = calib.projector_from_camera
    R, t = pose.R_array, pose.t_array
    fxc = calib.camera.K_array[0, 0]
    fxp = calib.projector.K_array[0, 0]
    # The tables must be well inside both tolerances (they normally are by 1e3).
    if not (cam.max_error * fxc <= 0.1 * max_camera_error_px and proj.max_error * fxp <= 0.1 * tol_px):
        return None
    # The second pass is certified when it confirms the ordinate it started from:
    # the error left is about curvature / 2 * change^2, held to tol_px / 100.
    budget = 0.01 * tol_px / fxp
    max_change = min(np.sqrt(2.0 * budget / proj.curvature) if proj.curvature > 0 else 1e-3, 1e-3)
    sin2 = np.sin(np.deg2rad(min_angle_deg)) ** 2
    # The angle test with the tables' bounds of |n|^2 and |D|^2 (D = (xn, yn, 1),
    # n = (-1, s, g)): |den| >= min_den, den = n . R D.
    dk2, nk2 = cam.ray_norm2, proj.plane_norm2
    min_den = float(np.sqrt(sin2 * nk2 * dk2))
    # The error bound. A ray off by e_c (normalised, each coordinate) moves the point
    # by at most z sqrt(2) e_c (1 + |n||D| / |den|); a column surface off by e_p (in
    # px) moves it by zp |D| e_p / |den|, zp = z A_z + t_z <= |D| z + |t_z|. With
    # |den| <= |n||D| the bound is at most FAST_MAX_ERROR_MM where
    # |den| >= k1 z + k0 (measured errors doubled: they are sampled).
    e_c = 2.0 * cam.max_error
    e_p = 2.0 * proj.max_error + budget  # + what the certification leaves
    nk = np.sqrt(nk2 * dk2)
    k1 = float((2.0 * np.sqrt(2.0) * e_c * nk + dk2 * e_p) / FAST_MAX_ERROR_MM)
    k0 = float(abs(t[2]) * np.sqrt(dk2) * e_p / FAST_MAX_ERROR_MM)
    sign = float(tables.l1_sign)
    # The scalars as Python floats (numba sees one float64 tuple: no reference counting
    # in the loops).
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = (map(float, row) for row in R)
    tx, ty, tz = map(float, t)
    consts = FastConstants(
        x0s=float(cam.x0 * cam.inv_spacing),
        cam_inv=float(cam.inv_spacing),
        segments=float(cam.segments),
        last_row=float(cam.rows - 1),
        columns=float(proj.columns),
        y0=float(proj.y0),
        proj_inv=float(proj.inv_spacing),
        last_seg=float(proj.nodes - 2),
        row_lo=float(proj.rows[0]),
        row_hi=float(proj.rows[1]),
        r00=r00,
        r01=r01,
        r02=r02,
        r10=r10,
        r11=r11,
        r12=r12,
        r20=r20,
        r21=r21,
        r22=r22,
        tx=tx,
        ty=ty,
        tz=tz,
        max_change=float(max_change),
        sign=sign,
        k1_sign=float(k1 * sign),
        neg_limit=float(-(min_den + k0)),
        k0=float(k0),
        k1=float(k1),
        sin2=float(sin2),
    )
    return FastRig(coef=cam.coef, plane=proj.plane, seg=proj.seg, consts=consts)


def triangulate_exact(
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
    """Intersect camera rays with projector column surfaces by Newton's method.

    The reference solver: :func:`triangulate` gives the same points (to ~1e-9 mm) several
    times faster from per-calibration tables, and hands this function what they cannot
    vouch for. Parameters and returns are those of :func:`triangulate`;
    ``max_iterations`` bounds the Newton steps on the projector column.
    """
    x = np.asarray(x, dtype=np.float64).ravel()
    y = np.asarray(y, dtype=np.float64).ravel()
    c = np.asarray(column, dtype=np.float64).ravel()
    if not (x.shape == y.shape == c.shape):
        raise ValueError(f"x, y and column must have one length, got {x.size}, {y.size}, {c.size}")
    rig = _Rig(calib)
    opts = dict(
        tol_px=tol_px,
        max_camera_error_px=max_camera_error_px,
        sin_min=np.sin(np.deg2rad(min_angle_deg)),
        max_iterations=max_iterations,
        row_margin=projector_row_margin_px,
    )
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


def _triangulate_block(
    x, y, c, rig: _Rig, points, valid, *, tol_px, max_camera_error_px, sin_min, max_iterations, row_margin
) -> None:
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
        ok = (
            cam_ok
            & (np.abs(sol.residual) <= tol_px)
            & (sol.slope > 0)
            & (z > 0)
            & (z_proj > 0)
            & (dot * dot >= sin_min * sin_min * g2 * a2)
            & (sol.v >= -row_margin)
            & (sol.v <= rig.proj_height - 1 + row_margin)
        )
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
        return (np.abs(K[0, 0] * xd + K[0, 1] * yd + K[0, 2] - x) <= tol_px) & (
            np.abs(K[1, 1] * yd + K[1, 2] - y) <= tol_px
        )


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
    fx, skew = K[0, 0], K[0, 1]
    py = alpha + beta * px
    xd, yd, jxx, cross, jyy = distort_with_jacobian(px, py, dist)
    gx = fx * jxx + skew * cross
    gy = fx * cross + skew * jyy
    residual = fx * xd + skew * yd + K[0, 2] - c
    v = K[1, 1] * yd + K[1, 2]
    return _ColumnSolution(residual, v, gx, gy, gx + beta * gy)
