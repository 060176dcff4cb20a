"""Camera calibration on real photos: OpenCV's left/right chessboard sample images (9 × 6 corners),
and the white images of the kamino410 procam capture (9 × 7 corners, 5 poses).

Read in place from the shared external data (``external_data`` fixture). The square size of
OpenCV's board is not documented, so it is in square units (intrinsics do not depend on it).
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from pipeline.calibrate.camera import board_points, calibrate_photos, find_corners

INNER = (9, 6)


@pytest.fixture(scope="module", params=["left", "right"])
def photos(request, external_data):
    paths = sorted((external_data / "opencv_chessboard_left_right").glob(f"{request.param}*.jpg"))
    assert len(paths) == 13
    return request.param, [cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) for p in paths]


def test_agrees_with_direct_opencv(photos):
    """Our path (detect, order, calibrate, drop outliers) = cv2.calibrateCamera on the same corners."""
    _, images = photos
    res = calibrate_photos(images, INNER)
    assert len(res.used) >= 10  # measured: every photo found; 1 (left) and 2 (right) outliers
    obj = [board_points(INNER, 1.0).astype(np.float32)] * len(res.used)
    img = [res.corners[k].astype(np.float32).reshape(-1, 1, 2) for k in res.used]
    rms, K, dist, _, _ = cv2.calibrateCamera(
        obj,
        img,
        images[0].shape[::-1],
        None,
        None,
        flags=cv2.CALIB_FIX_K3,
        criteria=(cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-12),
    )
    assert res.fit.rms == pytest.approx(rms, rel=1e-9)
    assert np.allclose(res.fit.K, K, rtol=1e-9, atol=1e-9)
    assert np.allclose(res.fit.dist, np.ravel(dist)[:5], rtol=1e-7, atol=1e-10)
    assert res.fit.rms < 0.3 and res.fit.view_rms.max() < 0.6  # measured 0.19 / 0.24 px


def test_outliers_are_the_views_that_disagree(photos):
    """A flagged photo is one whose corners the other photos' model does not reproduce."""
    _, images = photos
    res = calibrate_photos(images, INNER)
    assert res.outliers  # measured: 1 (left) and 2 (right)
    for k in res.outliers:
        ok, rvec, tvec = cv2.solvePnP(board_points(INNER, 1.0), res.corners[k], res.fit.K, res.fit.dist)
        proj, _ = cv2.projectPoints(board_points(INNER, 1.0), rvec, tvec, res.fit.K, res.fit.dist)
        rms = np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - res.corners[k]) ** 2, axis=1)))
        assert rms > 2 * np.median(res.fit.view_rms)


def test_two_detectors_agree_in_the_canonical_order(photos):
    """findChessboardCorners+cornerSubPix and findChessboardCornersSB, each put in canonical
    order, label every corner the same and place it within a fraction of a pixel."""
    _, images = photos
    both = 0
    for k, image in enumerate(images):
        a = find_corners(image, INNER, "classic")
        b = find_corners(image, INNER, "sb")
        if a is None or b is None:
            continue
        both += 1
        d = np.linalg.norm(a - b, axis=1)
        assert np.median(d) < 0.4, k  # measured ≈ 0.1 px; a wrong labelling puts corners a square (≈ 30 px) apart
    assert both >= 10  # measured: SB misses 1-2 photos that the classic finder finds


def test_intrinsics_near_the_opencv_tutorial(external_data):
    """OpenCV's Python calibration tutorial reports fx ≈ fy ≈ 534, (cx, cy) ≈ (342, 233) for left*.jpg."""
    paths = sorted((external_data / "opencv_chessboard_left_right").glob("left*.jpg"))
    K = calibrate_photos([cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) for p in paths], INNER).fit.K
    assert K[0, 0] == pytest.approx(534.1, rel=0.01) and K[1, 1] == pytest.approx(534.1, rel=0.01)
    assert abs(K[0, 2] - 341.5) < 3 and abs(K[1, 2] - 232.9) < 3  # measured 533.7, (342.4, 233.8)


def test_kamino410_camera_from_its_five_white_images(external_data):
    """The white images of the 5 board poses give the camera of the capture's calibration_result.xml
    (which the tool fitted to the same images): fx 3452.4, (cx, cy) = (587.2, 521.4)."""
    data = external_data / "procam_calibration_kamino410"
    paths = sorted(data.glob("capture_*/graycode_40.png")) + sorted(data.glob("white_only/*.png"))
    res = calibrate_photos([cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) for p in paths], (9, 7), 75.0, fix_k3=False)
    assert res.used == [0, 1, 2, 3, 4] and not res.outliers
    fs = cv2.FileStorage(str(data / "calibration_result.xml"), cv2.FILE_STORAGE_READ)
    K = fs.getNode("cam_int").mat()
    # measured fx 3450.9, fy 3450.1, (cx, cy) = (586.7, 522.7), RMS 0.31 px
    assert res.fit.K[0, 0] == pytest.approx(K[0, 0], rel=0.002) and res.fit.K[1, 1] == pytest.approx(K[1, 1], rel=0.002)
    assert np.hypot(*(res.fit.K[:2, 2] - K[:2, 2])) < 3.0
    assert res.fit.rms < 0.4
