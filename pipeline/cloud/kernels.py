"""The cloud stage's compiled kernels (``pipeline.jit``): the table triangulation, the
working-volume test and the two fused into one pass over a view's observations.

They live in one file because numba's cache (``cache=True``) is invalidated only by a
change to the file that defines a kernel, not to the functions it calls from other
files: a kernel here that inlines one defined elsewhere could run stale code. The
Python around them (tables, constants, fallbacks) is in ``triangulate``, ``volume`` and
``build``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from pipeline.jit import kernel

__all__ = [
    "CylinderShape",
    "FastConstants",
    "FastRig",
    "cylinder_block",
    "cylinder_test",
    "fast_point",
    "fast_points",
    "solve_and_crop",
]


# -- what the kernels take -------------------------------------------------------------------
# NamedTuples (numba passes them by value, read by field name: a field added or moved
# cannot shift the others). Every field of a constants tuple is a Python float, so numba
# sees one homogeneous float64 tuple, with no reference counting in the loops.


class FastConstants(NamedTuple):
    """The table solver's scalars (:func:`pipeline.cloud.triangulate.fast_rig` builds them)."""

    x0s: float  #: the camera table's first node, in segments (x0 / spacing)
    cam_inv: float  #: 1 / the camera table's node spacing, 1/px
    segments: float  #: the camera table's segments per row
    last_row: float  #: the camera's last row (rows - 1)
    columns: float  #: the projector's columns
    y0: float  #: the projector table's first ordinate (normalised)
    proj_inv: float  #: 1 / the projector table's node spacing (normalised)
    last_seg: float  #: the projector table's last segment (nodes - 2)
    row_lo: float  #: the projector rows a point may have (the image widened by the margin), px
    row_hi: float
    r00: float  #: R, projector_from_camera's rotation, row by row
    r01: float
    r02: float
    r10: float
    r11: float
    r12: float
    r20: float
    r21: float
    r22: float
    tx: float  #: t, projector_from_camera's translation, mm
    ty: float
    tz: float
    max_change: float  #: the most the ordinate may change between the passes (normalised)
    sign: float  #: sign(l1) over the whole camera, or 0 where it changes
    k1_sign: float  #: k1 * sign
    neg_limit: float  #: -(min_den + k0)
    k0: float  #: the error bound's |den| >= k1 z + k0 (1/mm and 1)
    k1: float
    sin2: float  #: sin^2 of the least angle between the ray and the column surface


class FastRig(NamedTuple):
    """The tables and constants :func:`fast_point` reads (``pipeline.cloud.tables``'s)."""

    coef: np.ndarray  #: (rows * segments, 11) float64: the camera rows' polynomials in x
    plane: np.ndarray  #: (columns * nodes, 3) float64: the first pass's tangent planes
    seg: np.ndarray  #: (columns * (nodes - 1), 7) float64: the second pass's rulings
    consts: FastConstants


class CylinderShape(NamedTuple):
    """The working volume as :func:`cylinder_test` takes it (camera frame)."""

    o0: float  #: the turntable's origin, mm
    o1: float
    o2: float
    a0: float  #: its axis (unit)
    a1: float
    a2: float
    r2_max: float  #: the squared radius, mm^2
    z_min: float  #: the bottom and the top, mm above the table top
    z_max: float


# -- the table triangulation -------------------------------------------------------------


@kernel(inline="always")
def fast_point(coef, plane, seg, k, x, y, c):
    """One observation through the tables: ``(xn, yn, z, certified)``.

    coef, plane, seg : :class:`FastRig`'s tables; k : its :class:`FastConstants`;
    x, y : float64 camera pixel; c : projector column (a non-whole column is not for the
    tables).
    Returns the ray ``(xn, yn, 1)``, the depth ``z`` (mm) and whether the point is
    certified; xn, yn, z are NaN where it is not (then it must go to
    :func:`pipeline.cloud.triangulate.triangulate_exact`).

    The operations are those of the whole-array numpy solver this replaced, in its order
    and without fused multiply-adds (the same bits); a check that fails ends the point
    early. Inlined into the calling kernel (a call per point would cost more than the
    point: 29 constants passed on the stack). The callers take the tables out of the
    :class:`FastRig` before their loops (no reference counting per point).
    """
    x0s, cam_inv, segments, last_row, columns = k.x0s, k.cam_inv, k.segments, k.last_row, k.columns
    y0, proj_inv, last_seg, row_lo, row_hi = k.y0, k.proj_inv, k.last_seg, k.row_lo, k.row_hi
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = k.r00, k.r01, k.r02, k.r10, k.r11, k.r12, k.r20, k.r21, k.r22
    tx, ty, tz = k.tx, k.ty, k.tz
    max_change, sign, k1_sign, neg_limit = k.max_change, k.sign, k.k1_sign, k.neg_limit
    k0, k1, sin2 = k.k0, k.k1, k.sin2
    nan = np.nan
    c = float(c)
    # -- the camera ray: the row's polynomial in x (an integer row of the image) --------
    if not (np.floor(y) == y and y >= 0.0 and y <= last_row):
        return nan, nan, nan, False
    u = x * cam_inv - x0s
    k = np.floor(u)
    if not (k >= 0.0 and k < segments):
        return nan, nan, nan, False
    if not (np.floor(c) == c and c >= 0.0 and c <= columns - 1.0):
        return nan, nan, nan, False
    i = int(y * segments + k)
    u = u - k
    xn = (((coef[i, 4] * u + coef[i, 3]) * u + coef[i, 2]) * u + coef[i, 1]) * u + coef[i, 0]
    yn = (((coef[i, 9] * u + coef[i, 8]) * u + coef[i, 7]) * u + coef[i, 6]) * u + coef[i, 5]
    # -- the ray in the projector frame: A = R (xn, yn, 1) ---------------------------
    ax = xn * r00 + yn * r01 + r02
    ay = xn * r10 + yn * r11 + r12
    az = xn * r20 + yn * r21 + r22
    # -- pass 1: the tangent plane at the node nearest the ordinate of the segment's
    # rays at the nominal depth (coef[:, 10] = node * columns) -----------------------
    j = int(c + coef[i, 10])
    w = plane[j, 0] * xn + plane[j, 1] * yn + plane[j, 2]  # 1 / z1
    py1 = (w * ty + ay) / (w * tz + az)
    # -- pass 2: the tangent plane along the ruling through py1 ----------------------
    u = (py1 - y0) * proj_inv
    k = np.floor(u)
    # Off the table the point cannot be certified (the rows checked below lie a node
    # inside it, farther than max_change).
    if not (k >= 0.0 and k <= last_seg):
        return nan, nan, nan, False
    j = int(k * columns + c)
    u = u - k
    g = ((seg[j, 3] * u + seg[j, 2]) * u + seg[j, 1]) * u + seg[j, 0]
    s = (seg[j, 6] * u + seg[j, 5]) * u + seg[j, 4]
    den = s * ay + g * az - ax
    z = (tx - (s * ty + g * tz)) / den
    # -- checks --------------------------------------------------------------------
    if not (z > 0.0):  # in front of the camera
        return nan, nan, nan, False
    if sign != 0.0:
        # Orientation (the exact solver's du/dpx > 0 along the epipolar line:
        # den * l1 < 0), angle (den^2 >= sin^2 |n|^2 |A|^2) and the error bound
        # in one (conservative) test: -sign(l1) den >= min_den + k0 + k1 z.
        if not ((z * k1_sign + den) * sign <= neg_limit):
            return nan, nan, nan, False
    else:  # l1 changes sign over the camera: orientation, angle and bound point by point
        if not (abs(den) >= z * k1 + k0):
            return nan, nan, nan, False
        if not ((ax * tz - az * tx) * den < 0.0):
            return nan, nan, nan, False
        # den^2 >= sin^2 (1 + s^2 + g^2) (1 + xn^2 + yn^2)
        if not (den * den >= (xn * xn + yn * yn + 1.0) * (s * s + g * g + 1.0) * sin2):
            return nan, nan, nan, False
    zp = z * az + tz
    if not (zp > 0.0):  # in front of the projector
        return nan, nan, nan, False
    py2 = (z * ay + ty) / zp
    if not (py2 >= row_lo and py2 <= row_hi):  # inside the widened image
        return nan, nan, nan, False
    if not (abs(py2 - py1) <= max_change):  # certified
        return nan, nan, nan, False
    return xn, yn, z, True


@kernel
def fast_points(rig, x, y, column, points, certified) -> None:
    """:func:`fast_point` over observations: rig : :class:`FastRig`; points (n, 3) out
    (NaN where not certified) and certified (n,) out."""
    coef, plane, seg, consts = rig.coef, rig.plane, rig.seg, rig.consts
    for n in range(x.size):
        xn, yn, z, ok = fast_point(coef, plane, seg, consts, x[n], y[n], column[n])
        certified[n] = ok
        points[n, 0] = z * xn
        points[n, 1] = z * yn
        points[n, 2] = z


# -- the working volume -------------------------------------------------------------------


@kernel(inline="always")
def cylinder_test(X, Y, Z, shape):
    """One point (camera frame, mm) against the cylinder: ``(inside, far, below, above)``.

    shape : :class:`CylinderShape` (:attr:`pipeline.cloud.volume.Cylinder.shape`). A point
    not finite is none of the four; one too far is only ``far``.
    """
    o0, o1, o2, a0, a1, a2 = shape.o0, shape.o1, shape.o2, shape.a0, shape.a1, shape.a2
    r2_max, z_min, z_max = shape.r2_max, shape.z_min, shape.z_max
    d0, d1, d2 = X - o0, Y - o1, Z - o2
    h = d0 * a0 + d1 * a1 + d2 * a2  # height above the table
    r2 = d0 * d0 + d1 * d1 + d2 * d2 - h * h  # squared distance from the axis
    # A coordinate not finite makes |d|^2 and so r2 not finite (and r2 finite means
    # every d, so h, is).
    if not np.isfinite(r2):
        return False, False, False, False
    if r2 > r2_max:
        return False, True, False, False
    below, above = h < z_min, h > z_max
    return not (below or above), False, below, above


@kernel
def cylinder_block(X, Y, Z, shape, keep, counts) -> None:
    """:func:`cylinder_test` over points: keep (k,) out, counts (3,) int64 added to."""
    for n in range(keep.size):
        inside, far, below, above = cylinder_test(X[n], Y[n], Z[n], shape)
        keep[n] = inside
        counts[0] += far
        counts[1] += below
        counts[2] += above


# -- both, fused ----------------------------------------------------------------------------


@kernel
def solve_and_crop(rig, x, y, column, shape, points, keep, redo, counts):
    """Triangulate every observation through the tables and crop it, in one pass.

    rig : :class:`FastRig` (:func:`pipeline.cloud.triangulate.fast_rig`'s); x, y : (n,)
    float64; column : (n,) (as :func:`pipeline.cloud.triangulate.kernel_columns` gives);
    shape : the :class:`CylinderShape` (one without bounds keeps every certified point).
    Writes the kept points (camera frame, mm) to points (n, 3) and their indices to
    keep (n,), the uncertified observations' indices to redo (n,) (both ascending), and
    adds the outside points to counts (3,) int64 (outside_radius, below, above).
    Returns (kept, uncertified): how many of keep's and redo's entries are written.

    Every row is written and the counts advance by the tests (no branches around the
    stores: with them numba keeps the tables' reference counting in the loop, ~1.7x
    slower).
    """
    coef, plane, seg, consts = rig.coef, rig.plane, rig.seg, rig.consts
    m = r = far_n = below_n = above_n = 0
    for n in range(x.size):
        xn, yn, z, ok = fast_point(coef, plane, seg, consts, x[n], y[n], column[n])
        X = z * xn
        Y = z * yn
        # An uncertified point is NaN here: none of the four.
        inside, far, below, above = cylinder_test(X, Y, z, shape)
        points[m, 0] = X
        points[m, 1] = Y
        points[m, 2] = z
        keep[m] = n
        m += inside
        redo[r] = n
        r += not ok
        far_n += far
        below_n += below
        above_n += above
    counts[0] += far_n
    counts[1] += below_n
    counts[2] += above_n
    return m, r
