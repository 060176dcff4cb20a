"""A calibration session → calibration.json and a readable report.

Order of work (``docs/calibration.md``):

1. every view: decode the 42 images (``pipeline.calibrate.colrow``), find the board's inner
   corners in the white image, map them into the projector by local homographies; keep the
   lit table top around the board in the board-on-turntable views;
2. the camera from every view with the board (``cv2.calibrateCamera``), outlier views left out;
3. the projector from the views whose corners all mapped, outliers left out;
4. both jointly with the camera-to-projector pose (``cv2.stereoCalibrateExtended``);
5. the turntable from the views with ``angle_deg``: axis from the board's motion, table plane
   from the triangulated table top, origin where they meet.

With ``distortion="radial1"`` the corners are corrected by the one-parameter model of each
device first, the pinholes are fitted without distortion, and the model is stored as its best
Brown equivalent. Problems with the input are :class:`CalibrationSessionError`, naming the views
and the reason; nothing is written until everything has succeeded.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import cv2
import numpy as np

from pipeline.cache import write_json_atomic, write_text_atomic
from pipeline.calibrate.camera import (
    CornerMethod,
    DeviceFit,
    board_points,
    calibrate_device,
    find_corners,
    outlier_views,
)
from pipeline.calibrate.colrow import PATTERN_SET, decode_colrow_files
from pipeline.calibrate.params import CalibrateParams
from pipeline.calibrate.projector import ProjectorCorners, corner_window, map_corners
from pipeline.calibrate.radial import BrownFit, RadialModel, sweep, to_brown
from pipeline.calibrate.stereo import StereoFit, stereo_calibrate
from pipeline.calibrate.turntable import AxisFit, PlaneFit, axis_origin, fit_table_plane, refine_axis, triangulate
from pipeline.errors import SessionError
from pipeline.session import CALIBRATION_FORMAT, Calibration, Intrinsics, RigidPose, Session, Turntable, view_name

#: Table-top pixels kept per board-on-turntable view (a random subset beyond this).
_TABLE_PIXELS_PER_VIEW = 60000


class CalibrationSessionError(SessionError):
    """A calibration session that cannot give a calibration: it names the views and why."""


@dataclass
class ViewRecord:
    """What one view gave and what became of it.

    corners : (n, 2) camera px or None (board not found); projector : its corners in the
    projector or None; camera_rms / projector_rms : px in the final joint fit (None if unused);
    left_out : reasons the view was left out of a step (empty: used throughout);
    table_xy, table_uv : (m, 2) camera px and decoded projector px of the lit table top.
    """

    index: int
    angle_deg: float | None
    corners: np.ndarray | None = None
    projector: ProjectorCorners | None = None
    camera_rms: float | None = None
    projector_rms: float | None = None
    left_out: list[str] = field(default_factory=list)
    table_xy: np.ndarray | None = None
    table_uv: np.ndarray | None = None

    @property
    def name(self) -> str:
        return view_name(self.index)


@dataclass
class TurntableFit:
    """Axis fit, table plane, origin, and the recovered turns against the reported ones (degrees)."""

    axis: AxisFit
    plane: PlaneFit
    origin: np.ndarray
    axis_dir: np.ndarray
    views: list[int]
    recovered_deg: np.ndarray
    reported_deg: np.ndarray
    plane_tilt_deg: float


@dataclass
class CalibrationResult:
    """Everything :func:`solve` found; ``report()`` renders it for a person."""

    session: Path
    params: CalibrateParams
    calibration: Calibration
    views: list[ViewRecord]
    camera_only: DeviceFit
    projector_only: DeviceFit
    stereo: StereoFit
    turntable: TurntableFit | None
    radial: dict[str, tuple[RadialModel, BrownFit]] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)

    def report(self) -> str:
        from pipeline.calibrate.report import format_report

        return format_report(self)


def _views_text(records: list[ViewRecord]) -> str:
    return ", ".join(r.name for r in records)


def _check_session(session: Session):
    m = session.manifest
    if m.kind != "calibration":
        raise CalibrationSessionError(
            f"kind is {m.kind!r}; p3d calibrate needs a calibration session", session.manifest_path, "kind"
        )
    if m.pattern_set != PATTERN_SET and not hasattr(session.codec, "decode_uv"):
        raise CalibrationSessionError(
            f"pattern set is {m.pattern_set!r}; calibration needs {PATTERN_SET!r} "
            "(or a set that decodes (u, v) per pixel: fringe-cue-colrow)",
            session.manifest_path,
            "pattern_set",
        )
    if m.board is None:
        raise CalibrationSessionError(
            'names no board ("board": {"type": "chessboard", "inner_corners": [9, 6], "square_mm": …})',
            session.manifest_path,
            "board",
        )
    return m


def _board_polygon(corners: np.ndarray, inner: tuple[int, int], grow: float) -> np.ndarray:
    """The board's outline in the image: the four outer corners pushed out by ``grow`` squares."""
    nx, ny = inner
    c = corners.reshape(ny, nx, 2)
    out = []
    for r, k in ((0, 0), (0, nx - 1), (ny - 1, nx - 1), (ny - 1, 0)):
        rin, kin = (1 if r == 0 else ny - 2), (1 if k == 0 else nx - 2)  # the neighbours inward
        out.append(c[r, k] + grow * ((c[r, k] - c[r, kin]) + (c[r, k] - c[rin, k])))
    return np.asarray(out, np.float32)


def _decode_view(session: Session, index: int, proj_size: tuple[int, int], params: CalibrateParams):
    """A calibration view's per-pixel (u, v), mask and the image the board is found in: the white
    image for ``gray-colrow-inv``; for a phase set without one (``fringe-cue-colrow``, SLStudio's
    calibration sequence) the mean of all its frames (every pixel lit half on average by each
    triple: the board evenly lit, with the camera noise of one frame over √frames; on SLStudio's
    six poses the camera RMS is 0.282 px against 0.297 on the column fringes' amplitude), while
    the mask takes the fringe's peak-to-peak ``2·M`` for white − black against ``min_contrast``."""
    m = session.manifest
    if m.pattern_set == PATTERN_SET:
        return decode_colrow_files(session.image_paths(index), proj_size, min_contrast=params.min_contrast)
    from pipeline.calibrate.colrow import ColrowDecoding
    from pipeline.decode.images import read_view_stack

    images = read_view_stack(session.image_paths(index), m.camera.width, m.camera.height)
    u, v, shading, _ = session.codec.decode_uv(images)  # type: ignore[attr-defined]  # checked in _check_session
    mask = np.isfinite(u) & np.isfinite(v) & (2.0 * shading >= params.min_contrast)
    return ColrowDecoding(u=u, v=v, mask=mask, white=images.mean(axis=0, dtype=np.float32))


def board_not_found_reason(pattern_set: str) -> str:
    """Why a view is left out when neither corner finder finds its board: which image was searched."""
    image = "the white image (00.png)" if pattern_set == PATTERN_SET else "the mean of its frames"
    return (
        f"board not found in {image} (findChessboardCorners, then findChessboardCornersSB "
        "plain and contrast-normalised): too dark, blurred, cut off by the image or seen too obliquely"
    )


def detect_views(
    session: Session, params: CalibrateParams, progress: Callable[[int, int], None] | None = None
) -> list[ViewRecord]:
    """Decode every view and find its corners in the camera and the projector."""
    m = _check_session(session)
    assert m.board is not None  # _check_session refuses a session without one
    inner = (m.board.inner_corners[0], m.board.inner_corners[1])
    proj_size = (m.projector.width, m.projector.height)
    other: CornerMethod = "sb" if params.corner_method == "classic" else "classic"
    records = []
    indices = session.view_indices()
    rng = np.random.default_rng(0)
    for n, i in enumerate(indices):
        vm = session.view_manifest(i)
        rec = ViewRecord(index=i, angle_deg=vm.angle_deg)
        dec = _decode_view(session, i, proj_size, params)
        corners = find_corners(dec.white, inner, params.corner_method)
        if corners is None:
            corners = find_corners(dec.white, inner, other)
        if corners is None:
            rec.left_out.append(board_not_found_reason(m.pattern_set))
        else:
            rec.corners = corners
            half = corner_window(corners, inner, params.window_scale)
            rec.projector = map_corners(corners, dec.u, dec.v, dec.mask, half, params.min_fill)
            if vm.angle_deg is not None:
                keep = dec.mask.copy()
                board = np.zeros(keep.shape, np.uint8)
                cv2.fillConvexPoly(board, np.round(_board_polygon(corners, inner, 2.5)).astype(np.int32), 1)
                keep &= board == 0
                ys, xs = np.nonzero(keep)
                if len(xs) > _TABLE_PIXELS_PER_VIEW:
                    pick = rng.choice(len(xs), _TABLE_PIXELS_PER_VIEW, replace=False)
                    xs, ys = xs[pick], ys[pick]
                rec.table_xy = np.stack([xs, ys], axis=1).astype(np.float64)
                rec.table_uv = np.stack([dec.u[ys, xs], dec.v[ys, xs]], axis=1).astype(np.float64)
        records.append(rec)
        if progress is not None:
            progress(n, len(indices))
    return records


def _fit_with_outliers(
    recs: list[ViewRecord],
    points: Callable[[ViewRecord], np.ndarray],
    obj: np.ndarray,
    size: tuple[int, int],
    params: CalibrateParams,
    device: str,
    zero_distortion: bool,
) -> tuple[DeviceFit, list[ViewRecord]]:
    fit = calibrate_device([obj] * len(recs), [points(r) for r in recs], size, params.fix_k3, zero_distortion)
    bad = outlier_views(fit.view_rms, params.outlier_factor, params.outlier_floor_px)
    if len(bad) and len(recs) - len(bad) >= params.min_views:
        med = float(np.median(fit.view_rms))
        for k in bad:
            recs[k].left_out.append(
                f"outlier in the {device} calibration: reprojection RMS {fit.view_rms[k]:.3f} px "
                f"> {params.outlier_factor:g} × the median {med:.3f} px"
            )
        recs = [r for k, r in enumerate(recs) if k not in set(bad.tolist())]
        fit = calibrate_device([obj] * len(recs), [points(r) for r in recs], size, params.fix_k3, zero_distortion)
    return fit, recs


def solve(
    session_path: Path | str,
    params: CalibrateParams | None = None,
    progress: Callable[[int, int], None] | None = None,
    records: list[ViewRecord] | None = None,
) -> CalibrationResult:
    """Calibrate camera, projector and turntable from a calibration session (module docstring).

    records : the output of :func:`detect_views` for these params (copied, not changed), to
    compare lens models without decoding twice.
    """
    params = params or CalibrateParams()
    session = Session(session_path)
    m = _check_session(session)
    assert m.board is not None  # _check_session refuses a session without one
    inner = (m.board.inner_corners[0], m.board.inner_corners[1])
    obj = board_points(inner, m.board.square_mm)
    cam_size = (m.camera.width, m.camera.height)
    prj_size = (m.projector.width, m.projector.height)
    records = copy.deepcopy(records) if records is not None else detect_views(session, params, progress)
    warnings: list[str] = []

    found = [r for r in records if r.corners is not None]
    missing = [r for r in records if r.corners is None]
    if len(found) < params.min_views:
        what = (
            f"the board ({inner[0]}x{inner[1]} inner corners) was not found in views {_views_text(missing)}"
            if missing
            else "too few views"
        )
        raise CalibrationSessionError(
            f"{what}; {len(found)} of {len(records)} views have the board, at least {params.min_views} are needed",
            session.views_dir,
        )
    if missing:
        warnings.append(f"board not found in views {_views_text(missing)}: left out")

    # The radial model of each device, and (once the intrinsics are known) its Brown equivalent.
    models: dict[str, RadialModel] = {}
    radial: dict[str, tuple[RadialModel, BrownFit]] = {}
    zero = params.distortion == "radial1"
    cam_pts: dict[int, np.ndarray] = {r.index: r.corners for r in found if r.corners is not None}
    if zero:
        model = sweep(obj[:, :2], [cam_pts[r.index] for r in found], cam_size)
        models["camera"] = model
        cam_pts = {k: model.correct(v) for k, v in cam_pts.items()}
    camera_only, cam_recs = _fit_with_outliers(found, lambda r: cam_pts[r.index], obj, cam_size, params, "camera", zero)

    complete = [r for r in cam_recs if r.projector is not None and r.projector.complete]
    partial = [r for r in cam_recs if r not in complete]
    for r in partial:
        bad = len(obj) if r.projector is None else int(np.sum(~np.isfinite(r.projector.uv[:, 0])))
        r.left_out.append(
            f"{bad} of {len(obj)} corners could not be mapped into the projector (the board is partly "
            "outside the projector's field, in shadow, or not decoded): left out of the projector"
        )
    if len(complete) < params.min_views:
        raise CalibrationSessionError(
            f"only {len(complete)} views have every board corner inside the projector's field, at least "
            f"{params.min_views} are needed; views with corners outside it or undecoded: {_views_text(partial) or 'none'}",
            session.views_dir,
        )
    if partial:
        warnings.append(
            f"board partly outside the projector's field (or unlit) in views {_views_text(partial)}: "
            "left out of the projector calibration"
        )
    prj_pts: dict[int, np.ndarray] = {r.index: r.projector.uv for r in complete if r.projector is not None}
    if zero:
        model = sweep(obj[:, :2], [prj_pts[r.index] for r in complete], prj_size)
        models["projector"] = model
        prj_pts = {k: model.correct(v) for k, v in prj_pts.items()}
    projector_only, prj_recs = _fit_with_outliers(
        complete, lambda r: prj_pts[r.index], obj, prj_size, params, "projector", zero
    )

    def run_stereo(recs):
        return stereo_calibrate(
            [obj] * len(recs),
            [cam_pts[r.index] for r in recs],
            [prj_pts[r.index] for r in recs],
            camera_only.K,
            camera_only.dist,
            projector_only.K,
            projector_only.dist,
            cam_size,
            joint=True,
            fix_k3=params.fix_k3,
            zero_distortion=zero,
        )

    stereo = run_stereo(prj_recs)
    worst = np.max(stereo.view_rms / np.maximum(np.median(stereo.view_rms, axis=0), 1e-12), axis=1)
    joint_bad = [
        k
        for k in range(len(prj_recs))
        if worst[k] > params.outlier_factor and np.max(stereo.view_rms[k]) > params.outlier_floor_px
    ]
    if joint_bad and len(prj_recs) - len(joint_bad) >= params.min_views:
        for k in joint_bad:
            prj_recs[k].left_out.append(
                f"outlier in the joint fit: RMS camera {stereo.view_rms[k, 0]:.3f} px, "
                f"projector {stereo.view_rms[k, 1]:.3f} px"
            )
        prj_recs = [r for k, r in enumerate(prj_recs) if k not in joint_bad]
        stereo = run_stereo(prj_recs)
    for r, (ec, ep) in zip(prj_recs, stereo.view_rms):
        r.camera_rms, r.projector_rms = float(ec), float(ep)

    K_cam, K_prj = stereo.K_cam, stereo.K_prj
    if zero:
        for dev, K, size in (("camera", K_cam, cam_size), ("projector", K_prj, prj_size)):
            radial[dev] = (models[dev], to_brown(models[dev], K, size))
        dist_cam, dist_prj = radial["camera"][1].dist, radial["projector"][1].dist
    else:
        dist_cam, dist_prj = stereo.dist_cam, stereo.dist_prj

    turntable = _turntable(records, obj, params, K_cam, dist_cam, K_prj, dist_prj, stereo.R, stereo.T, warnings)
    calib = Calibration(
        format=CALIBRATION_FORMAT,
        camera=Intrinsics(width=cam_size[0], height=cam_size[1], K=K_cam.tolist(), dist=dist_cam.tolist()),
        projector=Intrinsics(width=prj_size[0], height=prj_size[1], K=K_prj.tolist(), dist=dist_prj.tolist()),
        projector_from_camera=RigidPose(R=stereo.R.tolist(), t=stereo.T.tolist()),
        turntable=None
        if turntable is None
        else Turntable(origin=turntable.origin.tolist(), axis=turntable.axis_dir.tolist()),
    )
    return CalibrationResult(
        session=session.root,
        params=params,
        calibration=calib,
        views=records,
        camera_only=camera_only,
        projector_only=projector_only,
        stereo=stereo,
        turntable=turntable,
        radial=radial,
        warnings=warnings,
    )


def _turntable(
    records: list[ViewRecord],
    obj: np.ndarray,
    params: CalibrateParams,
    K_cam,
    dist_cam,
    K_prj,
    dist_prj,
    R_pc,
    t_pc,
    warnings: list[str],
) -> TurntableFit | None:
    table = [r for r in records if r.angle_deg is not None and r.corners is not None]
    n_all = sum(r.angle_deg is not None for r in records)
    if len(table) < params.min_table_views:
        if n_all:
            warnings.append(
                f"only {len(table)} board-on-turntable views with the board found (views "
                f"{_views_text(table) or 'none'}), at least {params.min_table_views} needed: no turntable fitted"
            )
        else:
            warnings.append("no board-on-turntable views (none has angle_deg): no turntable fitted")
        return None
    Rs: list[np.ndarray] = []
    ts: list[np.ndarray] = []
    cam: list[np.ndarray] = []
    prj: list[np.ndarray | None] = []
    for r in table:
        assert r.corners is not None  # table views are those with the board found
        ok, rv, tv = cv2.solvePnP(obj, r.corners, K_cam, dist_cam, flags=cv2.SOLVEPNP_ITERATIVE)
        Rs.append(cv2.Rodrigues(rv)[0])
        ts.append(tv.ravel())
        cam.append(r.corners)
        prj.append(r.projector.uv if r.projector is not None and r.projector.complete else None)
    fit = refine_axis(obj, cam, prj, Rs, ts, K_cam, dist_cam, K_prj, dist_prj, R_pc, t_pc)
    xy = np.concatenate([r.table_xy for r in table if r.table_xy is not None])
    uv = np.concatenate([r.table_uv for r in table if r.table_uv is not None])
    if len(xy) < 100:
        warnings.append("the table top is not seen lit around the board: no turntable origin")
        return None
    pts = triangulate(xy, uv, K_cam, dist_cam, K_prj, dist_prj, R_pc, t_pc)
    up = fit.axis if fit.axis @ (-fit.point) > 0 else -fit.axis  # roughly toward the camera's side
    plane = fit_table_plane(pts, up)
    axis = fit.axis if fit.axis @ plane.normal > 0 else -fit.axis
    sign = 1.0 if axis @ fit.axis > 0 else -1.0
    origin = axis_origin(fit.point, axis, plane)
    recovered = sign * fit.angles_deg
    table_angles = [float(r.angle_deg) for r in table if r.angle_deg is not None]  # every table view has one
    reported = np.array(table_angles) - table_angles[0]
    tilt = float(np.degrees(np.arccos(np.clip(abs(axis @ plane.normal), -1, 1))))
    diff = recovered - reported
    if np.any(np.abs(diff) > 2.0):
        worst = int(np.argmax(np.abs(diff)))
        warnings.append(
            f"turntable angles disagree with view.json by up to {diff[worst]:+.2f}° (view "
            f"{table[worst].name}); check the turntable's angle reading"
        )
    if tilt > 1.0:
        warnings.append(f"the table top is tilted {tilt:.2f}° from the plane perpendicular to the axis")
    return TurntableFit(
        axis=fit,
        plane=plane,
        origin=origin,
        axis_dir=axis,
        views=[r.index for r in table],
        recovered_deg=recovered,
        reported_deg=reported,
        plane_tilt_deg=tilt,
    )


def write_result(result: CalibrationResult, out: Path, report_path: Path | None = None) -> None:
    """Write calibration.json (and the report) atomically, each to a temporary name first."""
    text = result.report()
    if report_path is not None:
        write_text_atomic(report_path, text)
    write_json_atomic(out, result.calibration.model_dump(mode="json"))
