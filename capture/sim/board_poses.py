"""Where the virtual rig's calibration board is put: free poses in front of the rig
(:func:`free_poses`) and upright on the turntable (:func:`table_poses`), each fully seen
by the camera and the projector."""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import ArrayLike

from capture.sim.board import BoardSpec, BoardView, card_corners
from pipeline.geometry import object_from_camera, project, undistort_normalized
from pipeline.session import Calibration


def _rotation(axis: ArrayLike, angle_rad: float) -> np.ndarray:
    return cv2.Rodrigues(np.asarray(axis, float) / np.linalg.norm(axis) * angle_rad)[0]


def _inside(uv: np.ndarray, size: tuple[int, int], margin: float) -> bool:
    w, h = size
    return bool(
        np.all(np.isfinite(uv))
        and np.all(uv[:, 0] > margin)
        and np.all(uv[:, 0] < w - 1 - margin)
        and np.all(uv[:, 1] > margin)
        and np.all(uv[:, 1] < h - 1 - margin)
    )


def _visible(
    calib: Calibration, board: BoardSpec, R: np.ndarray, t: np.ndarray, margin_frac: float, max_depth_mm: float = np.inf
) -> bool:
    """Whether the whole card is inside the camera image and the projector field, and no
    part of it farther than ``max_depth_mm`` from the camera."""
    pts = card_corners(board) @ R.T + t
    if np.any(pts[:, 2] > max_depth_mm):  # a far, tilted corner is too dim to decode its black squares
        return False
    cam, prj = calib.camera, calib.projector
    if not _inside(project(pts, cam.K_array, cam.dist_array), (cam.width, cam.height), margin_frac * cam.width):
        return False
    pp = pts @ calib.projector_from_camera.R_array.T + calib.projector_from_camera.t_array
    if not _inside(project(pp, prj.K_array, prj.dist_array), (prj.width, prj.height), margin_frac * prj.width):
        return False
    # Both devices must see the printed side within 55° of its normal (else it is too dark to decode).
    centre = pts.mean(axis=0)
    proj_c = -calib.projector_from_camera.R_array.T @ calib.projector_from_camera.t_array
    facing = -R[:, 2]
    cos_min = np.cos(np.deg2rad(55.0))
    return all((c - centre) @ facing / np.linalg.norm(c - centre) > cos_min for c in (np.zeros(3), proj_c))


#: How far beyond the farthest centre depth a tilted card's far corner may reach, mm.
FAR_CORNER_MARGIN_MM = 30.0


def free_poses(
    calib: Calibration,
    board: BoardSpec,
    n: int,
    rng: np.random.Generator,
    max_tilt_deg: float = 40.0,
    depth_mm: tuple[float, float] = (430.0, 650.0),
) -> list[BoardView]:
    """``n`` board poses in front of the rig, spread over the camera field, tilts up to ``max_tilt_deg``.

    The board centre aims at points on a grid over the image (so the corners reach the lens
    edges); a pose is redrawn until the card lies inside both the camera and the projector.
    """
    cam = calib.camera
    K, dist = cam.K_array, cam.dist_array
    grid = [(fx, fy) for fy in (0.3, 0.5, 0.7) for fx in (0.3, 0.5, 0.7)]
    views: list[BoardView] = []
    k = 0
    while len(views) < n:
        k += 1
        # Per view: near the image corners a large card fits both fields in ~1 draw of 200.
        if k > 5000:
            raise RuntimeError("could not place the board; the rig's field is too small for it")
        fx, fy = grid[len(views) % len(grid)]
        target = np.array([fx * cam.width, fy * cam.height]) + rng.normal(0, 0.05, 2) * cam.width
        xn, yn = undistort_normalized(np.array([target[0]]), np.array([target[1]]), K, dist)
        depth = rng.uniform(*depth_mm)
        centre_c = np.array([xn[0], yn[0], 1.0]) * depth
        # Tilt: the board faces the camera (its z away from it), turned about a random in-plane axis.
        tilt = np.deg2rad(rng.uniform(0.25, 1.0) * max_tilt_deg) if len(views) % 4 else np.deg2rad(rng.uniform(0, 12))
        phi = rng.uniform(0, 2 * np.pi)
        roll = np.deg2rad(rng.uniform(-20, 20))
        R = _rotation([np.cos(phi), np.sin(phi), 0.0], tilt) @ _rotation([0, 0, 1.0], roll)
        t = centre_c - R @ board.centre
        if _visible(calib, board, R, t, 0.015, depth_mm[1] + FAR_CORNER_MARGIN_MM):
            views.append(BoardView("free", R, t))
            k = 0
    return views


#: Gap between the table top and the lower edge of a card standing on the turntable, mm.
TABLE_CLEARANCE_MM = 13.5


def table_board_pose(board: BoardSpec) -> np.ndarray:
    """4×4 object-frame pose of the board standing on the turntable (X_obj = B X_b).

    Upright, printed side toward +x (the camera at 0°), its rows horizontal, the
    inner-corner centre 12 mm in front of the axis and 6 mm to the side, high enough that
    the card's lower edge stays 13.5 mm above the table top (78 mm up for the 9 × 6 board of
    15 mm squares), so the disc is seen below it.
    """
    B = np.eye(4)
    # Board x → object +y, board y → object -z (downward), board z = x × y → object -x.
    B[:3, :3] = np.array([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    height = TABLE_CLEARANCE_MM + board.card[3] - board.centre[1]
    B[:3, 3] = np.array([12.0, 6.0, height]) - B[:3, :3] @ board.centre
    return B


def table_poses(
    calib: Calibration,
    board: BoardSpec,
    nominal_deg: list[float],
    rng: np.random.Generator,
    jitter_deg: float = 0.6,
    reported_step_deg: float = 1.0,
) -> list[BoardView]:
    """Board-on-turntable views at ``nominal_deg`` plus a jitter; reported angles rounded."""
    tt = calib.turntable
    assert tt is not None  # board-on-table views need the rig's turntable
    B = table_board_pose(board)
    views = []
    for a in nominal_deg:
        true = float(a + rng.uniform(-jitter_deg, jitter_deg))
        T_cam_obj = np.linalg.inv(object_from_camera(tt.origin_array, tt.axis_array, true))
        T = T_cam_obj @ B
        reported = float(np.round(true / reported_step_deg) * reported_step_deg) + 0.0
        views.append(BoardView("table", T[:3, :3], T[:3, 3], true, reported))
    return views
