"""Per-calibration lookup tables of the fast triangulation (``triangulate``).

Two tables, both built once per calibration (and projector row margin) and cached in
memory, so the views of a session share them:

**Camera rows.** Observations lie on integer camera rows. Along one row the ideal
normalised position ``(xn, yn)`` of the pixel is a smooth function of the sub-pixel
column ``x``; :class:`CameraTable` holds it as a piecewise cubic Hermite polynomial per
row (nodes every :data:`CAMERA_SPACING_PX` pixels, exact values and derivatives at the
nodes), which is within ~4e-11 (normalised, ~1e-7 px) of the exact inverse of the Brown
model for realistic lenses; the table measures its own error when it is built.

**Projector columns.** Projector column ``c`` lit the points whose distorted ``u`` is
``c``; in the projector's ideal normalised plane that is a curve ``px = f_c(py)``, and in
space the cone of rays from the projector centre through it, a ruled surface. The tangent
plane of a cone is the same all along a ruling, so intersecting a camera ray with the
tangent plane at the ruling through ``py`` is exact when ``py`` is the ordinate of the
intersection, and off only to second order in the error of ``py`` otherwise.
:class:`ProjectorTable` holds ``f_c`` for every column as a cubic Hermite polynomial in
``py`` (nodes :data:`PROJECTOR_SPACING` apart, values solved by Newton's method on the
exact model, derivatives from the implicit function theorem), the tangent plane at each
node, and the ordinates where each column leaves the projector image widened by the row
margin.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from pipeline.geometry import distort_normalized, undistort_normalized
from pipeline.session import Calibration

#: Camera table: node spacing along a row, pixels. 32 px leaves ~4e-11 (normalised).
CAMERA_SPACING_PX = 32.0
#: Projector table: largest node spacing in ``py`` (normalised). 0.01 leaves ~1e-12.
PROJECTOR_SPACING = 0.01
#: The tables must interpolate within these (normalised units); a finer table is built
#: otherwise (a lens far stronger than usual).
CAMERA_MAX_ERROR = 1e-10
PROJECTOR_MAX_ERROR = 1e-11


@dataclass(frozen=True)
class CameraTable:
    """Piecewise cubic ``(xn, yn)(x)`` per integer camera row.

    Segment ``j`` of row ``r`` covers ``x`` in ``[x0 + j h, x0 + (j + 1) h)``; with
    ``t = (x - x0) / h - j`` its values are ``a0 + t (a1 + t (a2 + t a3))``, the
    coefficients of ``xn`` in ``coef[r * segments + j, 0:4]`` and of ``yn`` in ``4:8``.
    """

    x0: float
    inv_spacing: float
    segments: int
    rows: int
    coef: np.ndarray  # (rows * segments, 8) float64
    max_error: float  # measured at segment midpoints, normalised units


@dataclass(frozen=True)
class ProjectorTable:
    """Column curves ``px = f_c(py)`` of the projector and their tangent planes.

    Nodes ``py_k = y0 + k h`` (``k = 0 … nodes - 1``). ``node[c * nodes + k]`` holds
    ``(s, g, q)`` of the tangent plane at the node, ``s = f_c'(py_k)``,
    ``g = f_c(py_k) - py_k s``: the plane is ``-X + s Y + g Z = 0`` in the projector frame,
    and ``q = t_x - s t_y - g t_z``, so that a camera ray ``z A + t`` (``A = R D``) meets
    it at ``z = q / (s A_y + g A_z - A_x)``. ``seg[c * (nodes - 1) + k]`` holds the cubic
    of ``f_c`` on ``[py_k, py_k+1)`` in ``t = (py - py_k) / h``. ``rows[c]`` is the range
    of ``py`` in which column ``c`` lies inside the projector image widened by the row
    margin (empty where the table cannot vouch for the column).
    """

    y0: float
    inv_spacing: float
    nodes: int
    columns: int
    node: np.ndarray  # (columns * nodes, 3) float64
    seg: np.ndarray  # (columns * (nodes - 1), 4) float64
    rows: np.ndarray  # (columns, 2) float64
    curvature: float  # max |f_c''| over the table
    max_error: float  # measured at segment midpoints, normalised units
    nominal: tuple[float, float]  # (t_y / z0, t_z / z0) for the first pass at depth z0


@dataclass(frozen=True)
class RigTables:
    camera: CameraTable
    projector: ProjectorTable


def rig_tables(calib: Calibration, projector_row_margin_px: float) -> RigTables:
    """The tables of ``calib`` (cached by the calibration's numbers and the margin)."""
    cam, proj, pose = calib.camera, calib.projector, calib.projector_from_camera
    key = (cam.width, cam.height, *cam.K_array.ravel(), *cam.dist_array,
           proj.width, proj.height, *proj.K_array.ravel(), *proj.dist_array,
           *pose.R_array.ravel(), *pose.t_array, float(projector_row_margin_px))
    return _rig_tables(tuple(float(v) for v in key))


@functools.lru_cache(maxsize=8)
def _rig_tables(key: tuple[float, ...]) -> RigTables:
    v = np.asarray(key)
    cw, ch, Kc, dc = int(v[0]), int(v[1]), v[2:11].reshape(3, 3), v[11:16]
    pw, ph, Kp, dp = int(v[16]), int(v[17]), v[18:27].reshape(3, 3), v[27:32]
    R, t, margin = v[32:41].reshape(3, 3), v[41:44], v[44]
    return RigTables(camera=camera_table(Kc, dc, cw, ch),
                     projector=projector_table(Kp, dp, pw, ph, R, t, margin))


# -- the camera -------------------------------------------------------------------------

def camera_table(K: np.ndarray, dist: np.ndarray, width: int, height: int,
                 spacing: float = CAMERA_SPACING_PX) -> CameraTable:
    """Build the per-row table (a few ms for 2048 x 1536); halves the spacing if needed."""
    while True:
        table = _camera_table(K, dist, width, height, spacing)
        if table.max_error <= CAMERA_MAX_ERROR or spacing <= 4.0:
            return table
        spacing /= 2.0


def _camera_table(K, dist, width, height, spacing) -> CameraTable:
    fx, skew, cx, fy, cy = K[0, 0], K[0, 1], K[0, 2], K[1, 1], K[1, 2]
    x0 = -spacing  # one segment of margin on either side of the image
    segments = int(np.ceil((width - 1 + spacing - x0) / spacing))
    xs = x0 + spacing * np.arange(segments + 1)
    ys = np.arange(height, dtype=np.float64)
    # First guess: cubic interpolation of an exact coarse grid (error ~1e-9), then one
    # Newton step on the exact model (error ~1e-17).
    coarse = 2.0 * spacing
    gx = np.arange(xs[0] - coarse, xs[-1] + 2 * coarse, coarse)
    gy = np.arange(-coarse, height - 1 + 2 * coarse, coarse)
    GX, GY = np.meshgrid(gx, gy)
    cxn, cyn = undistort_normalized(GX, GY, K, dist, iterations=12)
    bad = ~(np.isfinite(cxn) & np.isfinite(cyn))  # diverged far outside a strong lens
    Wy, Wx = _cubic_weights(gy, ys), _cubic_weights(gx, xs)
    xn = Wy @ np.where(bad, 0.0, cxn) @ Wx.T  # (height, segments + 1)
    yn = Wy @ np.where(bad, 0.0, cyn) @ Wx.T
    if bad.any():
        tainted = (np.abs(Wy) @ bad @ np.abs(Wx).T) > 0
        xn[tainted] = yn[tainted] = np.nan
    X, Y = np.broadcast_to(xs, xn.shape), np.broadcast_to(ys[:, None], xn.shape)
    yd = (Y - cy) / fy
    xd = (X - cx - skew * yd) / fx
    for _ in range(8):  # one step normally; more only for a lens far stronger than usual
        nx, ny, jinv = _undistort_step(xn, yn, xd, yd, dist)
        with np.errstate(invalid="ignore"):
            step = np.maximum(np.abs(nx - xn), np.abs(ny - yn))
            more = bool((step > 1e-8).any())
        xn, yn = nx, ny
        if not more:
            break
    with np.errstate(invalid="ignore"):
        unconverged = ~(step <= 1e-8)
    xn[unconverged] = yn[unconverged] = np.nan
    # d(xn, yn)/dx = J^-1 (1/fx, 0); scaled to one segment.
    mx, my = jinv[0] * (spacing / fx), jinv[1] * (spacing / fx)
    coef = np.empty((height, segments, 8))
    for f, m, o in ((xn, mx, 0), (yn, my, 4)):
        _hermite(f[:, :-1], f[:, 1:], m[:, :-1], m[:, 1:], coef[:, :, o:o + 4])
    coef = coef.reshape(height * segments, 8)
    table = CameraTable(x0=float(x0), inv_spacing=1.0 / spacing, segments=segments, rows=height,
                        coef=coef, max_error=0.0)
    # Check at segment midpoints of some rows (where the cubic's error peaks).
    rows = np.unique(np.r_[np.arange(0, height, 24), height - 1])
    mx_ = np.broadcast_to(0.5 * (xs[:-1] + xs[1:]), (rows.size, segments))
    my_ = np.broadcast_to(rows[:, None].astype(np.float64), mx_.shape)
    ex, ey = undistort_normalized(mx_, my_, K, dist, iterations=12)
    c = coef.reshape(height, segments, 8)[rows]
    ix = c[..., 0] + 0.5 * (c[..., 1] + 0.5 * (c[..., 2] + 0.5 * c[..., 3]))
    iy = c[..., 4] + 0.5 * (c[..., 5] + 0.5 * (c[..., 6] + 0.5 * c[..., 7]))
    err = max(np.nanmax(np.abs(ix - ex)), np.nanmax(np.abs(iy - ey)))
    if not np.isfinite(err) or np.isnan(coef).all():
        err = np.inf
    return CameraTable(x0=float(x0), inv_spacing=1.0 / spacing, segments=segments, rows=height,
                       coef=coef, max_error=float(err))


def _undistort_step(x, y, xd, yd, dist):
    """One Newton step of ``distort(x, y) = (xd, yd)``; also the Jacobian's inverse.

    Returns x, y and (j^-1_xx, j^-1_yx, j^-1_yy) at the starting point.
    """
    k1, k2, p1, p2, k3 = dist
    x2, y2, xy = x * x, y * y, x * y
    r2 = x2 + y2
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    dradial = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)
    ex = x * radial + 2.0 * p1 * xy + p2 * (r2 + 2.0 * x2) - xd
    ey = y * radial + p1 * (r2 + 2.0 * y2) + 2.0 * p2 * xy - yd
    j11 = radial + 2.0 * x2 * dradial + 2.0 * p1 * y + 6.0 * p2 * x
    j12 = 2.0 * xy * dradial + 2.0 * p1 * x + 2.0 * p2 * y
    j22 = radial + 2.0 * y2 * dradial + 6.0 * p1 * y + 2.0 * p2 * x
    inv_det = 1.0 / (j11 * j22 - j12 * j12)
    i11, i12, i22 = j22 * inv_det, -j12 * inv_det, j11 * inv_det
    return x - (i11 * ex + i12 * ey), y - (i12 * ex + i22 * ey), (i11, i12, i22)


def _cubic_weights(nodes: np.ndarray, at: np.ndarray) -> np.ndarray:
    """(len(at), len(nodes)) weights of 4-point Lagrange interpolation on uniform nodes."""
    h = nodes[1] - nodes[0]
    u = (at - nodes[0]) / h
    i = np.clip(np.floor(u).astype(np.intp), 1, len(nodes) - 3)
    t = u - i
    W = np.zeros((len(at), len(nodes)))
    rows = np.arange(len(at))
    W[rows, i - 1] = -t * (t - 1) * (t - 2) / 6
    W[rows, i] = (t + 1) * (t - 1) * (t - 2) / 2
    W[rows, i + 1] = -(t + 1) * t * (t - 2) / 2
    W[rows, i + 2] = (t + 1) * t * (t - 1) / 6
    return W


def _hermite(f0, f1, m0, m1, out) -> None:
    """Cubic Hermite coefficients (a0 … a3 in the last axis of ``out``) in ``t`` in [0, 1]."""
    out[..., 0] = f0
    out[..., 1] = m0
    out[..., 2] = 3.0 * (f1 - f0) - 2.0 * m0 - m1
    out[..., 3] = 2.0 * (f0 - f1) + m0 + m1


# -- the projector ----------------------------------------------------------------------

def projector_table(K: np.ndarray, dist: np.ndarray, width: int, height: int, R: np.ndarray,
                    t: np.ndarray, margin: float, spacing: float = PROJECTOR_SPACING) -> ProjectorTable:
    """Build the column table (a few ms for 800 columns); halves the spacing if needed."""
    while True:
        table = _projector_table(K, dist, width, height, R, t, margin, spacing)
        if table.max_error <= PROJECTOR_MAX_ERROR or spacing <= 1e-3:
            return table
        spacing /= 2.0


def _projector_table(K, dist, width, height, R, t, margin, spacing) -> ProjectorTable:
    fx, skew, cx, fy, cy = K[0, 0], K[0, 1], K[0, 2], K[1, 1], K[1, 2]
    v_lo, v_hi = -margin, height - 1 + margin
    # The ordinates to cover: the undistorted border of the widened image.
    e = np.linspace(0.0, 1.0, 257)
    bu = np.concatenate([-1 + e * (width + 1), -1 + e * (width + 1), np.full(257, -1.0), np.full(257, width)])
    bv = np.concatenate([np.full(257, v_lo - 1), np.full(257, v_hi + 1), *(2 * [v_lo - 1 + e * (v_hi - v_lo + 2)])])
    _, byn = undistort_normalized(bu, bv, K, dist, iterations=12)
    lo, hi = float(np.nanmin(byn)), float(np.nanmax(byn))
    if not (np.isfinite(lo) and np.isfinite(hi) and hi > lo):
        lo, hi = (v_lo - cy) / fy, (v_hi - cy) / fy
    nodes = int(np.ceil((hi - lo) / spacing)) + 3
    h = (hi - lo) / (nodes - 3)
    y0 = lo - h
    ys = y0 + h * np.arange(nodes)
    columns = np.arange(width, dtype=np.float64)
    f, gx, gy, jxy, jyy = _solve_columns(columns[:, None], np.broadcast_to(ys, (width, nodes)), K, dist)
    s = -gy / gx
    bad_node = ~(gx > 0) | ~np.isfinite(f)  # a folded model: the fast path leaves it alone
    f[bad_node] = np.nan
    s[bad_node] = np.nan
    g = f - ys * s
    node = np.stack([s, g, t[0] - s * t[1] - g * t[2]], axis=-1).reshape(width * nodes, 3)
    seg = np.empty((width, nodes - 1, 4))
    _hermite(f[:, :-1], f[:, 1:], h * s[:, :-1], h * s[:, 1:], seg)
    with np.errstate(invalid="ignore"):
        curv = np.maximum(np.abs(2 * seg[..., 2]), np.abs(2 * seg[..., 2] + 6 * seg[..., 3])) / (h * h)
    curvature = float(np.nanmax(curv)) if np.isfinite(curv).any() else np.inf
    # Where each column leaves the widened image: py of the pixels (c, v_lo) and (c, v_hi).
    rows = np.empty((width, 2))
    for k, vv in enumerate((v_lo, v_hi)):
        pxn, rows[:, k] = undistort_normalized(columns, np.full(width, vv), K, dist, iterations=20)
        pu, pv = _project_normalized(pxn, rows[:, k], K, dist)
        with np.errstate(invalid="ignore"):
            rows[~((np.abs(pu - columns) < 1e-9) & (np.abs(pv - vv) < 1e-9)), k] = np.nan
    # The row check needs v to grow along each column inside that range, and the tables
    # to be sound there; otherwise the column is left to the exact solver.
    dv = fy * (jxy * s + jyy)
    with np.errstate(invalid="ignore"):
        inside = (ys >= rows[:, :1] - h) & (ys <= rows[:, 1:] + h)
        sound = ~((inside & (bad_node | ~(dv > 0))).any(axis=1))
        sound &= (rows[:, 0] > ys[1]) & (rows[:, 1] < ys[-2]) & (rows[:, 1] > rows[:, 0])
    rows[~sound] = (np.inf, -np.inf)
    # Check at segment midpoints of some columns.
    cols = np.unique(np.r_[np.arange(0, width, 16), width - 1])
    mid = np.broadcast_to(0.5 * (ys[:-1] + ys[1:]), (cols.size, nodes - 1))
    exact = _solve_columns(columns[cols, None], mid, K, dist)[0]
    sc = seg[cols]
    approx = sc[..., 0] + 0.5 * (sc[..., 1] + 0.5 * (sc[..., 2] + 0.5 * sc[..., 3]))
    with np.errstate(invalid="ignore"):
        within = (mid >= rows[cols, :1] - h) & (mid <= rows[cols, 1:] + h)
    diff = np.abs(approx - exact)[within]
    max_error = float(diff.max()) if diff.size else 0.0
    if np.isnan(max_error):
        max_error = np.inf
    # Nominal depth of the first pass: where the two optical axes come closest.
    z0 = _nominal_depth(R, t)
    return ProjectorTable(y0=float(y0), inv_spacing=1.0 / h, nodes=nodes, columns=width, node=node,
                          seg=seg.reshape(width * (nodes - 1), 4), rows=rows, curvature=curvature,
                          max_error=max_error, nominal=(float(t[1] / z0), float(t[2] / z0)))


def _solve_columns(c, py, K, dist, iterations: int = 12):
    """Solve ``u(px, py) = c`` for px (Newton on the exact Brown model, broadcast arrays).

    Returns px and, there, du/dpx, du/dpy, d yd/d px and d yd/d py.
    """
    fx, skew, cx = K[0, 0], K[0, 1], K[0, 2]
    px = (c - cx - skew * py) / fx
    for _ in range(iterations):
        u, gx, _, _, _ = _column_terms(px, py, K, dist)
        step = (u - c) / gx
        px = px - step
        if not (np.abs(step) > 1e-15).any():
            break
    _, gx, gy, jxy, jyy = _column_terms(px, py, K, dist)
    return px, gx, gy, jxy, jyy


def _column_terms(px, py, K, dist):
    """Distorted u and the Jacobian terms of the projector model at (px, py)."""
    k1, k2, p1, p2, k3 = dist
    fx, skew = K[0, 0], K[0, 1]
    r2 = px * px + py * py
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    dradial = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)
    xy = px * py
    xd = px * radial + 2.0 * p1 * xy + p2 * (r2 + 2.0 * px * px)
    yd = py * radial + p1 * (r2 + 2.0 * py * py) + 2.0 * p2 * xy
    jxx = radial + 2.0 * px * px * dradial + 2.0 * p1 * py + 6.0 * p2 * px
    jxy = 2.0 * xy * dradial + 2.0 * p1 * px + 2.0 * p2 * py  # d xd/d py = d yd/d px
    jyy = radial + 2.0 * py * py * dradial + 6.0 * p1 * py + 2.0 * p2 * px
    u = fx * xd + skew * yd + K[0, 2]
    return u, fx * jxx + skew * jxy, fx * jxy + skew * jyy, jxy, jyy


def _project_normalized(xn, yn, K, dist):
    """Pixels of ideal normalised positions."""
    xd, yd = distort_normalized(xn, yn, dist)
    return K[0, 0] * xd + K[0, 1] * yd + K[0, 2], K[1, 1] * yd + K[1, 2]


def _nominal_depth(R: np.ndarray, t: np.ndarray) -> float:
    """Depth along the camera axis of its closest approach to the projector's axis."""
    centre = -R.T @ t  # projector centre, camera frame
    d = R.T @ np.array([0.0, 0.0, 1.0])  # projector axis, camera frame
    a = np.array([0.0, 0.0, 1.0])
    # Minimise |s a - (centre + u d)|: [a.a, -a.d; a.d, -d.d] (s, u) = (a.c, d.c).
    M = np.array([[1.0, -a @ d], [a @ d, -1.0]])
    try:
        s, _ = np.linalg.solve(M, [a @ centre, d @ centre])
    except np.linalg.LinAlgError:
        s = np.nan
    if not (np.isfinite(s) and s > 1e-3 * np.linalg.norm(t)):
        s = 3.0 * float(np.linalg.norm(t))
    return float(s)
