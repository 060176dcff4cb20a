"""The flatness of a chessboard triangulated from decoded projector codes.

What ``bench/kamino410_plane.py`` reports on the real kamino410 procam capture and the
tests check: every decoded pixel inside the board (the hull of the detected inner
corners, where white - black > :data:`BOARD_CONTRAST`) triangulated with the session's
calibration (:func:`triangulate`), a robust plane through them (:func:`fit_plane`), the
RMS about it, about a quadric (:func:`quadric_rms`: what is left once the board's bow is
allowed for) and of the residual smoothed over 30 px (:func:`smooth_rms`), per decoding
method of :mod:`pipeline.calibrate.colrow` (:func:`measure`); and the projector-coordinate
conventions judged by the epipolar residual (:func:`conventions`). Lengths in the
calibration's units.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from pipeline.calibrate.colrow import ColrowDecoding, decode_colrow_files
from pipeline.geometry import distort_normalized, undistort_normalized
from pipeline.session import Calibration, Session

#: Lit pixels only, as SOURCE.md measured (and the tool's own default black threshold).
BOARD_CONTRAST = 40.0


@dataclass
class PlaneFit:
    """A robust plane through points: RMS (units) over the inliers, their share, and the plane."""

    rms: float
    inliers: float
    centre: np.ndarray  # (3,)
    normal: np.ndarray  # (3,) unit
    residual: np.ndarray  # (n,) signed distance of every point, units


Lens = tuple[str, str]
#: How each side's pixels become normalised coordinates, (camera, projector): "undistort" (the
#: Brown model inverted, OpenCV's meaning of the coefficients), "distort" (the model applied the
#: other way round) or "none" (pinhole only).
LENS: Lens = ("undistort", "undistort")


def to_normalised(u: np.ndarray, v: np.ndarray, K: np.ndarray, dist: np.ndarray, how: str):
    """Normalised coordinates (two (n,) float64) of pixels u, v (n,) by one :data:`LENS` way."""
    u, v = np.asarray(u, np.float64), np.asarray(v, np.float64)
    if how == "undistort":
        return undistort_normalized(u, v, K, dist, 10)
    yd = (v - K[1, 2]) / K[1, 1]
    xd = (u - K[0, 2] - K[0, 1] * yd) / K[0, 0]
    if how == "none":
        return xd, yd
    if how == "distort":
        return distort_normalized(xd, yd, dist)
    raise ValueError(f"unknown lens handling {how!r}")


def normalised(x: np.ndarray, y: np.ndarray, u: np.ndarray, v: np.ndarray, calib: Calibration, lens: Lens = LENS):
    """Normalised coordinates of camera pixels (x, y) and their projector pixels (u, v).

    x, y, u, v : (n,) pixels (OpenCV centres). By default both sides go through
    pipeline.geometry's Newton inverse of the Brown model (see :data:`LENS`).
    Returns xc, yc, xp, yp : four (n,) float64 arrays.
    """
    cam, pro = calib.camera, calib.projector
    xc, yc = to_normalised(x, y, cam.K_array, cam.dist_array, lens[0])
    xp, yp = to_normalised(u, v, pro.K_array, pro.dist_array, lens[1])
    return xc, yc, xp, yp


def _pose(calib: Calibration, pose: tuple[np.ndarray, np.ndarray] | None) -> tuple[np.ndarray, np.ndarray]:
    if pose is not None:
        return np.asarray(pose[0], np.float64), np.asarray(pose[1], np.float64).ravel()
    return calib.projector_from_camera.R_array, calib.projector_from_camera.t_array


def triangulate(
    u: np.ndarray,
    v: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    calib: Calibration,
    using: str = "both",
    pose: tuple[np.ndarray, np.ndarray] | None = None,
    lens: Lens = LENS,
) -> np.ndarray:
    """Triangulation of camera pixels with their projector coordinates.

    x, y : (n,) camera pixels; u, v : (n,) projector pixels (OpenCV centres).
    using : "both" (linear DLT on the normalised coordinates), "row" (the camera ray meets the
        projector's surface of constant row: v alone) or "column" (u alone).
    pose : (R, t) with X_proj = R X_cam + t instead of the calibration's; lens : see :data:`LENS`.
    Returns (n, 3) float64, camera frame, the calibration's units.
    """
    R, t = _pose(calib, pose)
    xc, yc, xp, yp = normalised(x, y, u, v, calib, lens)
    if using == "both":
        P1 = np.hstack([np.eye(3), np.zeros((3, 1))])
        X = cv2.triangulatePoints(P1, np.hstack([R, t[:, None]]), np.stack([xc, yc]), np.stack([xp, yp]))
        return (X[:3] / X[3]).T
    d = np.stack([xc, yc, np.ones_like(xc)], axis=1)
    zero, one = np.zeros_like(xp), np.ones_like(xp)
    # The projector's plane of constant normalised row yp has normal n = (0, 1, -yp) in its own
    # frame (of column xp: (1, 0, -xp)); the ray X = s d meets it where n . (R s d + t) = 0.
    if using == "row":
        n = np.stack([zero, one, -yp], axis=1)
    elif using == "column":
        n = np.stack([one, zero, -xp], axis=1)
    else:
        raise ValueError(f"unknown triangulation {using!r}")
    s = -(n @ t) / np.einsum("ij,ij->i", n, d @ R.T)
    return d * s[:, None]


def _skew(t: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -t[2], t[1]], [t[2], 0.0, -t[0]], [-t[1], t[0], 0.0]])


def epipolar_residual(
    x: np.ndarray,
    y: np.ndarray,
    u: np.ndarray,
    v: np.ndarray,
    calib: Calibration,
    pose: tuple[np.ndarray, np.ndarray] | None = None,
    lens: Lens = LENS,
) -> np.ndarray:
    """Signed distance of each decoded projector point from its camera pixel's epipolar line.

    It assumes nothing about the scene: it is how well the decoded (u, v) and the calibration
    agree. x, y, u, v : (n,) pixels. Returns (n,) float64 projector px (the distance in the
    projector's normalised plane times its fx). On this rig, whose baseline is nearly
    vertical, the epipolar lines run nearly along projector columns, so it measures u.
    """
    R, t = _pose(calib, pose)
    xc, yc, xp, yp = normalised(x, y, u, v, calib, lens)
    line = (_skew(t) @ R) @ np.stack([xc, yc, np.ones_like(xc)])
    d = (line[0] * xp + line[1] * yp + line[2]) / np.hypot(line[0], line[1])
    return d * calib.projector.K_array[0, 0]


def ray_gap(
    x: np.ndarray, y: np.ndarray, u: np.ndarray, v: np.ndarray, calib: Calibration, lens: Lens = LENS
) -> np.ndarray:
    """(n,) float64: shortest distance (units) between each camera ray and its projector ray."""
    R, t = _pose(calib, None)
    xc, yc, xp, yp = normalised(x, y, u, v, calib, lens)
    d1 = np.stack([xc, yc, np.ones_like(xc)], axis=1)
    d2 = np.stack([xp, yp, np.ones_like(xp)], axis=1) @ R  # R^T d: the projector ray in the camera frame
    cross = np.cross(d1, d2)
    return np.abs(cross @ (-R.T @ t)) / np.linalg.norm(cross, axis=1)


def fit_plane(points: np.ndarray, k: float = 3.0, rounds: int = 6) -> PlaneFit:
    """Least-squares plane (SVD), refitted to the points within ``k`` robust sigmas (MAD).

    points : (n, 3). Returns :class:`PlaneFit`.
    """
    keep = np.ones(len(points), bool)
    for _ in range(rounds):
        centre = points[keep].mean(axis=0)
        normal = np.linalg.svd(points[keep] - centre, full_matrices=False)[2][2]
        r = (points - centre) @ normal
        sigma = 1.4826 * np.median(np.abs(r[keep] - np.median(r[keep])))
        keep = np.abs(r) <= k * sigma
    return PlaneFit(float(np.sqrt(np.mean(r[keep] ** 2))), float(keep.mean()), centre, normal, r)


def quadric_rms(points: np.ndarray, plane: PlaneFit) -> float:
    """RMS about a quadric height field over the plane (the plane's inliers, least squares)."""
    basis = np.linalg.svd(points - plane.centre, full_matrices=False)[2]
    a, b, h = ((points - plane.centre) @ basis.T).T
    A = np.stack([np.ones_like(a), a, b, a * a, a * b, b * b], axis=1)
    keep = np.abs(plane.residual) <= 3.0 * np.sqrt(np.mean(plane.residual**2))
    coef = np.linalg.lstsq(A[keep], h[keep], rcond=None)[0]
    return float(np.sqrt(np.mean((h[keep] - A[keep] @ coef) ** 2)))


def board_region(white: np.ndarray, inner_corners: tuple[int, int]) -> np.ndarray:
    """(H, W) bool: inside the convex hull of the chessboard's inner corners in the white image."""
    found, corners = cv2.findChessboardCorners(np.clip(white, 0, 255).astype(np.uint8), tuple(inner_corners))
    if not found:
        raise RuntimeError("chessboard not found in the white image")
    hull = cv2.convexHull(corners.reshape(-1, 2)).astype(np.int32)
    region = np.zeros(white.shape, np.uint8)
    cv2.fillConvexPoly(region, hull, 1)
    return region.astype(bool)


def board_points(decoding: ColrowDecoding, black: np.ndarray, region: np.ndarray, calib: Calibration):
    """Triangulated board pixels: (n, 3) points and (n, 2) camera pixels (x, y)."""
    x, y, u, v = board_selection(decoding, black, region)
    return triangulate(u, v, x, y, calib), np.stack([x, y], axis=1)


def smooth_rms(pixels: np.ndarray, residual: np.ndarray, shape: tuple[int, int], sigma: float = 30.0) -> float:
    """RMS of the residual image smoothed with a Gaussian of ``sigma`` px (masked average)."""
    img, weight = np.zeros(shape), np.zeros(shape)
    img[pixels[:, 1], pixels[:, 0]] = residual
    weight[pixels[:, 1], pixels[:, 0]] = 1.0
    smooth = cv2.GaussianBlur(img, (0, 0), sigma) / np.maximum(cv2.GaussianBlur(weight, (0, 0), sigma), 1e-9)
    return float(np.sqrt(np.mean(smooth[pixels[:, 1], pixels[:, 0]] ** 2)))


METHODS: dict[str, dict[str, Any]] = {
    "integer": dict(subpixel=False),
    "edges": dict(subpixel=True, method="edges"),
    "edges 2+2": dict(subpixel=True, method="edges", edges_per_side=2),
    "plane 7x7": dict(subpixel=True, method="plane", plane_radius=3),
}


def measure(session_root: Path, methods: dict[str, dict] = METHODS, view: int = 0) -> dict[str, dict]:
    """Per decoding method: plane RMS and the rest, for one view of an imported session."""
    session = Session(session_root)
    calib, board = session.calibration, session.manifest.board
    paths = session.image_paths(view)
    image = cv2.imread(str(paths[1]), cv2.IMREAD_GRAYSCALE)
    assert image is not None and board is not None, f"{paths[1]}: a readable view of a board session"
    black = image.astype(np.float32)
    out, region = {}, None
    for name, kw in methods.items():
        t0 = time.perf_counter()
        d = decode_colrow_files(paths, (session.manifest.projector.width, session.manifest.projector.height), **kw)
        seconds = time.perf_counter() - t0
        if region is None:
            region = board_region(d.white, board.inner_corners)
        points, pixels = board_points(d, black, region, calib)
        plane = fit_plane(points)
        out[name] = {
            "points": len(points),
            "plane_rms": plane.rms,
            "inliers": plane.inliers,
            "all_rms": float(np.sqrt(np.mean(plane.residual**2))),
            "quadric_rms": quadric_rms(points, plane),
            "smooth_rms": smooth_rms(pixels, plane.residual, d.mask.shape),
            "median_z": float(np.median(points[:, 2])),
            "decode_s": seconds,
            "decoded": float(d.mask.mean()),
        }
    return out


#: Candidate conventions, as (projector scale, projector offset, camera offset, lens): the
#: calibration's projector pixel of code c is ``scale × c + offset`` in the XML's frame, the
#: camera pixel (i, j) is at ``(i, j) + camera offset``, and ``lens`` is as :data:`LENS`. The tool
#: multiplies integer codes by its ``graycode_step``, so 2c (codes at pixel centres, as the
#: importer and the decoder assume) is the a-priori answer; 2c + 0.5 is the centre of the two
#: pixels a code covers with step 2.
CONVENTIONS: dict[str, tuple[float, float, float, Lens]] = {
    "c (codes as they are)": (1.0, 0.0, 0.0, LENS),
    "2c (importer)": (2.0, 0.0, 0.0, LENS),
    "2c + 0.5": (2.0, 0.5, 0.0, LENS),
    "2c + 1": (2.0, 1.0, 0.0, LENS),
    "2c - 1": (2.0, -1.0, 0.0, LENS),
    "2c, camera + 0.5 px": (2.0, 0.0, 0.5, LENS),
    "2c, camera lens reversed": (2.0, 0.0, 0.0, ("distort", "undistort")),
    "2c, projector lens reversed": (2.0, 0.0, 0.0, ("undistort", "distort")),
    "2c, no lens distortion": (2.0, 0.0, 0.0, ("none", "none")),
}


def board_selection(decoding: ColrowDecoding, black: np.ndarray, region: np.ndarray):
    """The board's pixels: decoded, inside ``region``, white - black > :data:`BOARD_CONTRAST`.

    Returns camera pixels x, y (int) and their projector u, v (float64), (n,) each."""
    y, x = np.nonzero(decoding.mask & region & (decoding.white - black > BOARD_CONTRAST))
    return x, y, decoding.u[y, x].astype(np.float64), decoding.v[y, x].astype(np.float64)


def conventions(
    decoding: ColrowDecoding, black: np.ndarray, region: np.ndarray, calib: Calibration, projector_scale: float = 2.0
) -> dict[str, dict]:
    """Per :data:`CONVENTIONS` entry: epipolar residual (code px: median |e|, mean, RMS), median
    ray gap (units) and, only then, the plane RMS and median Z (units), over the board's pixels.

    ``calib`` is the imported one (projector matrix already divided by ``projector_scale``), so a
    convention (s, o, e, lens) is applied as u' = (s c + o) / projector_scale and x' = x + e.
    """
    x, y, u, v = board_selection(decoding, black, region)
    out = {}
    for name, (scale, offset, cam, lens) in CONVENTIONS.items():
        args = (x + cam, y + cam, (scale * u + offset) / projector_scale, (scale * v + offset) / projector_scale)
        e = epipolar_residual(*args, calib, lens=lens)
        points = triangulate(args[2], args[3], args[0], args[1], calib, lens=lens)
        plane = fit_plane(points)
        out[name] = {
            "epi_median": float(np.median(np.abs(e))),
            "epi_mean": float(e.mean()),
            "epi_rms": float(np.sqrt(np.mean(e**2))),
            "gap": float(np.median(ray_gap(*args, calib, lens))),
            "plane_rms": plane.rms,
            "median_z": float(np.median(points[:, 2])),
        }
    return out
