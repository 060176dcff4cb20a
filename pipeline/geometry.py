"""Lens model and rig frames, shared by the pipeline and the virtual rig.

Pinhole + Brown distortion exactly as OpenCV's ``cv2.projectPoints`` (5 coefficients
k1, k2, p1, p2, k3), in numpy because it is ~5x faster than OpenCV for large arrays
and is needed inside iterative triangulation. Pixel centres are at integer
coordinates (OpenCV).
"""

from __future__ import annotations

import numpy as np


def distort_normalized(xn: np.ndarray, yn: np.ndarray, dist: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Apply Brown distortion to normalised image coordinates.

    xn, yn : (...) float64, ideal normalised coordinates (X/Z, Y/Z).
    dist : (5,) k1, k2, p1, p2, k3.
    Returns distorted normalised coordinates, same shape.
    """
    k1, k2, p1, p2, k3 = dist
    r2 = xn * xn + yn * yn
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xy = xn * yn
    xd = xn * radial + 2.0 * p1 * xy + p2 * (r2 + 2.0 * xn * xn)
    yd = yn * radial + p1 * (r2 + 2.0 * yn * yn) + 2.0 * p2 * xy
    return xd, yd


def distort_with_jacobian(x: np.ndarray, y: np.ndarray, dist: np.ndarray):
    """Brown distortion of normalised coordinates and its Jacobian, in one pass.

    x, y : (...) float64 ideal normalised coordinates; dist : (5,).
    Returns xd, yd and the Jacobian terms jxx = ∂xd/∂x, jxy = ∂xd/∂y = ∂yd/∂x (the
    map's Jacobian is symmetric), jyy = ∂yd/∂y, each (...). Every Newton solve on the
    lens model (undistortion, the projector column surface) uses this one function.
    """
    k1, k2, p1, p2, k3 = dist
    x2, y2, xy = x * x, y * y, x * y
    r2 = x2 + y2
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    dradial = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)  # d radial / d r2
    xd = x * radial + 2.0 * p1 * xy + p2 * (r2 + 2.0 * x2)
    yd = y * radial + p1 * (r2 + 2.0 * y2) + 2.0 * p2 * xy
    jxx = radial + 2.0 * x2 * dradial + 2.0 * p1 * y + 6.0 * p2 * x
    jxy = 2.0 * xy * dradial + 2.0 * p1 * x + 2.0 * p2 * y
    jyy = radial + 2.0 * y2 * dradial + 6.0 * p1 * y + 2.0 * p2 * x
    return xd, yd, jxx, jxy, jyy


def project(points: np.ndarray, K: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Project points given in the device's own frame to pixels.

    points : (n, 3) float64, mm, device frame (z forward).
    K : (3, 3); dist : (5,).
    Returns (n, 2) float64 pixels (u, v); points with z <= 0 give NaN.
    """
    z = points[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = np.where(z > 0, 1.0 / z, np.nan)
    xd, yd = distort_normalized(points[:, 0] * inv, points[:, 1] * inv, dist)
    u = K[0, 0] * xd + K[0, 1] * yd + K[0, 2]
    v = K[1, 1] * yd + K[1, 2]
    return np.stack([u, v], axis=1)


def undistort_normalized(
    u: np.ndarray, v: np.ndarray, K: np.ndarray, dist: np.ndarray, iterations: int = 6
) -> tuple[np.ndarray, np.ndarray]:
    """Invert :func:`project`'s lens model: pixels to ideal normalised coordinates.

    u, v : (...) float64 pixels.
    Returns xn, yn : (...) float64 such that projecting (xn, yn, 1) gives (u, v).
    Newton steps on the exact model (quadratic convergence: 4-6 steps reach
    ~1e-12 for realistic lenses, where OpenCV's ``undistortPoints`` default of 5
    fixed-point iterations leaves ~1e-4 px). Callers that need a guarantee
    check by reprojection.
    """
    fx, s, cx = K[0, 0], K[0, 1], K[0, 2]
    fy, cy = K[1, 1], K[1, 2]
    yd = (v - cy) / fy
    xd = (u - cx - s * yd) / fx
    x, y = xd.copy(), yd.copy()
    for _ in range(iterations):
        fx_, fy_, j11, j12, j22 = distort_with_jacobian(x, y, dist)
        ex, ey = fx_ - xd, fy_ - yd
        inv_det = 1.0 / (j11 * j22 - j12 * j12)
        x = x - (j22 * ex - j12 * ey) * inv_det
        y = y - (j11 * ey - j12 * ex) * inv_det
    return x, y


def pixel_rays(u: np.ndarray, v: np.ndarray, K: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Unit ray directions, device frame, for pixel positions.

    u, v : (n,) float64 pixels. Returns (n, 3) float64 unit vectors.
    """
    xn, yn = undistort_normalized(u, v, K, dist)
    d = np.stack([xn, yn, np.ones_like(xn)], axis=1)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def turntable_basis(origin: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """Rows: the turntable frame's x, y, z axes in camera coordinates.

    z is ``axis``; x points from the origin toward the camera centre (the camera
    frame's origin), projected onto the table plane; y = z × x.
    Returns M : (3, 3) float64.
    """
    z = axis / np.linalg.norm(axis)
    to_cam = -np.asarray(origin, dtype=float)
    x = to_cam - np.dot(to_cam, z) * z
    n = np.linalg.norm(x)
    if n < 1e-9:
        raise ValueError("the camera centre lies on the turntable axis; the turntable frame is undefined")
    x /= n
    y = np.cross(z, x)
    return np.stack([x, y, z])


def rot_z(angle_deg: float) -> np.ndarray:
    """(3, 3) rotation by ``angle_deg`` counter-clockwise about +z."""
    a = np.deg2rad(angle_deg)
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def object_from_camera(origin: np.ndarray, axis: np.ndarray, angle_deg: float) -> np.ndarray:
    """4x4 matrix taking camera-frame points (mm) of a view at ``angle_deg`` to the object frame.

    ``X_obj = Rz(-angle) · M · (X_c - origin)`` (session format, Frames).
    """
    M = turntable_basis(origin, axis)
    R = rot_z(-angle_deg) @ M
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = -R @ np.asarray(origin, dtype=float)
    return T


def incidence_cosine(points: np.ndarray, normals: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """cos of the angle between each normal and the direction from its point to ``centre``.

    points, normals : (n, 3) float64, one frame (normals unit); centre : (3,) a device's
    centre (camera or projector) in that frame. Returns (n,) float64 in [-1, 1].
    """
    to_centre = centre - points
    return np.einsum("ij,ij->i", normals, to_centre) / np.maximum(np.linalg.norm(to_centre, axis=1), 1e-12)


def transform(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4x4 rigid transform to (n, 3) points."""
    return points @ T[:3, :3].T + T[:3, 3]
