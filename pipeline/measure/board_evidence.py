"""Where a triangulated board's bow comes from: the board, the decoder, the conventions
or the calibration (:func:`evidence`; ``bench/kamino410_plane.py`` prints it and the
tests check it on the kamino410 capture, ``docs/calibration-decoding.md``)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from pipeline.calibrate.colrow import decode_colrow_files
from pipeline.measure.board_plane import (
    BOARD_CONTRAST,
    board_region,
    board_selection,
    conventions,
    epipolar_residual,
    fit_plane,
    normalised,
    smooth_rms,
    to_normalised,
    triangulate,
)
from pipeline.register.icp import kabsch
from pipeline.session import Session


def _pnp(obj: np.ndarray, img: np.ndarray, K: np.ndarray, dist: np.ndarray):
    """Flat-board pose and its reprojection residual: R (3, 3), t (3,), residual (n, 2) px."""
    _, rvec, tvec = cv2.solvePnP(obj, img, K, dist, flags=cv2.SOLVEPNP_ITERATIVE)
    proj, _ = cv2.projectPoints(obj, rvec, tvec, K, dist)
    return cv2.Rodrigues(rvec)[0], tvec.ravel(), proj.reshape(-1, 2) - img


def _grey(path: Path) -> np.ndarray:
    """The image at ``path`` as (H, W) uint8 grey levels."""
    image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if image is None:
        raise FileNotFoundError(f"{path}: cannot read the image")
    return image


def _rms(r: np.ndarray) -> float:
    """RMS length of (n, 2) residual vectors."""
    return float(np.sqrt(np.mean(np.sum(r**2, axis=1))))


def _released(obj: list[np.ndarray], img: list[np.ndarray], size: tuple[int, int], fixed: int):
    """calibrateCameraRO: RMS px, board heights about their best plane (n,), rvecs, tvecs."""
    criteria = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 30, 1e-9)  # OpenCV's default eps is DBL_EPSILON
    out = cv2.calibrateCameraRO(obj, img, size, fixed, None, None, criteria=criteria)  # type: ignore[call-overload]  # None: estimate K and dist (the stubs want arrays)
    rms, rvecs, tvecs, board = float(out[0]), out[3], out[4], out[5].reshape(-1, 3).astype(np.float64)
    A = np.c_[np.ones(len(board)), board[:, :2]]
    return rms, board[:, 2] - A @ np.linalg.lstsq(A, board[:, 2], rcond=None)[0], rvecs, tvecs


def _released_board(
    white_paths: list[Path],
    inner: tuple[int, int],
    square: float,
    K: np.ndarray,
    dist: np.ndarray,
    test_heights: np.ndarray,
    seed: int = 0,
) -> dict:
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

    found = [find_corners(_grey(p), inner, "classic") for p in white_paths]
    corners = [c for c in found if c is not None]
    flat = board_points(inner, square)
    obj = [flat.astype(np.float32)] * len(corners)
    img = [c.astype(np.float32).reshape(-1, 1, 2) for c in corners]
    size = _grey(white_paths[0]).shape[::-1]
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
    return {
        "views": len(corners),
        "rms": rms,
        "heights": heights,
        "test_error": float(np.sqrt(np.mean((recovered - truth) ** 2))),
        "test_correlation": float(np.corrcoef(recovered, truth)[0, 1]),
    }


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
    assert board is not None, f"{session_root}: not a board session"
    black = _grey(paths[1]).astype(np.float32)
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
    if cam is None:
        raise RuntimeError("the board's corners are not found in the white image")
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
        xn, yn = to_normalised(cam[:, 0], cam[:, 1], Kc, Dc, how)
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
    X = cv2.triangulatePoints(
        np.hstack([np.eye(3), np.zeros((3, 1))]), np.hstack([R, T[:, None]]), np.stack([xc, yc]), np.stack([xp, yp])
    )
    corners3 = (X[:3] / X[3]).T
    fit = kabsch(obj, corners3, np.ones(len(obj)))  # corners3 ≈ R obj + t
    Rg, tg = fit[:3, :3], fit[:3, 3]
    off = (corners3 - (obj @ Rg.T + tg)) @ Rg  # board frame: z is out of the plane
    grid = corners3.reshape(board.inner_corners[1], board.inner_corners[0], 3)
    sides = np.r_[
        np.linalg.norm(np.diff(grid, axis=1), axis=2).ravel(), np.linalg.norm(np.diff(grid, axis=0), axis=2).ravel()
    ]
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
    out["pnp"] = {
        "offset": float(np.mean(gap)),
        "scatter": float(np.std(gap)),
        "angle_deg": float(np.degrees(np.arccos(min(1.0, abs(normal @ dense_plane.normal))))),
    }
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
    out["view_pose"] = {
        "epi_rms": float(np.sqrt(np.mean(e**2))),
        "plane_rms": fit_plane(triangulate(u, v, x, y, calib, pose=pose)).rms,
        "rotation_deg": float(np.degrees(np.linalg.norm(cv2.Rodrigues(R1 @ R.T)[0]))),
        "translation": float(np.linalg.norm(pose[1] - T)),
    }
    e = epipolar_residual(x, y, u, v, calib)
    out["epi_rms"] = float(np.sqrt(np.mean(e**2)))

    if data is not None:
        whites = sorted(Path(data).glob("capture_*/graycode_40.png")) + sorted(Path(data).glob("white_only/*.png"))
        rel = _released_board(whites, board.inner_corners, board.square_mm, Kc, Dc, off[:, 2])
        rel["heights_rms"] = float(np.sqrt(np.mean(rel["heights"] ** 2)))
        rel["correlation"] = float(np.corrcoef(rel["heights"], off[:, 2])[0, 1])
        out["released"] = rel
    return out
