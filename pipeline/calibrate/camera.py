"""Chessboard corners in a white image, and a camera's intrinsics from them (OpenCV).

Corners come back in one canonical order so that every view labels the board the same way
(the turntable fit compares the board's pose across views): rows of ``inner[0]`` corners,
the board's x axis from corner 0 to corner 1 and its y axis from corner 0 to corner
``inner[0]`` turning clockwise in the image (the printed side faces the camera), and, for
boards whose two far corners differ in colour (``inner[0] + inner[1]`` odd, such as 9 × 6),
the square diagonally inside corner 0 (and so the one outside it) is the dark one.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np

CornerMethod = Literal["sb", "classic"]


def to_uint8(image: np.ndarray) -> np.ndarray:
    """A grey image as uint8 (16-bit and float images scaled by their 99.9th percentile)."""
    img = np.asarray(image)
    if img.dtype == np.uint8:
        return img
    a = np.nan_to_num(img.astype(np.float32))
    top = float(np.percentile(a, 99.9)) if a.size else 1.0
    if img.dtype != np.uint16 and top <= 255.0:
        top = 255.0
    return np.clip(a * (255.0 / max(top, 1e-6)), 0, 255).astype(np.uint8)


def _sample(img: np.ndarray, p: np.ndarray) -> float:
    """Mean grey level in a 3 × 3 neighbourhood of point p (x, y), or NaN outside the image."""
    x, y = int(round(p[0])), int(round(p[1]))
    h, w = img.shape
    if not (1 <= x < w - 1 and 1 <= y < h - 1):
        return float("nan")
    return float(img[y - 1 : y + 2, x - 1 : x + 2].mean())


def canonical_order(corners: np.ndarray, inner: tuple[int, int], image: np.ndarray) -> np.ndarray:
    """Reorder detected corners (n, 2) into the module's canonical labelling."""
    nx, ny = inner
    c = corners.reshape(ny, nx, 2).copy()
    dx, dy = c[0, 1] - c[0, 0], c[1, 0] - c[0, 0]
    if dx[0] * dy[1] - dx[1] * dy[0] < 0:  # mirrored labelling: flip each row
        c = c[:, ::-1]
    if (nx + ny) % 2 == 1:
        dx, dy = c[0, 1] - c[0, 0], c[1, 0] - c[0, 0]
        ex, ey = c[-1, -1] - c[-1, -2], c[-1, -1] - c[-2, -1]
        # The squares just inside the two far corners (the outer ones may be cut off or badly lit).
        first = _sample(image, c[0, 0] + 0.5 * (dx + dy))
        last = _sample(image, c[-1, -1] - 0.5 * (ex + ey))
        if np.isfinite(first) and np.isfinite(last) and first > last:
            c = c[::-1, ::-1]  # turned by 180°
    return c.reshape(-1, 2)


#: ``findChessboardCornersSB``'s flag sets, tried in turn until one finds the board.
SB_FLAGS = (
    cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY,
    cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY,
)


def find_corners(image: np.ndarray, inner: tuple[int, int], method: CornerMethod = "classic") -> np.ndarray | None:
    """Inner chessboard corners in a grey (white-pattern) image, canonical order.

    image : (H, W) uint8/uint16/float; inner : (columns, rows) of inner corners.
    method : "sb" (``findChessboardCornersSB``, its own sub-pixel fit) or "classic"
        (``findChessboardCorners`` + ``cornerSubPix``).
    Returns (n, 2) float64 pixel coordinates (OpenCV centres) or None if the board is not found.
    """
    img = to_uint8(image)
    if method == "sb":
        found, corners = False, None
        # Without NORMALIZE_IMAGE first (the virtual rig's boards); with it, a board whose
        # squares' contrast varies across the image (SLStudio's calseq2, seen obliquely on a
        # mean-of-fringes image) is found where the plain search fails.
        for flags in SB_FLAGS:
            found, corners = cv2.findChessboardCornersSB(img, inner, flags=flags)
            if found:
                break
    elif method == "classic":
        found, corners = cv2.findChessboardCorners(
            img, inner, flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
        )
        if found:
            spacing = np.median(np.linalg.norm(np.diff(corners.reshape(-1, 2), axis=0), axis=1))
            half = int(np.clip(round(spacing * 0.3), 3, 11))
            corners = cv2.cornerSubPix(
                img, corners, (half, half), (-1, -1), (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-4)
            )
    else:
        raise ValueError(f"unknown corner method {method!r}")
    if not found or corners is None or len(corners) != inner[0] * inner[1]:
        return None
    return canonical_order(corners.reshape(-1, 2).astype(np.float64), inner, img)


@dataclass
class DeviceFit:
    """Intrinsics of one device from board views, and each view's board pose and residual.

    K : (3, 3) px; dist : (5,) k1, k2, p1, p2, k3; rms : px over every corner of the kept views;
    rvecs, tvecs : per kept view, board → device (Rodrigues, mm); view_rms : (n_views,) px.
    """

    K: np.ndarray
    dist: np.ndarray
    rms: float
    rvecs: list[np.ndarray]
    tvecs: list[np.ndarray]
    view_rms: np.ndarray


def calibration_flags(fix_k3: bool = True, zero_distortion: bool = False) -> int:
    """OpenCV flags: k3 fixed at 0 by default (free, it trades off against k2 on a few views)."""
    flags = cv2.CALIB_FIX_K3 if fix_k3 else 0
    if zero_distortion:
        flags |= cv2.CALIB_FIX_K1 | cv2.CALIB_FIX_K2 | cv2.CALIB_FIX_K3 | cv2.CALIB_ZERO_TANGENT_DIST
    return flags


def view_errors(
    object_points: list[np.ndarray], image_points: list[np.ndarray], K: np.ndarray, dist: np.ndarray, rvecs, tvecs
) -> np.ndarray:
    """RMS reprojection error (px) of each view: (n_views,) float64."""
    out = []
    for obj, img, r, t in zip(object_points, image_points, rvecs, tvecs):
        proj, _ = cv2.projectPoints(obj, r, t, K, dist)
        out.append(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - img) ** 2, axis=1))))
    return np.asarray(out)


def calibrate_device(
    object_points: list[np.ndarray],
    image_points: list[np.ndarray],
    size: tuple[int, int],
    fix_k3: bool = True,
    zero_distortion: bool = False,
) -> DeviceFit:
    """``cv2.calibrateCamera`` on the given views.

    object_points : per view (n, 3) float mm, board frame; image_points : per view (n, 2) px;
    size : (width, height) px. Returns a :class:`DeviceFit`.
    """
    obj = [np.asarray(o, np.float32) for o in object_points]
    img = [np.asarray(i, np.float32).reshape(-1, 1, 2) for i in image_points]
    flags = calibration_flags(fix_k3, zero_distortion)
    criteria = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-12)
    rms, K, dist, rvecs, tvecs = cv2.calibrateCamera(obj, img, size, None, None, flags=flags, criteria=criteria)
    dist = np.asarray(dist, np.float64).ravel()[:5]
    errs = view_errors(obj, [np.asarray(i, np.float64).reshape(-1, 2) for i in image_points], K, dist, rvecs, tvecs)
    return DeviceFit(
        K=np.asarray(K, np.float64),
        dist=np.pad(dist, (0, 5 - len(dist))),
        rms=float(rms),
        rvecs=[np.asarray(r, np.float64).ravel() for r in rvecs],
        tvecs=[np.asarray(t, np.float64).ravel() for t in tvecs],
        view_rms=errs,
    )


def outlier_views(view_rms: np.ndarray, factor: float, floor_px: float) -> np.ndarray:
    """Indices of views whose RMS exceeds both ``factor`` × the median and ``floor_px``."""
    med = float(np.median(view_rms))
    return np.nonzero((view_rms > factor * med) & (view_rms > floor_px))[0]


def board_points(inner: tuple[int, int], square: float) -> np.ndarray:
    """(n, 3) float64: the inner corners in the board frame (row by row, x fastest), z = 0."""
    nx, ny = inner
    j, i = np.mgrid[0:ny, 0:nx]
    return np.stack([i.ravel(), j.ravel(), np.zeros(nx * ny)], axis=1) * float(square)


@dataclass
class PhotoCalibration:
    """A camera calibrated from chessboard photos: the fit, per photo its corners (None: board
    not found), the photos used and those left out as outliers."""

    fit: DeviceFit
    corners: list[np.ndarray | None]
    used: list[int]
    outliers: list[int]


def calibrate_photos(
    images: list[np.ndarray],
    inner: tuple[int, int],
    square: float = 1.0,
    method: CornerMethod = "classic",
    fix_k3: bool = True,
    outlier_factor: float = 3.0,
    outlier_floor_px: float = 0.3,
) -> PhotoCalibration:
    """Camera intrinsics from grey photos of a chessboard (the camera-only path of ``p3d calibrate``).

    images : (H, W) grey images, one size; square : the square's size (any unit; intrinsics do
    not depend on it). Photos whose RMS exceeds ``outlier_factor`` × the median and
    ``outlier_floor_px`` are left out and the fit repeated once. Raises ValueError if fewer
    than 3 photos show the board.
    """
    other: CornerMethod = "sb" if method == "classic" else "classic"
    corners: list[np.ndarray | None] = []
    for img in images:
        c = find_corners(img, inner, method)
        corners.append(c if c is not None else find_corners(img, inner, other))
    used = [k for k, c in enumerate(corners) if c is not None]
    if len(used) < 3:
        raise ValueError(f"the board is found in only {len(used)} photos; at least 3 are needed")
    h, w = np.shape(images[0])[:2]
    obj = board_points(inner, square)
    found = {k: c for k, c in enumerate(corners) if c is not None}
    fit = calibrate_device([obj] * len(used), [found[k] for k in used], (w, h), fix_k3)
    bad = outlier_views(fit.view_rms, outlier_factor, outlier_floor_px)
    outliers = [used[k] for k in bad]
    if outliers and len(used) - len(outliers) >= 3:
        used = [k for k in used if k not in outliers]
        fit = calibrate_device([obj] * len(used), [found[k] for k in used], (w, h), fix_k3)
    else:
        outliers = []
    return PhotoCalibration(fit=fit, corners=corners, used=used, outliers=outliers)
