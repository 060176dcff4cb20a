"""The camera-to-projector pose, refined jointly with both devices' intrinsics (OpenCV).

``cv2.stereoCalibrateExtended`` starts from each device's own calibration and minimises the
reprojection error of every corner in both devices at once, with one board pose per view
shared by the two: ``X_p = R X_c + T``, which is the calibration.json convention.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from pipeline.calibrate.camera import calibration_flags


@dataclass
class StereoFit:
    """Joint fit. K/dist per device, R (3, 3), T (3,) mm; rms px over both devices' corners;
    rvecs, tvecs : board → camera per view; view_rms : (n_views, 2) px (camera, projector)."""

    K_cam: np.ndarray
    dist_cam: np.ndarray
    K_prj: np.ndarray
    dist_prj: np.ndarray
    R: np.ndarray
    T: np.ndarray
    rms: float
    rvecs: list[np.ndarray]
    tvecs: list[np.ndarray]
    view_rms: np.ndarray


def stereo_calibrate(
    object_points,
    camera_points,
    projector_points,
    K_cam,
    dist_cam,
    K_prj,
    dist_prj,
    camera_size: tuple[int, int],
    joint: bool = True,
    fix_k3: bool = True,
    zero_distortion: bool = False,
) -> StereoFit:
    """Joint stereo calibration of camera (device 1) and projector (device 2).

    object_points : per view (n, 3) mm; camera_points, projector_points : per view (n, 2) px.
    joint : refine the intrinsics too (else they stay fixed, ``CALIB_FIX_INTRINSIC``).
    """
    obj = [np.asarray(o, np.float32) for o in object_points]
    p1 = [np.asarray(p, np.float32).reshape(-1, 1, 2) for p in camera_points]
    p2 = [np.asarray(p, np.float32).reshape(-1, 1, 2) for p in projector_points]
    flags = calibration_flags(fix_k3, zero_distortion)
    flags |= cv2.CALIB_USE_INTRINSIC_GUESS if joint else cv2.CALIB_FIX_INTRINSIC
    criteria = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 300, 1e-12)
    R0, T0 = np.eye(3), np.zeros((3, 1))
    out = cv2.stereoCalibrateExtended(
        obj,
        p1,
        p2,
        np.asarray(K_cam, np.float64).copy(),
        np.asarray(dist_cam, np.float64).copy(),
        np.asarray(K_prj, np.float64).copy(),
        np.asarray(dist_prj, np.float64).copy(),
        camera_size,
        R0,
        T0,
        flags=flags,
        criteria=criteria,
    )
    rms, K1, D1, K2, D2, R, T, _E, _F, rvecs, tvecs, per_view = out
    return StereoFit(
        K_cam=np.asarray(K1, np.float64),
        dist_cam=_five(D1),
        K_prj=np.asarray(K2, np.float64),
        dist_prj=_five(D2),
        R=np.asarray(R, np.float64),
        T=np.asarray(T, np.float64).ravel(),
        rms=float(rms),
        rvecs=[np.asarray(r, np.float64).ravel() for r in rvecs],
        tvecs=[np.asarray(t, np.float64).ravel() for t in tvecs],
        view_rms=np.asarray(per_view, np.float64).reshape(-1, 2),
    )


def _five(d) -> np.ndarray:
    d = np.asarray(d, np.float64).ravel()[:5]
    return np.pad(d, (0, 5 - len(d)))
