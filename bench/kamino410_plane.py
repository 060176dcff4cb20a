"""Flatness of the kamino410 chessboard, triangulated from integer and sub-pixel codes.

    .venv/bin/python -m bench.kamino410_plane [--data DIR] [--no-evidence] [--virtual] [--speed]

Imports the real procam capture (``../shared/data/external/procam_calibration_kamino410``)
into a temporary session with ``p3d import``'s function, decodes its view with each
method of :mod:`pipeline.calibrate.colrow`, triangulates every decoded pixel inside the
board (the hull of the detected inner corners, where white - black > 40 like the source's
own measurement) with the imported calibration, fits a plane robustly and prints its RMS
in the capture's units (mm, presumably). SOURCE.md measured 3.3 with integer codes; the
issue's target is 1.

Also printed: the RMS about a quadric (what is left once the board's bow is allowed for)
and the RMS of the residual smoothed over 30 px, the part of the plane residual that no
decoder changes (it is the same with integer codes). Then, unless ``--no-evidence``, where
that bow comes from (:func:`evidence`): the projector-coordinate conventions judged by the
epipolar residual, triangulation by row, column or both, and the board's corners seen by
each device alone, by both through the calibration, and by the camera in all five white
images. It is the reference calibration's projector, not the board (``docs/calibration-decoding.md``).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from pipeline.calibrate.colrow import ColrowDecoding, decode_colrow_files
from pipeline.geometry import distort_normalized, undistort_normalized
from pipeline.importers.kamino410 import import_kamino410
from pipeline.session import Calibration, Session

DATA = Path(__file__).resolve().parent.parent.parent / "shared" / "data" / "external" / "procam_calibration_kamino410"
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


def _to_normalised(u: np.ndarray, v: np.ndarray, K: np.ndarray, dist: np.ndarray, how: str):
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
    xc, yc = _to_normalised(x, y, cam.K_array, cam.dist_array, lens[0])
    xp, yp = _to_normalised(u, v, pro.K_array, pro.dist_array, lens[1])
    return xc, yc, xp, yp


def _pose(calib: Calibration, pose: tuple[np.ndarray, np.ndarray] | None) -> tuple[np.ndarray, np.ndarray]:
    if pose is not None:
        return np.asarray(pose[0], np.float64), np.asarray(pose[1], np.float64).ravel()
    return calib.projector_from_camera.R_array, calib.projector_from_camera.t_array


def triangulate(u: np.ndarray, v: np.ndarray, x: np.ndarray, y: np.ndarray, calib: Calibration,
                using: str = "both", pose: tuple[np.ndarray, np.ndarray] | None = None,
                lens: Lens = LENS) -> np.ndarray:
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


def epipolar_residual(x: np.ndarray, y: np.ndarray, u: np.ndarray, v: np.ndarray, calib: Calibration,
                      pose: tuple[np.ndarray, np.ndarray] | None = None, lens: Lens = LENS) -> np.ndarray:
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


def ray_gap(x: np.ndarray, y: np.ndarray, u: np.ndarray, v: np.ndarray, calib: Calibration,
            lens: Lens = LENS) -> np.ndarray:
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
    keep = np.abs(plane.residual) <= 3.0 * np.sqrt(np.mean(plane.residual ** 2))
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


METHODS = {"integer": dict(subpixel=False), "edges": dict(subpixel=True, method="edges"),
           "edges 2+2": dict(subpixel=True, method="edges", edges_per_side=2),
           "plane 7x7": dict(subpixel=True, method="plane", plane_radius=3)}


def measure(session_root: Path, methods: dict[str, dict] = METHODS, view: int = 0) -> dict[str, dict]:
    """Per decoding method: plane RMS and the rest, for one view of an imported session."""
    session = Session(session_root)
    calib, board = session.calibration, session.manifest.board
    paths = session.image_paths(view)
    black = cv2.imread(str(paths[1]), cv2.IMREAD_GRAYSCALE).astype(np.float32)
    out, region = {}, None
    for name, kw in methods.items():
        t0 = time.perf_counter()
        d = decode_colrow_files(paths, (session.manifest.projector.width, session.manifest.projector.height), **kw)
        seconds = time.perf_counter() - t0
        if region is None:
            region = board_region(d.white, board.inner_corners)
        points, pixels = board_points(d, black, region, calib)
        plane = fit_plane(points)
        out[name] = {"points": len(points), "plane_rms": plane.rms, "inliers": plane.inliers,
                     "all_rms": float(np.sqrt(np.mean(plane.residual ** 2))),
                     "quadric_rms": quadric_rms(points, plane),
                     "smooth_rms": smooth_rms(pixels, plane.residual, d.mask.shape),
                     "median_z": float(np.median(points[:, 2])), "decode_s": seconds,
                     "decoded": float(d.mask.mean())}
    return out


#: Candidate conventions, as (projector scale, projector offset, camera offset, lens): the
#: calibration's projector pixel of code c is ``scale × c + offset`` in the XML's frame, the
#: camera pixel (i, j) is at ``(i, j) + camera offset``, and ``lens`` is as :data:`LENS`. The tool
#: multiplies integer codes by its ``graycode_step``, so 2c (codes at pixel centres, as the
#: importer and the decoder assume) is the a-priori answer; 2c + 0.5 is the centre of the two
#: pixels a code covers with step 2.
CONVENTIONS: dict[str, tuple[float, float, float, Lens]] = {
    "c (codes as they are)": (1.0, 0.0, 0.0, LENS), "2c (importer)": (2.0, 0.0, 0.0, LENS),
    "2c + 0.5": (2.0, 0.5, 0.0, LENS), "2c + 1": (2.0, 1.0, 0.0, LENS), "2c - 1": (2.0, -1.0, 0.0, LENS),
    "2c, camera + 0.5 px": (2.0, 0.0, 0.5, LENS),
    "2c, camera lens reversed": (2.0, 0.0, 0.0, ("distort", "undistort")),
    "2c, projector lens reversed": (2.0, 0.0, 0.0, ("undistort", "distort")),
    "2c, no lens distortion": (2.0, 0.0, 0.0, ("none", "none"))}


def board_selection(decoding: ColrowDecoding, black: np.ndarray, region: np.ndarray):
    """The board's pixels: decoded, inside ``region``, white - black > :data:`BOARD_CONTRAST`.

    Returns camera pixels x, y (int) and their projector u, v (float64), (n,) each."""
    y, x = np.nonzero(decoding.mask & region & (decoding.white - black > BOARD_CONTRAST))
    return x, y, decoding.u[y, x].astype(np.float64), decoding.v[y, x].astype(np.float64)


def conventions(decoding: ColrowDecoding, black: np.ndarray, region: np.ndarray, calib: Calibration,
                projector_scale: float = 2.0) -> dict[str, dict]:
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
        out[name] = {"epi_median": float(np.median(np.abs(e))), "epi_mean": float(e.mean()),
                     "epi_rms": float(np.sqrt(np.mean(e ** 2))), "gap": float(np.median(ray_gap(*args, calib, lens))),
                     "plane_rms": plane.rms, "median_z": float(np.median(points[:, 2]))}
    return out


def _rigid(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation and translation with b ≈ R a + t (Kabsch). a, b : (n, 3)."""
    ca, cb = a.mean(axis=0), b.mean(axis=0)
    U, _, Vt = np.linalg.svd((b - cb).T @ (a - ca))
    R = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    return R, cb - R @ ca


def _pnp(obj: np.ndarray, img: np.ndarray, K: np.ndarray, dist: np.ndarray):
    """Flat-board pose and its reprojection residual: R (3, 3), t (3,), residual (n, 2) px."""
    _, rvec, tvec = cv2.solvePnP(obj, img, K, dist, flags=cv2.SOLVEPNP_ITERATIVE)
    proj, _ = cv2.projectPoints(obj, rvec, tvec, K, dist)
    return cv2.Rodrigues(rvec)[0], tvec.ravel(), proj.reshape(-1, 2) - img


def _rms(r: np.ndarray) -> float:
    """RMS length of (n, 2) residual vectors."""
    return float(np.sqrt(np.mean(np.sum(r ** 2, axis=1))))


def _released(obj: list[np.ndarray], img: list[np.ndarray], size: tuple[int, int], fixed: int):
    """calibrateCameraRO: RMS px, board heights about their best plane (n,), rvecs, tvecs."""
    criteria = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 30, 1e-9)  # OpenCV's default eps is DBL_EPSILON
    out = cv2.calibrateCameraRO(obj, img, size, fixed, None, None, criteria=criteria)
    rms, rvecs, tvecs, board = float(out[0]), out[3], out[4], out[5].reshape(-1, 3).astype(np.float64)
    A = np.c_[np.ones(len(board)), board[:, :2]]
    return rms, board[:, 2] - A @ np.linalg.lstsq(A, board[:, 2], rcond=None)[0], rvecs, tvecs


def _released_board(white_paths: list[Path], inner: tuple[int, int], square: float, K: np.ndarray,
                    dist: np.ndarray, test_heights: np.ndarray, seed: int = 0) -> dict:
    """The board's shape from the camera alone: calibrateCameraRO on every white image.

    OpenCV's released-object calibration moves the inner corners off the plane (the first
    corner and the last of the first row stay fixed, for the scale) together with the
    intrinsics and the poses. Returns the views used, the RMS (px), the heights (n,) about
    their best plane (units) and, for the sensitivity, the same calibration of synthetic
    corners: a board with ``test_heights`` (n,) seen from the recovered poses through K,
    dist, with Gaussian noise of the real RMS: how far the heights it recovers are from
    ``test_heights`` (RMS, units) and their correlation.
    """
    from pipeline.calibrate.camera import board_points, find_corners

    corners = [find_corners(cv2.imread(str(p), cv2.IMREAD_GRAYSCALE), inner, "classic") for p in white_paths]
    corners = [c for c in corners if c is not None]
    flat = board_points(inner, square)
    obj = [flat.astype(np.float32)] * len(corners)
    img = [c.astype(np.float32).reshape(-1, 1, 2) for c in corners]
    size = cv2.imread(str(white_paths[0]), cv2.IMREAD_GRAYSCALE).shape[::-1]
    rms, heights, rvecs, tvecs = _released(obj, img, size, inner[0] - 1)
    bowed = flat.copy()
    bowed[:, 2] = test_heights
    rng = np.random.default_rng(seed)
    synthetic = []
    for r, t in zip(rvecs, tvecs):
        seen, _ = cv2.projectPoints(bowed, r, t, K, dist)
        noisy = seen.reshape(-1, 2) + rng.normal(0.0, rms, (len(flat), 2))
        synthetic.append(noisy.astype(np.float32).reshape(-1, 1, 2))
    _, recovered, _, _ = _released(obj, synthetic, size, inner[0] - 1)
    A = np.c_[np.ones(len(flat)), flat[:, :2]]
    truth = test_heights - A @ np.linalg.lstsq(A, test_heights, rcond=None)[0]
    return {"views": len(corners), "rms": rms, "heights": heights,
            "test_error": float(np.sqrt(np.mean((recovered - truth) ** 2))),
            "test_correlation": float(np.corrcoef(recovered, truth)[0, 1])}


def evidence(session_root: Path, data: Path | None = None, view: int = 0) -> dict:
    """Where the bow comes from: the board, the decoder, the conventions or the calibration.

    Decodes the view (default sub-pixel method) and measures, with the session's calibration:

    - ``conventions``: :func:`conventions`;
    - ``using``: plane RMS triangulating with u and v (DLT), v alone, u alone;
    - the corners (``find_corners``, classic) and their projector coordinates (local
      homographies, ``map_corners``, in the tool's 17 × 17 window): each device alone fitted to
      a flat 75-unit board (``camera_flat_px``, ``projector_flat_px``; the camera also with its
      lens model left out or reversed, ``camera_flat_by_lens``); one board pose shared by
      both with the calibration's R, T, i.e. what ``cv2.stereoCalibrate`` minimised
      (``stereo_camera_px``, ``stereo_projector_px``, ``stereo_rms_xml``, comparable with the
      XML's ``rms``; the projector's v residual ``stereo_projector_v``, its RMS and its
      correlation with the corners' heights); the corners triangulated and fitted rigidly to the flat grid
      (``corners_out_of_plane``, ``corners_in_plane``, ``square``);
    - ``pnp``: the dense board against the camera's PnP plane (offset, angle, scatter);
    - ``bowed_camera_px``: the camera's flat-fit residual the corners would have if the board
      really had the triangulated heights (sensitivity of the camera check);
    - ``view_pose``: R, T from this view's corners alone (camera PnP and projector PnP): its
      epipolar RMS and plane RMS;
    - ``released``: with ``data`` (the capture folder), the board's shape from the camera
      alone in every white image (:func:`_released_board`), its correlation with the
      triangulated corners' heights, and how well the same calibration recovers those heights
      from synthetic corners of a board that had them.
    All lengths in the calibration's units, pixels as named (projector: code px).
    """
    from scipy.optimize import least_squares

    from pipeline.calibrate.camera import board_points, find_corners
    from pipeline.calibrate.projector import map_corners

    session = Session(session_root)
    calib, board = session.calibration, session.manifest.board
    paths = session.image_paths(view)
    black = cv2.imread(str(paths[1]), cv2.IMREAD_GRAYSCALE).astype(np.float32)
    d = decode_colrow_files(paths, (session.manifest.projector.width, session.manifest.projector.height))
    region = board_region(d.white, board.inner_corners)
    scale = float(session.manifest.rig.get("projector_scale", 1.0))
    out: dict = {"conventions": conventions(d, black, region, calib, scale)}

    x, y, u, v = board_selection(d, black, region)
    pix = np.stack([x, y], axis=1)
    out["using"] = {}
    for using in ("both", "row", "column"):
        plane = fit_plane(triangulate(u, v, x, y, calib, using))
        out["using"][using] = {"plane_rms": plane.rms, "smooth_rms": smooth_rms(pix, plane.residual, d.mask.shape)}
    dense = triangulate(u, v, x, y, calib)
    dense_plane = fit_plane(dense)

    Kc, Dc = calib.camera.K_array, calib.camera.dist_array
    Kp, Dp = calib.projector.K_array, calib.projector.dist_array
    R, T = calib.projector_from_camera.R_array, calib.projector_from_camera.t_array
    obj = board_points(board.inner_corners, board.square_mm)
    cam = find_corners(d.white, board.inner_corners, "classic")
    lit = d.mask & (d.white - black > BOARD_CONTRAST)
    half = int(np.ceil(calib.camera.width / 180))  # the tool's patch_size_half
    prj = map_corners(cam, d.u, d.v, lit, half).uv
    if not np.all(np.isfinite(prj)):
        raise RuntimeError("a board corner has no projector coordinates")
    Rc, tc, res_c = _pnp(obj, cam, Kc, Dc)
    Rp, tp, res_p = _pnp(obj, prj, Kp, Dp)
    out["camera_flat_px"], out["projector_flat_px"] = _rms(res_c), _rms(res_p)
    # The camera's corners with its lens model left out or turned round (cf. the conventions).
    out["camera_flat_by_lens"] = {}
    for how in ("undistort", "none", "distort"):
        xn, yn = _to_normalised(cam[:, 0], cam[:, 1], Kc, Dc, how)
        ideal = np.stack([Kc[0, 0] * xn + Kc[0, 1] * yn + Kc[0, 2], Kc[1, 1] * yn + Kc[1, 2]], axis=1)
        out["camera_flat_by_lens"][how] = _rms(_pnp(obj, ideal, Kc, np.zeros(5))[2])

    def stereo(p):
        X = obj @ cv2.Rodrigues(p[:3])[0].T + p[3:]
        a, _ = cv2.projectPoints(X, np.zeros(3), np.zeros(3), Kc, Dc)
        b, _ = cv2.projectPoints(X @ R.T + T, np.zeros(3), np.zeros(3), Kp, Dp)
        return np.r_[(a.reshape(-1, 2) - cam).ravel(), (b.reshape(-1, 2) - prj).ravel()]

    r = least_squares(stereo, np.r_[cv2.Rodrigues(Rc)[0].ravel(), tc]).fun.reshape(2, -1, 2)
    out["stereo_camera_px"], out["stereo_projector_px"] = _rms(r[0]), _rms(r[1])
    # cv2.stereoCalibrate's RMS pools both devices' corner errors, the projector's in the XML's px.
    out["stereo_rms_xml"] = float(np.sqrt((np.sum(r[0] ** 2) + np.sum((scale * r[1]) ** 2)) / (2 * len(obj))))
    out["stereo_projector_v"] = r[1][:, 1]

    xc, yc, xp, yp = normalised(cam[:, 0], cam[:, 1], prj[:, 0], prj[:, 1], calib)
    X = cv2.triangulatePoints(np.hstack([np.eye(3), np.zeros((3, 1))]), np.hstack([R, T[:, None]]),
                              np.stack([xc, yc]), np.stack([xp, yp]))
    corners3 = (X[:3] / X[3]).T
    Rg, tg = _rigid(obj, corners3)
    off = (corners3 - (obj @ Rg.T + tg)) @ Rg  # board frame: z is out of the plane
    grid = corners3.reshape(board.inner_corners[1], board.inner_corners[0], 3)
    sides = np.r_[np.linalg.norm(np.diff(grid, axis=1), axis=2).ravel(),
                  np.linalg.norm(np.diff(grid, axis=0), axis=2).ravel()]
    out["corners_out_of_plane"] = float(np.sqrt(np.mean(off[:, 2] ** 2)))
    out["corners_in_plane"] = _rms(off[:, :2])
    out["corners_heights"] = off[:, 2]
    # The stereo fit's projector residual along v (the depth direction) against those heights.
    out["stereo_projector_v_rms"] = float(np.sqrt(np.mean(out["stereo_projector_v"] ** 2)))
    out["stereo_v_correlation"] = float(np.corrcoef(out["stereo_projector_v"], off[:, 2])[0, 1])
    out["square"] = float(np.median(sides))

    # The dense board against the camera's own flat-board pose.
    normal = Rc[:, 2]
    gap = (dense - tc) @ normal
    out["pnp"] = {"offset": float(np.mean(gap)), "scatter": float(np.std(gap)),
                  "angle_deg": float(np.degrees(np.arccos(min(1.0, abs(normal @ dense_plane.normal)))))}
    # Heights of the dense board (about its best plane, in the PnP board frame) at each corner.
    Xb = (dense - tc) @ Rc
    A = np.c_[np.ones(len(Xb)), Xb[:, :2]]
    h = Xb[:, 2] - A @ np.linalg.lstsq(A, Xb[:, 2], rcond=None)[0]
    near = [(np.abs(x - cx) <= 6) & (np.abs(y - cy) <= 6) for cx, cy in cam]
    heights = np.array([np.median(h[s]) if s.sum() > 10 else 0.0 for s in near])
    bowed = obj.copy()
    bowed[:, 2] = heights
    seen, _ = cv2.projectPoints(bowed, cv2.Rodrigues(Rc)[0], tc, Kc, Dc)
    out["bowed_camera_px"] = _rms(_pnp(obj, seen.reshape(-1, 2), Kc, Dc)[2])
    out["dense_heights"] = heights

    R1 = Rp @ Rc.T
    pose = (R1, tp - R1 @ tc)
    e = epipolar_residual(x, y, u, v, calib, pose)
    out["view_pose"] = {"epi_rms": float(np.sqrt(np.mean(e ** 2))),
                        "plane_rms": fit_plane(triangulate(u, v, x, y, calib, pose=pose)).rms,
                        "rotation_deg": float(np.degrees(np.linalg.norm(cv2.Rodrigues(R1 @ R.T)[0]))),
                        "translation": float(np.linalg.norm(pose[1] - T))}
    e = epipolar_residual(x, y, u, v, calib)
    out["epi_rms"] = float(np.sqrt(np.mean(e ** 2)))

    if data is not None:
        whites = sorted(Path(data).glob("capture_*/graycode_40.png")) + sorted(Path(data).glob("white_only/*.png"))
        rel = _released_board(whites, board.inner_corners, board.square_mm, Kc, Dc, off[:, 2])
        rel["heights_rms"] = float(np.sqrt(np.mean(rel["heights"] ** 2)))
        rel["correlation"] = float(np.corrcoef(rel["heights"], off[:, 2])[0, 1])
        out["released"] = rel
    return out


def virtual_errors(folder: Path, views: int = 2, size: tuple[int, int] = (1024, 768)) -> dict[str, dict]:
    """Per method: RMS error of u, v against the truth on a rendered calibration session.

    Renders ``views`` free board poses with the virtual rig (``capture.sim.calibration_session``)
    into ``folder``; the true (u, v) of a pixel is where its camera ray meets the true board
    plane, projected into the true projector. Only pixels on the printed squares (3 mm inside
    their outline) count; "dark" are those whose white level is under half the 90th percentile.
    """
    from capture.sim.calibration_session import capture_calibration_session, load_calibration_truth
    from capture.sim.params import SimRigParams
    from pipeline.geometry import project

    root = capture_calibration_session(folder / "virtual", SimRigParams(camera_width=size[0], camera_height=size[1]),
                                       free_views=views, table_angles_deg=())
    truth, session = load_calibration_truth(root), Session(root)
    cal, (w, h) = truth.calibration, size
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    xn, yn = undistort_normalized(x.ravel(), y.ravel(), cal.camera.K_array, cal.camera.dist_array, 10)
    rays = np.stack([xn, yn, np.ones_like(xn)], axis=1)
    pose = cal.projector_from_camera
    errors: dict[str, list] = {name: [] for name in METHODS}
    x0, x1, y0, y1 = truth.board.printed
    for i, view in enumerate(truth.views):
        normal = view.R[:, 2]
        X = rays * ((normal @ view.t) / (rays @ normal))[:, None]
        Xb = (X - view.t) @ view.R
        on_board = ((Xb[:, 0] > x0 + 3) & (Xb[:, 0] < x1 - 3) & (Xb[:, 1] > y0 + 3) & (Xb[:, 1] < y1 - 3)).reshape(h, w)
        uv = project(X @ pose.R_array.T + pose.t_array, cal.projector.K_array, cal.projector.dist_array)
        ut, vt = uv[:, 0].reshape(h, w), uv[:, 1].reshape(h, w)
        for name, kw in METHODS.items():
            d = decode_colrow_files(session.image_paths(i), (cal.projector.width, cal.projector.height), **kw)
            m = d.mask & on_board
            dark = d.white[m] < 0.5 * np.percentile(d.white[m], 90)
            errors[name].append((m.sum() / on_board.sum(), d.u[m] - ut[m], d.v[m] - vt[m], dark))
    out = {}
    for name, per_view in errors.items():
        eu = np.concatenate([e[1] for e in per_view])
        ev = np.concatenate([e[2] for e in per_view])
        dark = np.concatenate([e[3] for e in per_view])
        both = np.r_[eu, ev]
        dk = np.r_[dark, dark]
        out[name] = {"coverage": float(np.mean([e[0] for e in per_view])),
                     "rms": float(np.sqrt(np.mean(both ** 2))), "bias_u": float(eu.mean()), "bias_v": float(ev.mean()),
                     "rms_bright": float(np.sqrt(np.mean(both[~dk] ** 2))),
                     "rms_dark": float(np.sqrt(np.mean(both[dk] ** 2))),
                     "p999": float(np.percentile(np.abs(both), 99.9))}
    return out


def speed(size: tuple[int, int] = (2048, 1536), repeats: int = 3) -> dict[str, float]:
    """Seconds and extra memory (MB, peak RSS growth) of decode_colrow on one full-size view.

    The 42 images are straight stripes (u = 20 + 0.38 x, v = 10 + 0.45 y) blurred by 1 px,
    enough for every pixel to decode; they are made in memory, so no PNG reading is timed.
    """
    import resource

    from pipeline.calibrate.colrow import decode_colrow

    w, h = size
    y, x = np.mgrid[0:h, 0:w].astype(np.float32)
    images = []

    def shoot(lit):
        return np.clip(cv2.GaussianBlur(lit, (0, 0), 1.0) * 180 + 20, 0, 255).astype(np.uint8)

    images += [shoot(np.ones((h, w), np.float32)), shoot(np.zeros((h, w), np.float32))]
    for coord in (20 + 0.38 * x + 0.02 * y, 10 + 0.45 * y - 0.01 * x):
        code = np.floor(coord + 0.5).astype(np.int32)
        gray = code ^ (code >> 1)
        bits = [((gray >> (9 - i)) & 1).astype(np.float32) for i in range(10)]
        images += [shoot(b) for b in bits] + [shoot(1 - b) for b in bits]
    del x, y
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    times, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        decode_colrow(images, (800, 600))
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    # CPU time as well: on a shared machine the wall time mostly measures the neighbours.
    return {"seconds": min(times), "cpu_seconds": min(cpu), "extra_mb": after - before}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=DATA, help="The kamino410 capture folder.")
    parser.add_argument("--virtual", action="store_true",
                        help="Also render two virtual board views (about a minute) and print each method's error.")
    parser.add_argument("--speed", action="store_true",
                        help="Also time decode_colrow on a synthetic 2048x1536 view and print its extra memory.")
    parser.add_argument("--no-evidence", action="store_true",
                        help="Skip the conventions, corner and released-board checks of where the bow comes from.")
    args = parser.parse_args(argv)
    if args.speed:
        r = speed()
        print(f"decode_colrow, 2048x1536, images in memory: {r['seconds']:.2f} s wall, "
              f"{r['cpu_seconds']:.2f} s CPU (best of 3), "
              f"peak memory +{r['extra_mb']:.0f} MB over the 42 images\n")
    if args.virtual:
        with tempfile.TemporaryDirectory(prefix="p3d-colrow-") as tmp:
            errors = virtual_errors(Path(tmp))
        print("virtual rig, 2 free board poses, 1024x768: decoded minus true projector coordinate (px)")
        print(f"{'method':<10} {'coverage':>8} {'RMS':>7} {'bright':>7} {'dark':>7} {'99.9%':>7} {'bias u':>8} {'bias v':>8}")
        for name, r in errors.items():
            print(f"{name:<10} {r['coverage']:>8.1%} {r['rms']:>7.3f} {r['rms_bright']:>7.3f} {r['rms_dark']:>7.3f} "
                  f"{r['p999']:>7.3f} {r['bias_u']:>8.4f} {r['bias_v']:>8.4f}")
        print()
    with tempfile.TemporaryDirectory(prefix="p3d-kamino-") as tmp:
        session = import_kamino410(args.data, Path(tmp) / "kamino410")
        results = measure(session)
        ev = None if args.no_evidence else evidence(session, args.data)
    print("kamino410 capture_0: plane through the board (inner-corner hull, white - black > 40), units of T")
    print(f"{'method':<10} {'decoded':>8} {'points':>8} {'plane RMS':>10} {'inliers':>8} {'all RMS':>8} "
          f"{'quadric':>8} {'bow 30px':>9} {'median Z':>9} {'decode s':>9}")
    for name, r in results.items():
        print(f"{name:<10} {r['decoded']:>8.1%} {r['points']:>8d} {r['plane_rms']:>10.2f} {r['inliers']:>8.1%} "
              f"{r['all_rms']:>8.2f} {r['quadric_rms']:>8.2f} {r['smooth_rms']:>9.2f} {r['median_z']:>9.1f} "
              f"{r['decode_s']:>9.2f}")
    print("target: plane RMS <= 1 (SOURCE.md: 3.3 with integer codes)")
    if ev is not None:
        print_evidence(ev)
    return 0


def print_evidence(ev: dict) -> None:
    """The tables of :func:`evidence`."""
    print("\nprojector-coordinate conventions (edges decoding, board pixels): the epipolar residual and the")
    print("ray gap assume nothing about the scene; the plane RMS is shown only after them")
    print(f"{'XML projector px of code c':<28} {'epi |e| med':>11} {'epi mean':>9} {'epi RMS':>8} "
          f"{'gap med':>8} {'plane RMS':>10} {'median Z':>9}")
    for name, r in ev["conventions"].items():
        print(f"{name:<28} {r['epi_median']:>11.2f} {r['epi_mean']:>+9.2f} {r['epi_rms']:>8.2f} {r['gap']:>8.2f} "
              f"{r['plane_rms']:>10.2f} {r['median_z']:>9.1f}")
    print("(epipolar residual in projector code px; x 2 for the XML's px)")
    u = ev["using"]
    print(f"\ntriangulating with u and v (DLT) / v alone / u alone: plane RMS {u['both']['plane_rms']:.2f} / "
          f"{u['row']['plane_rms']:.2f} / {u['column']['plane_rms']:.2f}, bow 30px {u['both']['smooth_rms']:.2f} / "
          f"{u['row']['smooth_rms']:.2f} / {u['column']['smooth_rms']:.2f}")
    print("\nthe 63 inner corners (camera: findChessboardCorners + cornerSubPix; projector: local homographies)")
    print(f"  flat 75-unit board, each device alone: camera {ev['camera_flat_px']:.3f} px, "
          f"projector {ev['projector_flat_px']:.3f} code px")
    lens = ev["camera_flat_by_lens"]
    print(f"  camera alone with its lens undistorted / left out / reversed: {lens['undistort']:.3f} / "
          f"{lens['none']:.3f} / {lens['distort']:.3f} px")
    print(f"  one board pose for both, the calibration's R, T: camera {ev['stereo_camera_px']:.3f} px, projector "
          f"{ev['stereo_projector_px']:.3f} code px; pooled {ev['stereo_rms_xml']:.3f} XML px (the XML's rms: 0.857)")
    print(f"  of which along v (the depth direction): {ev['stereo_projector_v_rms']:.3f} code px RMS, correlation "
          f"with the triangulated corners' heights {ev['stereo_v_correlation']:+.2f}")
    print(f"  corners triangulated, rigid fit to the flat grid: out of plane {ev['corners_out_of_plane']:.2f}, "
          f"in plane {ev['corners_in_plane']:.2f} units; median square {ev['square']:.2f}")
    print(f"  a board with the dense triangulated heights would leave {ev['bowed_camera_px']:.3f} px "
          f"in the camera's flat fit (it leaves {ev['camera_flat_px']:.3f})")
    p = ev["pnp"]
    print(f"  dense board against the camera's PnP plane: {p['offset']:+.2f} units behind it, "
          f"{p['angle_deg']:.2f} deg off, {p['scatter']:.2f} RMS about it")
    if "released" in ev:
        r = ev["released"]
        print(f"  board released (calibrateCameraRO, {r['views']} white images): RMS {r['rms']:.3f} px, heights "
              f"about a plane {r['heights_rms']:.2f} units RMS "
              f"({r['heights'].min():+.2f} .. {r['heights'].max():+.2f}); "
              f"correlation with the triangulated corners' heights {r['correlation']:+.2f}")
        print(f"  the same, had the board the triangulated corners' heights ({ev['corners_out_of_plane']:.2f} RMS): "
              f"recovered to {r['test_error']:.2f} units RMS, correlation {r['test_correlation']:+.2f}")
    vp = ev["view_pose"]
    print(f"\nR, T from this view's corners alone ({vp['rotation_deg']:.2f} deg, {vp['translation']:.0f} units from "
          f"the XML's): epipolar RMS {ev['epi_rms']:.2f} -> {vp['epi_rms']:.2f} code px, plane RMS "
          f"{u['both']['plane_rms']:.2f} -> {vp['plane_rms']:.2f}")


if __name__ == "__main__":
    sys.exit(main())
