"""Per-calibration lookup tables of the fast triangulation (``triangulate``).

Built once per calibration (and projector row margin) in ~10 ms and cached in memory,
so the views of a session share them.

**Camera rows** (:class:`CameraTable`). Observations lie on integer camera rows. Along
one row the ideal normalised position ``(xn, yn)`` of a pixel is a smooth function of the
sub-pixel column ``x``; the table holds it as a piecewise cubic Hermite polynomial per
row, nodes every :data:`CAMERA_SPACING_PX` pixels, with values and derivatives exact at
the nodes (one Newton step of the Brown model from a coarse interpolation). It is within
~4e-11 (normalised, ~1e-7 px) of the exact inverse of the lens model; the table measures
its own error at segment midpoints, where a cubic's error peaks.

**Projector columns** (:class:`ProjectorTable`). Column ``c`` lit the points whose
distorted ``u`` is ``c``; in the projector's ideal normalised plane that is a curve
``px = f_c(py)``, in space the cone of rays from the projector centre through it. A
cone's tangent plane is the same all along a ruling, ``-X + s Y + g Z = 0`` in the
projector frame with ``s = f_c'(py)`` and ``g = f_c(py) - py s``, so intersecting a camera
ray with the tangent plane at the ruling through ``py`` is exact when ``py`` is the
ordinate of the intersection, and off only to second order otherwise. The table holds
``f_c`` per column at nodes :data:`PROJECTOR_SPACING` apart in ``py`` (solved by
Newton's method on the exact model, derivatives by the implicit function theorem), as
cubics of ``g`` and quadratics of ``s`` per segment, and each node's tangent plane in the
camera frame for the first, coarse pass.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Iterable

import numpy as np

from pipeline.geometry import distort_normalized, distort_with_jacobian, undistort_normalized
from pipeline.session import Calibration

#: Camera table: node spacing along a row, pixels. 32 px leaves ~4e-11 (normalised).
CAMERA_SPACING_PX = 32.0
#: Projector table: largest node spacing in ``py`` (normalised). 0.01 leaves ~5e-12.
PROJECTOR_SPACING = 0.01
#: The tables must interpolate within these (normalised units); a finer table is built
#: otherwise (a lens far stronger than usual).
CAMERA_MAX_ERROR = 1e-10
PROJECTOR_MAX_ERROR = 1e-11
#: Rows (camera) and columns (projector) per chunk while building: keeps temporaries small.
_CHUNK = 8192


@dataclass(frozen=True)
class CameraTable:
    """Piecewise quartic ``(xn, yn)(x)`` per integer camera row.

    Segment ``j`` of row ``r`` covers ``x`` in ``[x0 + j h, x0 + (j + 1) h)``; with
    ``t = (x - x0) / h - j`` its values are ``a0 + t (a1 + t (a2 + t (a3 + t a4)))``, the
    coefficients of ``xn`` in ``coef[r * segments + j, 0:5]`` and of ``yn`` in ``5:10``;
    ``coef[:, 10]`` is the projector node ``k`` of the first pass for the segment's rays,
    times the projector's width (set by :func:`rig_tables`). ``ray_norm2`` bounds ``1 + xn^2 + yn^2`` over the table.

    The polynomial is the cubic Hermite interpolant of exact node values and slopes plus
    ``c4 t^2 (1 - t)^2``, its leading error term, with the fourth derivative taken from
    the neighbouring segments' cubics: that takes the error from ~4e-11 to ~1e-12.
    """

    x0: float
    inv_spacing: float
    segments: int
    rows: int
    coef: np.ndarray  # (rows * segments, 11) float64
    max_error: float  # measured at segment midpoints, normalised units
    ray_norm2: float
    #: (xn, yn) at the nodes, (rows, segments + 1) each.
    nodes: tuple[np.ndarray, np.ndarray]
    #: (xn, yn) of the table's outline (its first and last rows and node columns).
    outline: np.ndarray


@dataclass(frozen=True)
class ProjectorTable:
    """Column curves ``px = f_c(py)`` of the projector and their tangent planes.

    Nodes ``py_k = y0 + k h`` (``k = 0 … nodes - 1``). ``seg[k * columns + c]`` holds,
    in ``t = (py - py_k) / h`` on ``[py_k, py_k+1)``, the cubic of ``g`` (columns 0-3, from
    the constant term) and the quadratic of ``s`` (4-6). ``plane[k * columns + c]`` holds the
    node's tangent plane in the camera frame, ``e`` with ``1 / z = e · (xn, yn, 1)`` on the
    camera ray ``z (xn, yn, 1)``. Columns the table cannot vouch for (a folded lens model)
    are NaN. ``rows`` is the range of ``py`` in which every column lies inside the
    projector image widened by the row margin; ``plane_norm2`` bounds ``1 + s^2 + g^2``.
    """

    y0: float
    inv_spacing: float
    nodes: int
    columns: int
    plane: np.ndarray  # (columns * nodes, 3) float64
    seg: np.ndarray  # (columns * (nodes - 1), 7) float64
    rows: tuple[float, float]
    plane_norm2: float
    curvature: float  # max |f_c''| over the table
    max_error: float  # measured at segment midpoints, normalised units
    nominal: tuple[float, float]  # (t_y / z0, t_z / z0): the first pass's ordinate at depth z0


@dataclass(frozen=True)
class RigTables:
    camera: CameraTable
    projector: ProjectorTable
    #: +1 or -1 where ``l1 = t_z A_x - t_x A_z`` (A = R (xn, yn, 1)) has that sign over the
    #: whole camera table, 0 where it changes sign (then every point checks its own).
    l1_sign: int


def rig_tables(calib: Calibration, projector_row_margin_px: float) -> RigTables:
    """The tables of ``calib`` (cached by the calibration's numbers and the margin)."""
    cam, proj, pose = calib.camera, calib.projector, calib.projector_from_camera
    key = (
        cam.width,
        cam.height,
        *cam.K_array.ravel(),
        *cam.dist_array,
        proj.width,
        proj.height,
        *proj.K_array.ravel(),
        *proj.dist_array,
        *pose.R_array.ravel(),
        *pose.t_array,
        projector_row_margin_px,
    )
    return _rig_tables(tuple(float(v) for v in key))


@functools.lru_cache(maxsize=8)
def _rig_tables(key: tuple[float, ...]) -> RigTables:
    v = np.asarray(key)
    cw, ch, Kc, dc = int(v[0]), int(v[1]), v[2:11].reshape(3, 3), v[11:16]
    pw, ph, Kp, dp = int(v[16]), int(v[17]), v[18:27].reshape(3, 3), v[27:32]
    R, t, margin = v[32:41].reshape(3, 3), v[41:44], float(v[44])
    camera = camera_table(Kc, dc, cw, ch)
    projector = projector_table(Kp, dp, pw, ph, R, t, margin)
    # The first pass's node for each camera segment: the ordinate at the nominal depth
    # of the ray through the segment's middle (near enough: the mean of its ends).
    nx, ny = camera.nodes
    xm, ym = 0.5 * (nx[:, :-1] + nx[:, 1:]), 0.5 * (ny[:, :-1] + ny[:, 1:])
    n1, n2 = projector.nominal
    with np.errstate(invalid="ignore", divide="ignore"):
        py = (R[1, 0] * xm + R[1, 1] * ym + (R[1, 2] + n1)) / (R[2, 0] * xm + R[2, 1] * ym + (R[2, 2] + n2))
        k = np.rint((py - projector.y0) * projector.inv_spacing)
    camera.coef[:, 10] = np.clip(np.nan_to_num(k, nan=0.0), 0, projector.nodes - 1).ravel() * projector.columns
    L = t[2] * R[0] - t[0] * R[2]  # l1 = L . (xn, yn, 1)
    o = camera.outline
    with np.errstate(invalid="ignore"):
        l1 = L[0] * o[:, 0] + L[1] * o[:, 1] + L[2]
        # l1 is linear in (xn, yn), so its extremes over the table lie on the outline.
        sign = 0
        if np.isfinite(l1).all() and np.abs(l1).min() > 1e-6 * np.abs(L).max():
            sign = int(np.sign(l1[0])) if (np.sign(l1) == np.sign(l1[0])).all() else 0
    return RigTables(camera=camera, projector=projector, l1_sign=sign)


# -- the camera -------------------------------------------------------------------------


def camera_table(
    K: np.ndarray, dist: np.ndarray, width: int, height: int, spacing: float = CAMERA_SPACING_PX
) -> CameraTable:
    """Build the per-row table (~5 ms for 2048 x 1536); halves the spacing if needed."""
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
    # First guess: cubic interpolation of an exact coarse grid (error ~1e-9), then a
    # Newton step on the exact model (error ~1e-17).
    coarse = 2.0 * spacing
    gx = np.arange(xs[0] - coarse, xs[-1] + 2 * coarse, coarse)
    gy = np.arange(-coarse, height - 1 + 2 * coarse, coarse)
    cxn, cyn = undistort_normalized(gx[None, :], gy[:, None], K, dist, iterations=12)
    ix, wx = _cubic_taps(gx, xs)
    # Along x first (to the fine columns), on every coarse row: (len(gy), segments + 1).
    cxn = _sum_of(w * cxn[:, i] for i, w in zip(ix, wx))
    cyn = _sum_of(w * cyn[:, i] for i, w in zip(ix, wx))
    coef = np.zeros((height, segments, 11))
    node_x, node_y = np.empty((height, segments + 1)), np.empty((height, segments + 1))
    worst_step = 0.0
    rows_per_chunk = max(1, _CHUNK // (segments + 1))
    for r0 in range(0, height, rows_per_chunk):
        ys = np.arange(r0, min(height, r0 + rows_per_chunk), dtype=np.float64)
        iy, wy = _cubic_taps(gy, ys)
        xn = _sum_of(w[:, None] * cxn[i] for i, w in zip(iy, wy))
        yn = _sum_of(w[:, None] * cyn[i] for i, w in zip(iy, wy))
        yd = ((ys - cy) / fy)[:, None]
        xd = (xs - cx - skew * yd) / fx
        for _ in range(8):  # one step normally; more only for a lens far stronger than usual
            nx, ny, jinv = _undistort_step(xn, yn, xd, yd, dist)
            with np.errstate(invalid="ignore"):
                step = np.maximum(np.abs(nx - xn), np.abs(ny - yn))
                more = bool((step > 1e-9).any())
            xn, yn = nx, ny
            if not more:
                break
        with np.errstate(invalid="ignore"):
            unconverged = ~(step <= 1e-9)
            if unconverged.any():
                xn[unconverged] = yn[unconverged] = np.nan
            worst_step = max(worst_step, float(np.nanmax(step, initial=0.0)))
        # d(xn, yn)/dx = J^-1 (1/fx, 0), scaled to one segment.
        mx, my = jinv[0] * (spacing / fx), jinv[1] * (spacing / fx)
        out = coef[r0 : r0 + len(ys)]
        _hermite(xn[:, :-1], xn[:, 1:], mx[:, :-1], mx[:, 1:], out[..., 0:4])
        _hermite(yn[:, :-1], yn[:, 1:], my[:, :-1], my[:, 1:], out[..., 5:9])
        _quartic_correction(out[..., 0:5])
        _quartic_correction(out[..., 5:10])
        node_x[r0 : r0 + len(ys)], node_y[r0 : r0 + len(ys)] = xn, yn
    # Check at segment midpoints of some rows (where the cubic's error peaks).
    rows = np.unique(np.r_[np.arange(0, height, 64), height - 1])
    mid = 0.5 * (xs[:-1] + xs[1:])
    ex, ey = undistort_normalized(mid[None, :], rows[:, None].astype(np.float64), K, dist, iterations=8)
    c = coef[rows]
    ix_ = c[..., 0] + 0.5 * (c[..., 1] + 0.5 * (c[..., 2] + 0.5 * (c[..., 3] + 0.5 * c[..., 4])))
    iy_ = c[..., 5] + 0.5 * (c[..., 6] + 0.5 * (c[..., 7] + 0.5 * (c[..., 8] + 0.5 * c[..., 9])))
    with np.errstate(invalid="ignore"):
        err = np.maximum(np.abs(ix_ - ex), np.abs(iy_ - ey))
        ok = np.isfinite(ex) & np.isfinite(ey)  # far outside a strong lens: no reference
        max_error = float(err[ok].max()) if ok.any() else np.inf
        if np.isnan(max_error) or np.isnan(coef).all():
            max_error = np.inf
        norm2 = 1.0 + node_x * node_x + node_y * node_y
        # A cubic can overshoot its nodes a little; 1e-6 is ample for these curves.
        ray_norm2 = float(np.nanmax(norm2)) * (1.0 + 1e-6) if np.isfinite(norm2).any() else np.inf
    outline = np.concatenate(
        [
            np.stack([node_x[0], node_y[0]], 1),
            np.stack([node_x[-1], node_y[-1]], 1),
            np.stack([node_x[:, 0], node_y[:, 0]], 1),
            np.stack([node_x[:, -1], node_y[:, -1]], 1),
        ]
    )
    return CameraTable(
        x0=float(x0),
        inv_spacing=1.0 / spacing,
        segments=segments,
        rows=height,
        coef=coef.reshape(height * segments, 11),
        max_error=max_error,
        ray_norm2=ray_norm2,
        nodes=(node_x, node_y),
        outline=outline,
    )


def _undistort_step(x, y, xd, yd, dist):
    """One Newton step of ``distort(x, y) = (xd, yd)``; also the Jacobian's inverse.

    Returns x, y and (J^-1_xx, J^-1_yx, J^-1_yy) at the starting point.
    """
    fx, fy, j11, j12, j22 = distort_with_jacobian(x, y, dist)
    ex, ey = fx - xd, fy - yd
    inv_det = 1.0 / (j11 * j22 - j12 * j12)
    i11, i12, i22 = j22 * inv_det, -j12 * inv_det, j11 * inv_det
    return x - (i11 * ex + i12 * ey), y - (i12 * ex + i22 * ey), (i11, i12, i22)


def _sum_of(terms: Iterable[np.ndarray]) -> np.ndarray:
    """The terms added in order (``sum`` of arrays, typed as the array it is)."""
    it = iter(terms)
    total = next(it)
    for term in it:
        total = total + term
    return total


def _cubic_taps(nodes: np.ndarray, at: np.ndarray):
    """4-point Lagrange interpolation on uniform ``nodes``: 4 index and 4 weight arrays."""
    h = nodes[1] - nodes[0]
    u = (at - nodes[0]) / h
    i = np.clip(np.floor(u).astype(np.intp), 1, len(nodes) - 3)
    t = u - i
    w = (
        -t * (t - 1) * (t - 2) / 6,
        (t + 1) * (t - 1) * (t - 2) / 2,
        -(t + 1) * t * (t - 2) / 2,
        (t + 1) * t * (t - 1) / 6,
    )
    return (i - 1, i, i + 1, i + 2), w


def _quartic_correction(a) -> None:
    """Add ``c4 t^2 (1 - t)^2`` to cubics ``a`` (rows, segments, 5; a4 = 0 on entry).

    A cubic Hermite interpolant errs by ``f^(4) / 24 t^2 (1 - t)^2`` (in t); the third
    derivative of each segment's cubic is ``6 a3``, so ``f^(4)`` is the difference of
    the neighbours' (at either end, the next segment in's).
    """
    a3 = a[..., 3]
    d = np.empty_like(a3)
    d[:, 1:-1] = 0.5 * (a3[:, 2:] - a3[:, :-2])
    d[:, 0], d[:, -1] = d[:, 1], d[:, -2]
    c4 = 0.25 * d  # 6 d / 24
    a[..., 2] += c4
    a[..., 3] -= 2.0 * c4
    a[..., 4] = c4


def _hermite(f0, f1, m0, m1, out) -> None:
    """Cubic Hermite coefficients (a0 … a3 in the last axis of ``out``) in ``t`` in [0, 1]."""
    out[..., 0] = f0
    out[..., 1] = m0
    out[..., 2] = 3.0 * (f1 - f0) - 2.0 * m0 - m1
    out[..., 3] = 2.0 * (f0 - f1) + m0 + m1


# -- the projector ----------------------------------------------------------------------


def projector_table(
    K: np.ndarray,
    dist: np.ndarray,
    width: int,
    height: int,
    R: np.ndarray,
    t: np.ndarray,
    margin: float,
    spacing: float = PROJECTOR_SPACING,
) -> ProjectorTable:
    """Build the column table (~3 ms for 800 columns); halves the spacing if needed."""
    while True:
        table = _projector_table(K, dist, width, height, R, t, margin, spacing)
        if table.max_error <= PROJECTOR_MAX_ERROR or spacing <= 1e-3:
            return table
        spacing /= 2.0


def _projector_table(K, dist, width, height, R, t, margin, spacing) -> ProjectorTable:
    fy, cy = K[1, 1], K[1, 2]
    v_lo, v_hi = -margin, height - 1 + margin
    columns = np.arange(width, dtype=np.float64)
    # Where each column leaves the widened image: py of the pixels (c, v_lo) and (c, v_hi).
    limits = np.empty((width, 2))
    for k, vv in enumerate((v_lo, v_hi)):
        pxn, limits[:, k] = undistort_normalized(columns, np.full(width, vv), K, dist, iterations=8)
        pu, pv = _project_normalized(pxn, limits[:, k], K, dist)
        with np.errstate(invalid="ignore"):
            limits[~((np.abs(pu - columns) < 1e-8) & (np.abs(pv - vv) < 1e-8)), k] = np.nan
    lo, hi = np.nanmin(limits[:, 0]), np.nanmax(limits[:, 1])
    if not (np.isfinite(lo) and np.isfinite(hi) and hi > lo):
        lo, hi = (v_lo - cy) / fy, (v_hi - cy) / fy
    nodes = int(np.ceil((hi - lo) / spacing)) + 3
    h = (hi - lo) / (nodes - 3)
    y0 = lo - h  # one node of margin on either side
    ys = y0 + h * np.arange(nodes)
    f, gx, gy, jxy, jyy = _solve_columns(columns[:, None], ys[None, :], K, dist)
    s = -gy / gx  # the implicit function theorem on u(f(py), py) = c
    # The row check needs v to grow along each column, and the model not to fold over
    # (du/dpx > 0): where either fails inside the widened image, or the column's limits
    # are unknown, the column is left to the exact solver.
    with np.errstate(invalid="ignore"):
        dv = fy * (jxy * s + jyy)
        inside = (ys >= limits[:, :1] - h) & (ys <= limits[:, 1:] + h)
        bad = ~(gx > 0) | ~(dv > 0) | ~np.isfinite(f)
        sound = ~(inside & bad).any(axis=1) & np.isfinite(limits).all(axis=1)
    f[~sound] = np.nan
    s[~sound] = np.nan
    g = f - ys * s
    # Node planes in the camera frame: n = (-1, s, g) (projector frame), n . (R X + t) = 0
    # gives 1 / z = (R^T n) . D / q with q = -n . t.
    q = t[0] - s * t[1] - g * t[2]
    with np.errstate(divide="ignore", invalid="ignore"):
        plane = np.stack([(-R[0, i] + s * R[1, i] + g * R[2, i]) / q for i in range(3)], axis=-1)
    a = np.empty((width, nodes - 1, 4))
    _hermite(f[:, :-1], f[:, 1:], h * s[:, :-1], h * s[:, 1:], a)
    # g(t) = f(t) - py(t) f'(t) / h with py = py_k + h t, as a cubic in t; s(t) = f'(t) / h.
    ck = (ys[:-1] / h)[None, :]
    seg = np.stack(
        [
            a[..., 0] - ck * a[..., 1],
            -2.0 * ck * a[..., 2],
            -a[..., 2] - 3.0 * ck * a[..., 3],
            -2.0 * a[..., 3],
            a[..., 1] / h,
            2.0 * a[..., 2] / h,
            3.0 * a[..., 3] / h,
        ],
        axis=-1,
    )
    with np.errstate(invalid="ignore"):
        curv = np.maximum(np.abs(2 * a[..., 2]), np.abs(2 * a[..., 2] + 6 * a[..., 3])) / (h * h)
        curvature = float(np.nanmax(curv)) if np.isfinite(curv).any() else np.inf
        n2 = 1.0 + s * s + g * g
        plane_norm2 = float(np.nanmax(n2[inside])) * (1.0 + 1e-6) if np.isfinite(n2[inside]).any() else np.inf
    # Check at segment midpoints of some columns.
    cols = np.unique(np.r_[np.arange(0, width, 16), width - 1])
    mid = 0.5 * (ys[:-1] + ys[1:])
    exact = _solve_columns(columns[cols, None], mid[None, :], K, dist)[0]
    ac = a[cols]
    approx = ac[..., 0] + 0.5 * (ac[..., 1] + 0.5 * (ac[..., 2] + 0.5 * ac[..., 3]))
    with np.errstate(invalid="ignore"):
        within = (mid >= limits[cols, :1] - h) & (mid <= limits[cols, 1:] + h) & sound[cols, None]
        diff = np.abs(approx - exact)[within]
    max_error = float(diff.max()) if diff.size else 0.0
    if np.isnan(max_error) or not sound.any():
        max_error = np.inf
    good = limits[sound]
    rows = (float(good[:, 0].max()), float(good[:, 1].min())) if sound.any() else (np.inf, -np.inf)
    z0 = _nominal_depth(R, t)
    return ProjectorTable(
        y0=float(y0),
        inv_spacing=1.0 / h,
        nodes=nodes,
        columns=width,
        plane=np.ascontiguousarray(plane.transpose(1, 0, 2)).reshape(nodes * width, 3),
        seg=np.ascontiguousarray(seg.transpose(1, 0, 2)).reshape((nodes - 1) * width, 7),
        rows=rows,
        plane_norm2=plane_norm2,
        curvature=curvature,
        max_error=max_error,
        nominal=(float(t[1] / z0), float(t[2] / z0)),
    )


def _solve_columns(c, py, K, dist, iterations: int = 12):
    """Solve ``u(px, py) = c`` for px (Newton on the exact Brown model, broadcast arrays).

    Returns px and, at the last iterate but one (~1e-12 away: ample for derivatives),
    du/dpx, du/dpy, d yd/d px and d yd/d py. Quadratic convergence: once every step
    is below 1e-8 the error left after it is ~1e-17.
    """
    fx, skew, cx = K[0, 0], K[0, 1], K[0, 2]
    px = (c - cx - skew * py) / fx
    for _ in range(iterations):
        u, gx, gy, jxy, jyy = _column_terms(px, py, K, dist)
        step = (u - c) / gx
        px = px - step
        with np.errstate(invalid="ignore"):
            if not (np.abs(step) > 1e-8).any():
                break
    with np.errstate(invalid="ignore"):
        px[~(np.abs(step) <= 1e-8)] = np.nan
    return px, gx, gy, jxy, jyy


def _column_terms(px, py, K, dist):
    """Distorted u and the Jacobian terms of the projector model at (px, py)."""
    fx, skew = K[0, 0], K[0, 1]
    xd, yd, jxx, jxy, jyy = distort_with_jacobian(px, py, dist)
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
    # Minimise |s a - (centre + u d)| over s, u with a = (0, 0, 1).
    a_d = d[2]
    det = a_d * a_d - 1.0
    s = (-centre[2] + a_d * (d @ centre)) / det if abs(det) > 1e-12 else np.nan
    if not (np.isfinite(s) and s > 1e-3 * np.linalg.norm(t)):
        s = 3.0 * float(np.linalg.norm(t))
    return float(s)
