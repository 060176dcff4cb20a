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

Everything is vectorised; large inputs are processed in blocks that fit the CPU cache,
which is ~3x faster than whole-array numpy for these long chains of small operations.
"""

from __future__ import annotations

import numpy as np

from pipeline.cloud.tables import RigTables, rig_tables
from pipeline.geometry import distort_normalized, distort_with_jacobian, undistort_normalized
from pipeline.session import Calibration

#: Points per block: 32k float64 arrays (256 KiB) keep the temporaries in L2.
BLOCK = 32768

#: Points per block of the fast solver, whose work arrays are allocated once per call.
FAST_BLOCK = 16384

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
    through the tables; the others, and any point the tables cannot certify, through
    :func:`triangulate_exact` (same parameters, same results).
    """
    x, y, column = _as_observations(x, y, column)
    opts = dict(tol_px=tol_px, max_camera_error_px=max_camera_error_px, min_angle_deg=min_angle_deg,
                max_iterations=max_iterations, projector_row_margin_px=projector_row_margin_px)
    n = x.size
    points = np.empty((n, 3))
    valid = np.zeros(n, dtype=bool)
    for sl, xn, yn, z, ok in fast_blocks(x, y, column, calib, **opts):
        np.multiply(z, xn, out=points[sl, 0])
        np.multiply(z, yn, out=points[sl, 1])
        points[sl, 2] = z
        valid[sl] = ok
    redo = np.flatnonzero(~valid)
    if redo.size:
        p, v = triangulate_exact(x[redo], y[redo], column[redo], calib, **opts)
        points[redo] = p
        valid[redo] = v
    return points, valid


def _as_observations(x, y, column):
    """x, y as float64 and column as given, 1-D and of one length."""
    x = np.asarray(x, dtype=np.float64).ravel()
    y = np.asarray(y, dtype=np.float64).ravel()
    column = np.asarray(column).ravel()
    if not (x.shape == y.shape == column.shape):
        raise ValueError(f"x, y and column must have one length, got {x.size}, {y.size}, {column.size}")
    return x, y, column


def fast_blocks(x, y, column, calib: Calibration, *, tol_px: float = 1e-7,
                max_camera_error_px: float = 1e-6, min_angle_deg: float = 2.0,
                max_iterations: int = 12, projector_row_margin_px: float = 50.0):
    """The table solver of :func:`triangulate`, block by block.

    x, y : (n,) float64; column : (n,) int or float (as :func:`triangulate`'s).
    Yields ``(sl, xn, yn, z, ok)`` per block of observations ``sl`` (a slice): the ray
    ``(xn, yn, 1)``, the depth ``z`` and whether the point is certified (``ok``), as
    work arrays that the next block overwrites. The points with ``ok`` False must go to
    :func:`triangulate_exact`; none are yielded when the tables are not usable (then all
    must).
    """
    n = x.size
    if n == 0:
        return
    tables = rig_tables(calib, projector_row_margin_px)
    fast = _FastRig(calib, tables, tol_px, max_camera_error_px, min_angle_deg)
    if not fast.usable:
        return
    # Columns as floats; those the tables cannot take (not whole) as -1.
    c = column.astype(np.float64)
    if not np.issubdtype(column.dtype, np.integer):
        with np.errstate(invalid="ignore"):
            c[~(np.floor(c) == c)] = -1.0
    work = _FastWork(min(FAST_BLOCK, n))
    for start in range(0, n, FAST_BLOCK):
        sl = slice(start, min(start + FAST_BLOCK, n))
        w = work.view(sl.stop - sl.start)
        fast.block(x[sl], y[sl], c[sl], w)
        yield sl, w.xn, w.yn, w.z, w.ok


class _FastWork:
    """Work arrays of one block of the fast solver, allocated once per call (fresh
    temporaries for every operation cost about as much again as the arithmetic)."""

    def __init__(self, m: int):
        for name in ("u", "t", "xn", "yn", "ax", "ay", "az", "p", "q", "r", "z", "s", "g"):
            setattr(self, name, np.empty(m))
        self.i = np.empty(m, dtype=np.intp)
        self.ok = np.empty(m, dtype=bool)
        self.b = np.empty(m, dtype=bool)
        self.cam = np.empty((m, 11))
        self.plane = np.empty((m, 3))
        self.seg = np.empty((m, 7))

    def view(self, m: int) -> "_FastWork":
        if m == len(self.ok):
            return self
        out = object.__new__(_FastWork)
        for name, value in vars(self).items():
            setattr(out, name, value[:m])
        return out


class _FastRig:
    """The calibration's tables and constants as the fast solver uses them.

    The fast solver's checks are conservative: what they accept the exact solver
    accepts too; what they do not accept goes to the exact solver, which decides.
    """

    def __init__(self, calib: Calibration, tables: RigTables, tol_px: float,
                 max_camera_error_px: float, min_angle_deg: float):
        cam, proj = tables.camera, tables.projector
        pose = calib.projector_from_camera
        self.R, self.t = pose.R_array, pose.t_array
        fxc = calib.camera.K_array[0, 0]
        fxp = calib.projector.K_array[0, 0]
        # The tables must be well inside both tolerances (they normally are by 1e3).
        self.usable = (cam.max_error * fxc <= 0.1 * max_camera_error_px
                       and proj.max_error * fxp <= 0.1 * tol_px)
        self.cam, self.proj, self.l1_sign = cam, proj, tables.l1_sign
        # The second pass is certified when it confirms the ordinate it started from:
        # the error left is about curvature / 2 * change^2, held to tol_px / 100.
        budget = 0.01 * tol_px / fxp
        self.max_change = min(np.sqrt(2.0 * budget / proj.curvature) if proj.curvature > 0 else 1e-3, 1e-3)
        self.sin2 = np.sin(np.deg2rad(min_angle_deg)) ** 2
        # The angle test with the tables' bounds of |n|^2 and |D|^2 (D = (xn, yn, 1),
        # n = (-1, s, g)): |den| >= min_den, den = n . R D.
        dk2, nk2 = cam.ray_norm2, proj.plane_norm2
        self.min_den = float(np.sqrt(self.sin2 * nk2 * dk2))
        # The error bound. A ray off by e_c (normalised, each coordinate) moves the point
        # by at most z sqrt(2) e_c (1 + |n||D| / |den|); a column surface off by e_p (in
        # px) moves it by zp |D| e_p / |den|, zp = z A_z + t_z <= |D| z + |t_z|. With
        # |den| <= |n||D| the bound is at most FAST_MAX_ERROR_MM where
        # |den| >= k1 z + k0 (measured errors doubled: they are sampled).
        e_c = 2.0 * cam.max_error
        e_p = 2.0 * proj.max_error + budget  # + what the certification leaves
        nk = np.sqrt(nk2 * dk2)
        self.k1 = float((2.0 * np.sqrt(2.0) * e_c * nk + dk2 * e_p) / FAST_MAX_ERROR_MM)
        self.k0 = float(abs(self.t[2]) * np.sqrt(dk2) * e_p / FAST_MAX_ERROR_MM)

    def block(self, x, y, c, w: _FastWork) -> None:
        """Triangulate one block through the tables into ``w`` (``xn``, ``yn``, ``z``;
        ``ok`` where certified).

        x, y : (m,) float64 pixels; c : (m,) float64 whole projector columns (others -1).
        """
        cam, proj = self.cam, self.proj
        R, (tx, ty, tz) = self.R, self.t
        ok, b, i = w.ok, w.b, w.i
        u, t, xn, yn, ax, ay, az = w.u, w.t, w.xn, w.yn, w.ax, w.ay, w.az
        p, q, r, z, s, g = w.p, w.q, w.r, w.z, w.s, w.g
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            # -- the camera ray: the row's cubic in x ----------------------------------
            np.floor(y, out=q)
            np.equal(q, y, out=ok)  # an integer row ...
            np.greater_equal(y, 0.0, out=b)
            ok &= b
            np.less_equal(y, cam.rows - 1, out=b)  # ... of the image
            ok &= b
            np.multiply(x, cam.inv_spacing, out=u)
            u -= cam.x0 * cam.inv_spacing
            np.floor(u, out=t)
            np.greater_equal(t, 0.0, out=b)
            ok &= b
            np.less(t, cam.segments, out=b)
            ok &= b
            np.multiply(y, cam.segments, out=p)
            p += t
            np.copyto(i, p, casting="unsafe")
            np.subtract(u, t, out=t)
            a = np.take(cam.coef, i, axis=0, out=w.cam, mode="clip")
            _horner4(a[:, 0], a[:, 1], a[:, 2], a[:, 3], a[:, 4], t, xn)
            _horner4(a[:, 5], a[:, 6], a[:, 7], a[:, 8], a[:, 9], t, yn)
            np.greater_equal(c, 0.0, out=b)
            ok &= b
            np.less_equal(c, proj.columns - 1, out=b)
            ok &= b
            # -- the ray in the projector frame: A = R (xn, yn, 1) ----------------------
            for out, row in ((ax, R[0]), (ay, R[1]), (az, R[2])):
                np.multiply(xn, row[0], out=out)
                np.multiply(yn, row[1], out=p)
                out += p
                out += row[2]
            # -- pass 1: the tangent plane at the node nearest the ordinate of the
            # segment's rays at the nominal depth (from the camera table) ----------------
            np.add(c, a[:, 10], out=q)  # node k * columns + c
            np.copyto(i, q, casting="unsafe")
            e = np.take(proj.plane, i, axis=0, out=w.plane, mode="clip")
            np.multiply(e[:, 0], xn, out=p)
            np.multiply(e[:, 1], yn, out=q)
            p += q
            p += e[:, 2]  # 1 / z1
            # py1 = (ay + ty / z1) / (az + tz / z1)
            np.multiply(p, ty, out=r)
            r += ay
            np.multiply(p, tz, out=q)
            q += az
            r /= q
            # -- pass 2: the tangent plane along the ruling through py1 ------------------
            np.subtract(r, proj.y0, out=u)
            u *= proj.inv_spacing
            np.floor(u, out=t)  # in the table if certified and inside the rows (below)
            np.multiply(t, proj.columns, out=p)  # segment k * columns + c
            p += c
            np.copyto(i, p, casting="unsafe")
            np.subtract(u, t, out=t)
            a = np.take(proj.seg, i, axis=0, out=w.seg, mode="clip")
            _horner(a[:, 0], a[:, 1], a[:, 2], a[:, 3], t, g)
            _horner2(a[:, 4], a[:, 5], a[:, 6], t, s)
            # z = (tx - s ty - g tz) / (s ay + g az - ax)
            np.multiply(s, ay, out=p)
            np.multiply(g, az, out=q)
            p += q
            p -= ax  # den
            np.multiply(s, ty, out=q)
            np.multiply(g, tz, out=u)
            q += u
            np.subtract(tx, q, out=z)
            z /= p
            # -- checks ---------------------------------------------------------------
            np.greater(z, 0.0, out=b)  # in front of the camera
            ok &= b
            if self.l1_sign:
                # Orientation (the exact solver's du/dpx > 0 along the epipolar line:
                # den * l1 < 0), angle (den^2 >= sin^2 |n|^2 |A|^2) and the error bound
                # in one (conservative) test: -sign(l1) den >= min_den + k0 + k1 z.
                np.multiply(z, self.k1 * self.l1_sign, out=u)
                u += p
                u *= self.l1_sign
                np.less_equal(u, -(self.min_den + self.k0), out=b)
                ok &= b
            else:
                self._checks(p, s, g, ax, az, xn, yn, z, u, q, b, ok)
            np.multiply(z, az, out=q)
            q += tz
            np.greater(q, 0.0, out=b)  # in front of the projector
            ok &= b
            np.multiply(z, ay, out=u)
            u += ty
            u /= q  # py2
            np.greater_equal(u, proj.rows[0], out=b)  # inside the widened image
            ok &= b
            np.less_equal(u, proj.rows[1], out=b)
            ok &= b
            u -= r
            np.abs(u, out=u)
            np.less_equal(u, self.max_change, out=b)  # certified
            ok &= b

    def _checks(self, den, s, g, ax, az, xn, yn, z, u, q, b, ok) -> None:
        """Orientation, angle and error bound point by point (a rig whose l1 changes sign)."""
        tx, tz = self.t[0], self.t[2]
        np.multiply(z, self.k1, out=u)
        u += self.k0
        np.abs(den, out=q)
        np.greater_equal(q, u, out=b)
        ok &= b
        np.multiply(ax, tz, out=u)
        np.multiply(az, tx, out=q)
        u -= q
        u *= den
        np.less(u, 0.0, out=b)
        ok &= b
        # den^2 >= sin^2 (1 + s^2 + g^2) (1 + xn^2 + yn^2); s and g are not needed after.
        s *= s
        g *= g
        s += g
        s += 1.0
        np.multiply(xn, xn, out=u)
        np.multiply(yn, yn, out=q)
        u += q
        u += 1.0
        u *= s
        u *= self.sin2
        np.multiply(den, den, out=q)
        np.greater_equal(q, u, out=b)
        ok &= b


def _horner(a0, a1, a2, a3, t, out) -> None:
    """out = a0 + t (a1 + t (a2 + t a3))."""
    np.multiply(a3, t, out=out)
    out += a2
    out *= t
    out += a1
    out *= t
    out += a0


def _horner4(a0, a1, a2, a3, a4, t, out) -> None:
    """out = a0 + t (a1 + t (a2 + t (a3 + t a4)))."""
    np.multiply(a4, t, out=out)
    out += a3
    out *= t
    out += a2
    out *= t
    out += a1
    out *= t
    out += a0


def _horner2(a0, a1, a2, t, out) -> None:
    """out = a0 + t (a1 + t a2)."""
    np.multiply(a2, t, out=out)
    out += a1
    out *= t
    out += a0


def triangulate_exact(x: np.ndarray, y: np.ndarray, column: np.ndarray, calib: Calibration, *,
                      tol_px: float = 1e-7, max_camera_error_px: float = 1e-6,
                      min_angle_deg: float = 2.0, max_iterations: int = 12,
                      projector_row_margin_px: float = 50.0) -> tuple[np.ndarray, np.ndarray]:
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
    fx, skew = K[0, 0], K[0, 1]
    py = alpha + beta * px
    xd, yd, jxx, cross, jyy = distort_with_jacobian(px, py, dist)
    gx = fx * jxx + skew * cross
    gy = fx * cross + skew * jyy
    residual = fx * xd + skew * yd + K[0, 2] - c
    v = K[1, 1] * yd + K[1, 2]
    return _ColumnSolution(residual, v, gx, gy, gx + beta * gy)
